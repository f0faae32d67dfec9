"""Pairing a neighbour's leader estimate with its information age, by stamp.

A follower publishes its leader estimate (nav_msgs/Odometry, ``robot_j/leader_estimate``)
and, right before it, the estimate's information age (sensor_msgs/TimeReference,
``robot_j/leader_estimate_age``, :class:`~formation_control.ros.codec.AgeEncoder`). The two
travel on their own topics, so a receiver may get either first: :class:`AgePairs` holds
what came first (per neighbour, at most :data:`HELD_PER_SOURCE` of each) and hands the
estimate on with its age once both are there.

An estimate whose age has not come within the wait (the lockstep ``neighbour_timeout``,
wall seconds), or that is pushed out of the bounded buffer, goes on with age 0: the rule of
:mod:`formation_control.core.inbox` for an estimate of unknown age (another publisher,
``ros2 topic pub``), as before the age had its own topic. Ages are kept after use (an
estimate repeated with the same stamp gets the same age) and forgotten oldest first.
Pure Python (no rclpy): the node calls :meth:`AgePairs.release` from its timer.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from formation_control.ros import codec

#: Estimates (and ages) held per neighbour while waiting for the other half.
HELD_PER_SOURCE = 64
#: Information age of an estimate whose age did not come [s] (core.inbox's unknown age).
UNKNOWN_AGE = 0.0


class AgePairs:
    """Estimates waiting for their age and ages waiting for their estimate, per source."""

    def __init__(self, offer: Callable[[int, str, bytes, float], None],
                 wait_s: Callable[[], float]) -> None:
        """``offer(source, topic, data, age)`` takes a paired estimate; ``wait_s()``: the wait."""
        self.offer, self.wait_s = offer, wait_s
        self._ages: dict[int, dict[int, float]] = {}
        self._estimates: dict[int, dict[int, tuple[float, str, bytes]]] = {}
        self.unpaired = 0          # estimates handed on without their age

    def estimate(self, source: int, topic: str, data: bytes) -> None:
        """Take an estimate: hand it on if its age is here, else hold it."""
        stamp = codec.decode_or_none(codec.decode_stamp, data)
        if stamp is None:          # the inbox counts it as malformed
            self.offer(source, topic, data, UNKNOWN_AGE)
            return
        age = self._ages.get(source, {}).get(stamp)
        if age is not None:
            self.offer(source, topic, data, age)
            return
        held = self._estimates.setdefault(source, {})
        if stamp in held:          # a repeated stamp: the older one goes on, age unknown
            self._unpaired(source, stamp)
        held[stamp] = (time.monotonic() + self.wait_s(), topic, data)
        if len(held) > HELD_PER_SOURCE:
            self._unpaired(source, next(iter(held)))

    def age(self, source: int, data: bytes) -> bool:
        """Take an age message; return False if it is not a valid one (dropped)."""
        decoded = codec.decode_or_none(codec.decode_age, data)
        if decoded is None:
            return False
        stamp, age = decoded
        ages = self._ages.setdefault(source, {})
        ages.pop(stamp, None)
        ages[stamp] = age
        if len(ages) > HELD_PER_SOURCE:
            del ages[next(iter(ages))]
        held = self._estimates.get(source, {}).pop(stamp, None)
        if held is not None:
            self.offer(source, held[1], held[2], age)
        return True

    def release(self) -> None:
        """Hand on, with the unknown age, every estimate that waited too long for its age."""
        now = time.monotonic()
        for source, held in self._estimates.items():
            for stamp in [s for s, (deadline, _, _) in held.items() if deadline <= now]:
                self._unpaired(source, stamp)

    def _unpaired(self, source: int, stamp: int) -> None:
        _, topic, data = self._estimates[source].pop(stamp)
        self.unpaired += 1
        self.offer(source, topic, data, UNKNOWN_AGE)
