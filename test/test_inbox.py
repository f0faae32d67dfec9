"""The follower's inbox rules (core.inbox), directly: which message each step uses.

The same rules serve the follower node (``Inbox``, one robot) and the engine
(``TeamInbox``, the whole team); the last tests check that the two give the same inputs and
the same information age on an engine run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formation_control.core import engine, faults
from formation_control.core.faults import LEADER, FaultModel, fault_model_from_dict
from formation_control.core.inbox import (
    LOCKSTEP_HOLD_STEPS,
    REBASE_AFTER_POSES,
    Inbox,
    information_age,
    max_age_steps,
)
from formation_control.core.inputs import Accepted, Dropped, Incoming
from formation_control.core.params import load_scenario
from formation_control.core.team_inbox import TeamInbox

PAPER = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'
SCN = load_scenario(PAPER)
T = SCN.scenario.control_period
STATE = np.array([1.0, 2.0, 0.5, 1.0, 0.1])


def inbox(mode: str = 'lockstep', model: FaultModel | None = None, robot_id: int = 1,
          stale_after: float = 0.5) -> Inbox:
    """Robot 1's inbox (linked, neighbours 2 and 3) or robot 2's (neighbours 1 and 3)."""
    model = model or FaultModel.none(T, SCN.scenario.seed)
    follower = SCN.follower(robot_id)
    return Inbox(model, robot_id, list(SCN.neighbours_of(robot_id)), follower.leader_link > 0,
                 T, mode == 'lockstep', 'world', 'leader', stale_after)


def pose(k: int) -> Incoming:
    return Incoming(k, 'world', '', np.array([0.1 * k, 0.0, 0.0]))


def estimate(k: int, info: float = 0.0, value: float = 1.0) -> Incoming:
    return Incoming(k, 'world', 'leader', value * STATE, info)


def offer_all(box: Inbox, k: int, sources: tuple[int, ...] = (LEADER, 2, 3)) -> None:
    """Hand the inbox pose k and the message of step k of each source."""
    assert isinstance(box.offer_pose(pose(k), k, 100), Accepted)
    for source in sources:
        assert isinstance(box.offer(source, estimate(k, 0.02), k, 100), Accepted)


# -- information age --------------------------------------------------------------------


def test_information_age_rule() -> None:
    heard = np.array([True, True])
    # hears the leader: tied to it now
    assert information_age(0.3, T, True, np.array([0.5, 0.2]), T, heard) == 0.0
    # through its neighbours: the smallest of their ages plus the age of their message
    assert information_age(0.3, T, False, np.array([0.5, 0.2]), np.array([T, 3 * T]),
                           heard) == pytest.approx(0.2 + 3 * T)
    # nothing heard: its own age grows by the time since its previous step
    assert information_age(0.3, 2 * T, False, np.array([0.5, 0.2]), T,
                           np.array([False, False])) == pytest.approx(0.3 + 2 * T)
    # no neighbours at all, element-wise over a team
    team = information_age(np.array([0.0, 1.0]), T, np.array([True, False]), np.zeros((2, 0)),
                           T, np.zeros((2, 0), dtype=bool))
    np.testing.assert_allclose(team, [0.0, 1.0 + T])


# -- lockstep ---------------------------------------------------------------------------


def test_lockstep_step_k_waits_for_pose_leader_and_the_neighbours_estimates_of_k_minus_1(
        ) -> None:
    box = inbox()
    assert box.lockstep_inputs(0) is None                      # no pose 0 yet
    box.offer_pose(pose(0), 0, 100)
    assert box.lockstep_inputs(0).awaited == [LEADER]          # no neighbour at step 0
    box.offer(LEADER, estimate(0), 0, 100)
    selection = box.lockstep_inputs(0)
    assert selection.awaited == [] and selection.heard == {}
    np.testing.assert_array_equal(selection.leader, STATE)
    assert box.commit(0, selection) == {}
    assert box.info_age == 0.0
    box.offer_pose(pose(1), 1, 100)
    box.offer(LEADER, estimate(1), 1, 100)
    assert box.lockstep_inputs(1).awaited == [2, 3]
    box.offer(2, estimate(0, info=0.05, value=2.0), 1, 100)
    box.offer(3, estimate(1, info=0.07), 1, 100)               # of step 1: not the one wanted
    assert box.lockstep_inputs(1).awaited == [3]
    assert box.left_out == {}            # step 0 wants no neighbour: none is left out


def test_lockstep_uses_exactly_the_estimates_of_the_previous_step() -> None:
    box = inbox(robot_id=2)                                    # not linked: neighbours 1, 3
    for k in range(4):
        offer_all(box, k, (1, 3))
        selection = box.lockstep_inputs(k)
        assert selection.awaited == []
        assert {j: h.step for j, h in selection.heard.items()} == (
            {} if k == 0 else {1: k - 1, 3: k - 1})
        ages = box.commit(k, selection)
        assert ages == ({} if k == 0 else {1: T, 3: T})
        # tied to the leader through the neighbours: their age plus one period
        assert box.info_age == pytest.approx(T if k == 0 else 0.02 + T)
    assert box.poses == {}                                     # forgotten once used


def test_a_source_given_up_on_is_no_longer_awaited_until_heard_again() -> None:
    box = inbox()
    for k in range(3):
        offer_all(box, k, (LEADER, 2, 3) if k < 2 else (LEADER, 2))   # 3 goes silent
        box.commit(k, box.lockstep_inputs(k))
    box.offer_pose(pose(3), 3, 100)
    box.offer(LEADER, estimate(3), 3, 100)
    box.offer(2, estimate(2), 3, 100)
    selection = box.lockstep_inputs(3)
    assert selection.awaited == [3]
    box.give_up(selection.awaited)
    selection = box.lockstep_inputs(3)
    assert selection.awaited == []
    assert 3 not in selection.heard                            # left out, not an older one
    assert selection.heard[2].step == 2
    box.commit(3, selection)
    assert box.left_out == {3: 1}
    assert box.silence() == ([3], False)
    assert box.heard_again(3) and not box.heard_again(3)
    assert box.silence() == ([], False)


def test_a_lost_pose_superseded_by_a_later_one_is_skipped_to_the_plants_newest() -> None:
    box = inbox()
    for k in range(2):
        offer_all(box, k)
        box.commit(k, box.lockstep_inputs(k))
    assert box.next_step == 2 and box.superseded() is None      # nothing held
    # pose 2 lost (sent while the match was down); the plant went on to 3 and 4
    for k in (3, 4):
        assert isinstance(box.offer_pose(pose(k), k, 100), Accepted)
    assert box.lockstep_inputs(2) is None
    assert box.superseded() == 4                                # the plant's newest
    with pytest.raises(ValueError, match='cannot skip from step 2 to step 5'):
        box.skip_to(5)                                          # no pose 5 held
    assert box.skip_to(4) == 2
    assert box.next_step == 4 and sorted(box.poses) == [4]      # pose 3 is of no use now
    assert box.superseded() is None
    for source in (LEADER, 2, 3):
        box.offer(source, estimate(3 if source != LEADER else 4, 0.02), 4, 100)
    selection = box.lockstep_inputs(4)
    assert selection.awaited == [] and {j: h.step for j, h in selection.heard.items()} == {
        2: 3, 3: 3}
    box.commit(4, selection)
    assert box.last_step == 4 and box.next_step == 5
    # only a *later* pose supersedes: the next one held, or none, is waited for
    box.offer_pose(pose(5), 5, 100)
    assert box.superseded() is None


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_poses_far_ahead_in_a_row_mean_the_plant_went_on_and_one_stray_is_dropped(
        mode: str) -> None:
    box = inbox(mode)
    assert isinstance(box.offer_pose(pose(0), 0, 100), Accepted)
    # one stray stamp far ahead, then poses in order again: the stray is dropped
    assert box.offer_pose(pose(5000), 0, 100) == Dropped('future_stamp', 5000)
    assert isinstance(box.offer_pose(pose(1), 0, 100), Accepted)
    # the plant went on without this follower: poses 900, 901, ... beyond the tolerance
    first = 900
    for n in range(REBASE_AFTER_POSES - 1):
        assert box.offer_pose(pose(first + n), 1, 100) == Dropped('future_stamp', first + n)
    # a gap in the run starts it again
    assert box.offer_pose(pose(2000), 1, 100) == Dropped('future_stamp', 2000)
    for n in range(REBASE_AFTER_POSES - 1):
        assert box.offer_pose(pose(3000 + n), 1, 100) == Dropped('future_stamp', 3000 + n)
    assert box.rebased == 0
    newest = 3000 + REBASE_AFTER_POSES - 1
    verdict = box.offer_pose(pose(newest), 1, 100)
    assert isinstance(verdict, Accepted) and verdict.step == newest
    assert box.rebased == 1 and box.newest_pose == newest
    assert isinstance(box.offer_pose(pose(newest + 1), newest, 100), Accepted)
    if mode == 'lockstep':
        # poses 2 .. newest-1 will not come: the next step is the plant's
        assert box.next_step == newest and sorted(box.poses) == [newest, newest + 1]
        assert box.superseded() is None


def test_a_dropped_estimate_is_not_waited_for() -> None:
    model = fault_model_from_dict({'seed': 3, 'links': {'2>1': {'drop': 0.5}}}, SCN)
    box = inbox(model=model)
    link = box.link(2)
    for k in range(40):
        offer_all(box, k)
        selection = box.lockstep_inputs(k)
        assert selection.awaited == [], k                      # never waits for a drop
        wanted = link.wanted(k, box.max_age)
        assert (selection.heard[2].step if 2 in selection.heard else None) == wanted
        box.commit(k, selection)
    assert link.injected > 0 and box.left_out.get(2, 0) >= 0


# -- realtime ---------------------------------------------------------------------------


def test_lockstep_holds_leader_states_ahead_by_a_count_of_steps_not_a_time() -> None:
    """A leader state may arrive any time before its step (a replay runs ahead)."""
    box = inbox()
    offer_all(box, 0)
    # the node's clock says step 0 and its future_steps is 1: lockstep ignores both
    ahead = [1, 2, LOCKSTEP_HOLD_STEPS // 2, LOCKSTEP_HOLD_STEPS]
    for k in ahead:
        assert isinstance(box.offer(LEADER, estimate(k), 0, 1), Accepted), k
    assert box.offer(LEADER, estimate(LOCKSTEP_HOLD_STEPS + 1), 0, 1) == Dropped(
        'future_stamp', LOCKSTEP_HOLD_STEPS + 1)
    selection = box.lockstep_inputs(0)
    assert selection is not None and selection.awaited == []
    box.commit(0, selection)
    # the bound follows the run: with step 0 computed, one step further is held
    assert isinstance(box.offer(2, estimate(LOCKSTEP_HOLD_STEPS + 1), 0, 1), Accepted)
    assert box.offer(3, estimate(LOCKSTEP_HOLD_STEPS + 2), 0, 1) == Dropped(
        'future_stamp', LOCKSTEP_HOLD_STEPS + 2)
    # step 1 uses the leader state that came early (its neighbours' of step 0 are held)
    assert isinstance(box.offer_pose(pose(1), 1, 100), Accepted)
    selection = box.lockstep_inputs(1)
    assert selection is not None and selection.awaited == []
    np.testing.assert_array_equal(selection.leader, STATE)
    # realtime keeps the node's time bound
    realtime = inbox('realtime')
    assert realtime.offer(LEADER, estimate(2), 0, 1) == Dropped('future_stamp', 2)


def test_realtime_uses_the_newest_usable_message_not_older_than_max_age() -> None:
    box = inbox('realtime', stale_after=0.05)                  # max_age 5 steps
    assert box.max_age == max_age_steps(0.05, T) == 5
    box.offer(2, estimate(3), 3, 100)
    box.offer(3, estimate(1), 3, 100)
    box.offer(LEADER, estimate(4), 4, 100)
    selection = box.realtime_inputs(7, np.zeros(3))
    assert {j: h.step for j, h in selection.heard.items()} == {2: 3}    # 3 is 6 steps old
    assert selection.leader is not None
    ages = box.commit(7, selection)
    assert ages == {2: pytest.approx(4 * T)}
    assert box.left_out == {3: 1}


def test_a_message_too_old_to_use_is_stale_and_an_older_one_then_out_of_order() -> None:
    box = inbox('realtime', stale_after=0.05)
    for k in range(20):
        box.commit(k, box.realtime_inputs(k, np.zeros(3)))
    verdict = box.offer(2, estimate(10), 20, 100)
    assert verdict == Dropped('stale', 10)
    assert box.offer(2, estimate(9), 20, 100).cause == 'out_of_order'
    assert isinstance(box.offer(2, estimate(16), 20, 100), Accepted)


def test_realtime_silence_is_having_nothing_recent() -> None:
    box = inbox('realtime', stale_after=0.05)
    for k in range(10):
        box.offer(2, estimate(k), k, 100)
        box.offer(LEADER, estimate(k), k, 100)
        box.commit(k, box.realtime_inputs(k, np.zeros(3)))
    assert box.silence() == ([3], False)                       # 3 never heard


# -- the engine's inbox is the same rule -------------------------------------------------


def test_team_inbox_selects_what_each_followers_inbox_selects() -> None:
    """On an engine run, the team's inputs and information ages are each follower's."""
    scn = SCN.with_variant(comm_noise_std=0.02)
    run = engine.run(scn, duration=0.5)
    ids = scn.robot_ids
    boxes = {i: Inbox(faults.FaultModel.none(T), i, list(scn.neighbours_of(i)),
                      scn.follower(i).leader_link > 0, T, True, 'world', 'leader')
             for i in ids}
    team = TeamInbox(scn)
    for k in range(run.steps):
        selection = team.inputs(k)
        for n, i in enumerate(ids):
            box = boxes[i]
            box.offer_pose(Incoming(k, 'world', '', run.pose[k, n]), k, 100)
            if box.leader is not None:
                box.offer(LEADER, Incoming(k, 'world', 'leader', run.leader[k]), k, 100)
            if k > 0:
                for j in box.neighbours:
                    m = ids.index(j)
                    box.offer(j, Incoming(k - 1, 'world', 'leader', run.leader_estimate[k - 1, m],
                                          run.info_age[k - 1, m]), k, 100)
            mine = box.lockstep_inputs(k)
            assert mine.awaited == []
            assert (mine.leader is not None) == (selection.leader_gain[n] > 0)
            heard = {ids[team.index[n, d]]: d for d in range(team.index.shape[1])
                     if selection.weights[n, d] > 0}
            assert set(mine.heard) == set(heard)
            for j, d in heard.items():
                np.testing.assert_array_equal(mine.heard[j].value, selection.neighbours[n, d])
            ages = box.commit(k, mine)
            assert all(age == selection.ages for age in ages.values())
            assert box.info_age == run.info_age[k, n], (k, i)
        team.commit(k, selection, run.leader_estimate[k])
