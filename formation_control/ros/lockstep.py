"""The wall-clock and graph side of lockstep that nodes share (the rules are core.inbox's).

- :class:`Waiter`: a lockstep follower's waiting: run every step whose inputs are all
  held (:meth:`~formation_control.core.inbox.Inbox.lockstep_inputs`), and give up on an
  awaited source only when its publisher has left the graph (:func:`gone`) or it has been
  silent for the node's timeout since the step could otherwise run; and go on from the
  plant's newest pose when the next one has been superseded for that timeout (it was lost
  while the match with the plant was down: without this the follower would stall);
- :class:`HeldInputs`: fault injection of a slow link in timing only (``wall_delay_s`` of
  :mod:`formation_control.core.faults`): each message is handed on after its link's wall
  delay, in the order it came;
- :func:`gone`: the awaited sources whose publisher has left the ROS graph;
- :func:`print_summary`: a node's one-line JSON summary on stdout (the orchestrator reads
  it).
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.node import Node

from formation_control.core import config
from formation_control.core.faults import LEADER
from formation_control.core.inbox import Inbox, Selection
from formation_control.ros.parameters import ParamSpec

#: How often held inputs are looked at [s] (wall).
RELEASE_PERIOD_S = 0.001
#: Default wall seconds without progress after which a node of the run ends it.
STALL_TIMEOUT_S = 6.0

#: The plant's parameter: how it knows that the leader is matched.
WAIT_FOR_LEADER_MATCH = ParamSpec(
    'wait_for_leader_match', True, 'wait for the leader\'s reliable /clock subscription (made '
    'once /leader/state has matched every linked follower); false: a stand-in leader (a '
    'replay) is waited for by any /clock subscription', config.boolean, read_only=True)


def stall_timeout(what: str, read_only: bool = False) -> ParamSpec:
    """Return a node's ``stall_timeout`` parameter (``what``: what the node then does)."""
    return ParamSpec('stall_timeout', STALL_TIMEOUT_S, 'wall seconds without progress (after '
                     f'the first step) after which {what} with an error', config.positive,
                     read_only=read_only)


class HeldInputs:
    """Inputs held for a wall delay per source, handed over in the order they came."""

    def __init__(self, node: Any, delays: dict[int, float],
                 offer: Callable[[int, str, bytes, float], None]) -> None:
        """Hold the inputs of the sources of ``delays`` [s]; ``offer`` takes them after.

        ``offer(source, topic, data, info)``: ``info`` the information age of an estimate.
        """
        self.delays, self.offer = delays, offer
        self._held: dict[int, deque[tuple[float, str, bytes, float]]] = {
            s: deque() for s in delays}
        if delays:
            node.steady_timer(RELEASE_PERIOD_S, self.release)

    def receive(self, source: int, topic: str, data: bytes, info: float = 0.0) -> None:
        """Offer an input now, or once its source's wall delay is over."""
        delay = self.delays.get(source)
        if delay is None:
            self.offer(source, topic, data, info)
        else:
            self._held[source].append((time.monotonic() + delay, topic, data, info))

    def release(self) -> None:
        """Offer the held inputs whose wall delay is over."""
        now = time.monotonic()
        for source, held in self._held.items():
            while held and held[0][0] <= now:
                _, topic, data, info = held.popleft()
                self.offer(source, topic, data, info)


def source_name(source: int) -> str:
    """Return a source as a follower names it in its log: ``leader`` or the neighbour id."""
    return 'leader' if source == LEADER else str(source)


class Waiter:
    """Which lockstep step runs when, and which awaited source is given up on."""

    def __init__(self, node: Node, inbox: Inbox, step: Callable[[int, Selection], None],
                 topic_of: Callable[[int], str]) -> None:
        """Wait for ``inbox``'s inputs; ``step(k, selection)`` runs a step."""
        self.node, self.inbox, self.step, self.topic_of = node, inbox, step, topic_of
        self.ready_since = time.monotonic()   # wall time the next step's pose arrived
        self.gone: set[int] = set()           # sources given up on: publisher left
        # sources whose publisher this node's graph has shown: the graph can lag behind the
        # data (a message may arrive before its publisher is on the graph), so only a
        # publisher seen there and then missing means the source is gone
        self.seen_on_graph: set[int] = set()
        self.superseded_since: float | None = None   # wall time a later pose came first

    def pose(self, k: int) -> None:
        """Pose k has been accepted: run what can run."""
        if k == self.inbox.next_step:
            self.ready_since = time.monotonic()
        self.run()

    def heard_again(self, source: int) -> bool:
        """Note that ``source`` was heard; return whether it had been given up on."""
        self.gone.discard(source)
        return self.inbox.heard_again(source)

    def run(self) -> None:
        """Run every step whose inputs are all held, in order."""
        while True:
            k = self.inbox.next_step
            selection = self.inbox.lockstep_inputs(k)
            if selection is None or selection.awaited:
                return
            self.step(k, selection)
            if k + 1 in self.inbox.poses:
                self.ready_since = time.monotonic()

    def _note_publishers(self) -> None:
        """Note the sources whose publisher the graph shows now."""
        for source, _ in self.inbox.links():
            if (source not in self.seen_on_graph
                    and self.node.count_publishers(self.topic_of(source)) > 0):
                self.seen_on_graph.add(source)

    def check(self, timeout: float) -> bool:
        """Give up on the awaited sources that are gone, or silent for ``timeout`` wall s.

        Log each, run what can then run; return whether any was given up on.
        """
        self._note_publishers()
        if self._skip_lost_poses(timeout):
            return True
        k = self.inbox.next_step
        selection = self.inbox.lockstep_inputs(k)
        if selection is None or not selection.awaited:
            return False
        left = gone(self.node, selection.awaited, self.topic_of,
                    lambda s: s in self.seen_on_graph and self.inbox.link(s).newest >= 0)
        silent = ([s for s in selection.awaited if s not in left]
                  if time.monotonic() - self.ready_since >= timeout else [])
        if not left and not silent:
            return False
        self.inbox.give_up(left + silent)
        self.gone.update(left)
        logger = self.node.get_logger()
        if left:
            logger.error(f'step {k}: {", ".join(map(source_name, left))} left the graph (no '
                         'publisher); going on without (left out of the consensus until '
                         'heard again)')
        if silent:
            logger.error(f'step {k}: nothing from {", ".join(map(source_name, silent))} for '
                         f'{timeout} s; going on without (left out of the consensus until '
                         'heard again)')
        self.run()
        return True

    def _skip_lost_poses(self, timeout: float) -> bool:
        """Go on from the plant's newest pose if the next one has been lost for ``timeout`` s.

        Waiting for a pose that will not come would stall this follower for good; the plant
        waits for it again once its effort of the plant's current step comes.
        """
        target = self.inbox.superseded()
        now = time.monotonic()
        if target is None or self.superseded_since is None:
            self.superseded_since = None if target is None else now
            return False
        if now - self.superseded_since < timeout:
            return False
        k = self.inbox.next_step
        self.inbox.skip_to(target)
        self.superseded_since = None
        self.ready_since = now
        lost = f'step {k}' if target == k + 1 else f'steps {k}-{target - 1}'
        self.node.get_logger().error(
            f'step {k}: the pose of {lost} never came and the plant has gone on to step '
            f'{target} (it was sent while the match with the plant was down); going on from '
            f'step {target}')
        self.run()
        return True


def gone(node: Node, sources: Iterable[int], topic_of: Callable[[int], str],
         heard: Callable[[int], bool]) -> list[int]:
    """Those of ``sources`` for which ``heard`` holds whose topic has no publisher left."""
    return [s for s in sources if heard(s) and node.count_publishers(topic_of(s)) == 0]


def print_summary(prefix: str, summary: dict[str, Any]) -> None:
    """Write ``prefix`` and ``summary`` as one JSON line on stdout."""
    sys.stdout.write(prefix + json.dumps(summary, sort_keys=True) + '\n')
    sys.stdout.flush()
