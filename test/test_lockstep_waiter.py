"""The lockstep Waiter (ros.lockstep) with a stand-in node: when it gives up, and on what.

The graph and the wall clock are the stand-in's, so the rules are checked without DDS:
a source is given up on when its publisher left the graph or it was silent for the
timeout, and a lost pose is skipped once a later one has been held for the timeout.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formation_control.core.faults import LEADER, FaultModel
from formation_control.core.inbox import Inbox, Selection
from formation_control.core.inputs import Incoming
from formation_control.core.params import load_scenario
from formation_control.ros import lockstep

PAPER = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'
SCN = load_scenario(PAPER)
T = SCN.scenario.control_period
TIMEOUT_S = 1.0


class StandInNode:
    """What the Waiter asks of a node: the graph's publisher counts and a logger."""

    def __init__(self) -> None:
        self.publishers: dict[str, int] = {}
        self.logged: list[str] = []

    def count_publishers(self, topic: str) -> int:
        return self.publishers.get(topic, 1)

    def get_logger(self) -> StandInNode:
        return self

    def error(self, message: str) -> None:
        self.logged.append(message)


class Clock:
    """A wall clock the test moves."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Clock:
    fake = Clock()
    monkeypatch.setattr(lockstep.time, 'monotonic', fake)
    return fake


def waiter() -> tuple[lockstep.Waiter, Inbox, StandInNode, list[int]]:
    """Follower 2's waiter (neighbours 1 and 3, not linked); the steps it ran."""
    box = Inbox(FaultModel.none(T, SCN.scenario.seed), 2, list(SCN.neighbours_of(2)),
                False, T, True, 'world', 'leader')
    node = StandInNode()
    ran: list[int] = []

    def step(k: int, selection: Selection) -> None:
        box.commit(k, selection)
        ran.append(k)

    return lockstep.Waiter(node, box, step, lambda s: f'/robot_{s}/leader_estimate'), box, \
        node, ran


def pose(box: Inbox, w: lockstep.Waiter, k: int) -> None:
    box.offer_pose(Incoming(k, 'world', '', np.array([0.1 * k, 0.0, 0.0])), k, 100)
    w.pose(k)


def estimates(box: Inbox, w: lockstep.Waiter, k: int) -> None:
    for j in (1, 3):
        box.offer(j, Incoming(k, 'world', 'leader', np.ones(5), 0.02), k, 100)
    w.run()


def test_a_lost_pose_is_skipped_once_a_later_one_has_waited_the_timeout(clock: Clock) -> None:
    w, box, node, ran = waiter()
    for k in range(3):
        pose(box, w, k)
        estimates(box, w, k)
    assert ran == [0, 1, 2]
    # pose 3 lost; the plant, no longer waiting for this follower, went on to 4 and 5
    pose(box, w, 4)
    pose(box, w, 5)
    assert ran == [0, 1, 2] and not w.check(TIMEOUT_S)    # first seen now
    clock.now += TIMEOUT_S - 0.01
    assert not w.check(TIMEOUT_S) and ran == [0, 1, 2]
    clock.now += 0.02
    assert w.check(TIMEOUT_S)
    assert box.next_step == 5 and 4 not in box.poses
    assert node.logged == ['step 3: the pose of steps 3-4 never came and the plant has gone '
                           'on to step 5 (it was sent while the match with the plant was '
                           'down); going on from step 5']
    estimates(box, w, 4)                                  # E_j[4] is what step 5 uses
    assert ran == [0, 1, 2, 5]
    assert box.left_out == {}


def test_a_pose_that_comes_late_in_order_is_waited_for(clock: Clock) -> None:
    w, box, node, ran = waiter()
    pose(box, w, 0)
    estimates(box, w, 0)
    clock.now += 10 * TIMEOUT_S                           # no later pose: nothing lost
    assert not w.check(TIMEOUT_S)
    pose(box, w, 1)
    estimates(box, w, 1)
    assert ran == [0, 1] and node.logged == []


def test_a_neighbour_whose_publisher_left_the_graph_is_given_up_on(clock: Clock) -> None:
    w, box, node, ran = waiter()
    pose(box, w, 0)
    estimates(box, w, 0)
    pose(box, w, 1)                                       # E_j[0] held: runs
    pose(box, w, 2)
    box.offer(1, Incoming(1, 'world', 'leader', np.ones(5), 0.02), 2, 100)
    w.run()
    assert ran == [0, 1]                                  # awaits E_3[1]
    w.check(TIMEOUT_S)                                    # 3 seen on the graph
    node.publishers['/robot_3/leader_estimate'] = 0
    assert w.check(TIMEOUT_S)
    assert ran == [0, 1, 2] and box.left_out == {3: 1} and w.gone == {3}
    assert '3 left the graph' in node.logged[0]
    assert LEADER not in box.silent and box.silent == {3}
