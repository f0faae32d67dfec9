"""Pairing a neighbour's leader estimate with its information age (ros.age_pairing)."""

from __future__ import annotations

import numpy as np

from formation_control.core.inbox import information_age
from formation_control.ros import age_pairing, codec
from formation_control.ros.age_pairing import AgePairs

PERIOD = 20_000_000


def _estimate(k: int) -> bytes:
    return codec.OdometryEncoder('leader').encode(k * PERIOD, [float(k), 0.0, 0.0, 1.0, 0.0])


def _age(k: int, age: float) -> bytes:
    return codec.AgeEncoder().encode(k * PERIOD, age)


def _pairs(wait: float = 60.0) -> tuple[AgePairs, list[tuple[int, int, float]]]:
    got: list[tuple[int, int, float]] = []
    pairs = AgePairs(lambda j, topic, data, age: got.append(
        (j, codec.decode_stamp(data) // PERIOD, age)), lambda: wait)
    return pairs, got


def test_an_estimate_goes_on_with_its_age_whichever_comes_first() -> None:
    pairs, got = _pairs()
    assert pairs.age(2, _age(0, 0.04))
    pairs.estimate(2, 't', _estimate(0))            # age first
    pairs.estimate(3, 't', _estimate(0))            # estimate first: held
    assert got == [(2, 0, 0.04)]
    assert pairs.age(3, _age(0, 0.06))
    assert got == [(2, 0, 0.04), (3, 0, 0.06)]
    pairs.estimate(2, 't', _estimate(1))
    assert pairs.age(2, _age(2, 0.02))              # another stamp: no pair
    assert got[2:] == [] and pairs.unpaired == 0


def test_an_estimate_without_its_age_goes_on_with_the_unknown_age_after_the_wait() -> None:
    pairs, got = _pairs(wait=0.0)
    pairs.estimate(2, 't', _estimate(5))
    pairs.release()
    assert got == [(2, 5, age_pairing.UNKNOWN_AGE)] and pairs.unpaired == 1


def test_the_buffers_are_bounded() -> None:
    pairs, got = _pairs()
    for k in range(3 * age_pairing.HELD_PER_SOURCE):
        pairs.estimate(2, 't', _estimate(k))
        assert pairs.age(3, _age(k, 0.0))
    assert len(pairs._estimates[2]) == age_pairing.HELD_PER_SOURCE
    assert len(pairs._ages[3]) == age_pairing.HELD_PER_SOURCE
    assert [k for _, k, _ in got] == list(range(2 * age_pairing.HELD_PER_SOURCE))  # oldest


def test_a_bad_age_message_is_refused() -> None:
    pairs, got = _pairs()
    assert not pairs.age(2, b'\x00\x01\x00\x00\x05')
    assert not pairs.age(2, _age(1, -0.5))          # time_ref after the stamp
    assert got == []


def test_the_age_travels_exactly() -> None:
    # the core rounds the age to whole ns, so the receiver decodes the sender's float
    ages = np.cumsum(np.full(500, 0.02)) + 1e-4 / 3
    for age in information_age(ages, 0.02, False, np.zeros((500, 1)), 0.0, False):
        for k in (0, 7, 10**6):
            assert codec.decode_age(_age(k, float(age)))[1] == float(age)
