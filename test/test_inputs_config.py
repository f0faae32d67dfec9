"""The one input validator (core.inputs) and the one set of config checkers (core.config)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from formation_control.core import config
from formation_control.core.config import ConfigError
from formation_control.core.inputs import (
    DROP_CAUSES,
    MAX_ABS_VALUE,
    Accepted,
    Dropped,
    Incoming,
    check_input,
)

GOOD = np.array([1.0, -2.0])


def check(message: Incoming | None, **limits: object) -> Accepted | Dropped:
    args = dict(newest=-1, reference=10, future_steps=1)
    args.update(limits)
    return check_input(message, **args)


# -- inputs -----------------------------------------------------------------------------


def test_every_cause_in_order() -> None:
    msg = Incoming(5, 'world', 'leader', GOOD)
    assert check(None) == Dropped('malformed')
    # several faults at once: the first in DROP_CAUSES' order is named
    assert check(Incoming(-1, 'map', 'x', np.array([math.nan, 0.0]))).cause == 'non_finite'
    assert check(Incoming(5, 'map', '', np.array([2 * MAX_ABS_VALUE, 0.0]))).cause == \
        'out_of_range'
    assert check(Incoming(5, 'world', '', GOOD, -0.1)).cause == 'out_of_range'
    assert check(msg._replace(frame='map'), frame='world').cause == 'unknown_robot_id'
    assert check(msg._replace(child='robot_3'), frame='world', child='leader').cause == \
        'unknown_robot_id'
    assert check(msg, newest=5) == Dropped('out_of_order', 5)
    assert check(msg._replace(step=-1)).cause == 'out_of_order'
    assert check(msg._replace(step=12), reference=10, future_steps=1) == Dropped(
        'future_stamp', 12)
    assert check(msg, oldest=6) == Dropped('stale', 5)
    causes = ['malformed', 'non_finite', 'out_of_range', 'unknown_robot_id', 'out_of_order',
              'future_stamp', 'stale']
    assert list(DROP_CAUSES) == causes + ['implausible']       # the inbox's, after these


def test_a_good_message_is_accepted_and_unchecked_frames_pass() -> None:
    msg = Incoming(11, 'map', 'anything', GOOD, 0.25)
    assert check(msg) == Accepted(11, GOOD, 0.25)            # frames not checked (plant)
    assert check(msg, oldest=11).step == 11


def test_the_plants_effort_rules() -> None:
    """An effort of step k at the plant's step 10: not ahead of 11, not behind 10 (lockstep)."""
    def effort(k: int, lockstep: bool) -> str | int:
        verdict = check(Incoming(k, 'world', '', GOOD), newest=8, reference=10,
                        future_steps=1, oldest=10 if lockstep else None)
        return verdict.cause if isinstance(verdict, Dropped) else verdict.step

    assert [effort(k, True) for k in (8, 9, 10, 11, 12)] == [
        'out_of_order', 'stale', 10, 11, 'future_stamp']
    assert [effort(k, False) for k in (9, 10)] == [9, 10]


# -- config -----------------------------------------------------------------------------


@pytest.mark.parametrize('checker, value, reason', [
    (config.number, 'x', 'expected a number, got str'),
    (config.number, True, 'expected a number, got bool'),
    (config.number, math.nan, 'must be finite'),
    (config.number, math.inf, 'must be finite'),
    (config.positive, 0.0, 'must be positive, got 0.0'),
    (config.non_negative, -1, 'must be non-negative, got -1.0'),
    (config.integer, 1.0, 'expected an integer, got float'),
    (config.integer, False, 'expected an integer, got bool'),
    (config.boolean, 1, 'expected true or false, got 1'),
    (config.string, 3, 'expected a string, got int'),
    (config.int_list, [1, 'a'], 'expected a list of integers'),
    (config.int_list, [1, True], 'expected a list of integers'),
    (config.string_list, 'ab', 'expected a list of strings'),
    (config.mapping, [], 'expected a mapping, got list'),
])
def test_checkers_name_the_key_and_the_reason(checker: object, value: object,
                                              reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        checker(value, 'a.key')
    assert info.value.key == 'a.key' and reason in info.value.reason, info.value.reason


def test_checkers_return_the_value_in_its_type() -> None:
    assert config.number(3, 'k') == 3.0 and isinstance(config.number(3, 'k'), float)
    assert config.integer(4, 'k', 0, 9) == 4
    assert config.choice('b', ('a', 'b'), 'k') == 'b'
    assert config.int_list((1, 2), 'k') == [1, 2]
    with pytest.raises(ConfigError, match=r'k: must be in \[0.0, 1.0\], got 2'):
        config.number(2, 'k', 0.0, 1.0)
    with pytest.raises(ConfigError, match='k: must be in 0..232, got 500'):
        config.integer(500, 'k', 0, 232)
    with pytest.raises(ConfigError, match=r"k: must be one of \['a'\], got 'c'"):
        config.choice('c', ('a',), 'k')
    with pytest.raises(ConfigError, match=r"top.extra: unknown key; allowed keys are \['a'\]"):
        config.known_keys({'a': 1, 'extra': 2}, ['a'], 'top')
    with pytest.raises(ConfigError, match='top.b: missing required key'):
        config.required_keys({'a': 1}, ['a', 'b'], 'top')


def test_yaml_files_and_text(tmp_path: Path) -> None:
    path = tmp_path / 'x.yaml'
    path.write_text('a: [1, 2]\n')
    assert config.load_yaml_file(path) == {'a': [1, 2]}
    with pytest.raises(ConfigError, match=f'{tmp_path / "missing.yaml"}: cannot read'):
        config.load_yaml_file(tmp_path / 'missing.yaml')
    path.write_text('a: [1, 2\n')
    with pytest.raises(ConfigError, match='--faults x: not valid YAML'):
        config.load_yaml_file(path, '--faults x')
    assert config.parse_yaml('[3]', 'k') == [3]
