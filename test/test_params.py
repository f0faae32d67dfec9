"""Scenario loading and validation: every bad input is refused naming the key."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from formation_control.core.params import (
    ConfigError,
    load_scenario,
    scenario_from_dict,
)

PAPER = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'


@pytest.fixture(scope='module')
def paper_dict() -> dict:
    return yaml.safe_load(PAPER.read_text())


def mutate(data: dict, path: str, value=None, delete: bool = False) -> dict:
    """Copy ``data`` and set (or delete) the entry at a dotted path; [i] indexes lists."""
    out = copy.deepcopy(data)
    parts = path.replace('[', '.').replace(']', '').split('.')
    node = out
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    last = parts[-1]
    key = int(last) if isinstance(node, list) else last
    if delete:
        del node[key]
    else:
        node[key] = value
    return out


def test_paper_scenario_loads_and_round_trips(paper_dict):
    scn = load_scenario(PAPER)
    assert scn.robot_ids == [1, 2, 3]
    assert scn.steps == 3001
    again = scenario_from_dict(scn.to_dict())
    assert again.to_dict() == scn.to_dict()
    assert scn.neighbours_of(1) == {2: 1.0, 3: 1.0}


BAD = [
    # (mutation path, value or 'DELETE', expected key in message, expected reason fragment)
    ('gains.observer.c6', 1.0, 'gains.observer.c6', 'unknown key'),
    ('extra_section', {}, 'extra_section', 'unknown key'),
    ('gains.kinematic.k1', 'DELETE', 'gains.kinematic.k1', 'missing'),
    ('scenario.duration', 'DELETE', 'scenario.duration', 'missing'),
    ('gains.kinematic.k1', 'two', 'gains.kinematic.k1', 'expected a number'),
    ('gains.kinematic.k1', True, 'gains.kinematic.k1', 'expected a number'),
    ('gains.kinematic.B', float('nan'), 'gains.kinematic.B', 'finite'),
    ('gains.dynamic.k4', float('inf'), 'gains.dynamic.k4', 'finite'),
    ('gains.estimator.ka1', -15.0, 'gains.estimator.ka1', 'positive'),
    ('gains.kinematic.A', 0.0, 'gains.kinematic.A', 'positive'),
    ('robot.m1', 0.0, 'robot.m1', 'positive'),
    ('robot.d1', -1.0, 'robot.d1', 'non-negative'),
    ('scenario.control_period', -0.01, 'scenario.control_period', 'positive'),
    ('followers[1].id', 1, 'followers[1].id', 'duplicate robot id 1'),
    ('followers[0].offset', [1.0], 'followers[0].offset', 'list of 2 numbers'),
    ('followers[0].leader_link', 0.0, 'followers[].leader_link', 'no follower is linked'),
    ('graph.adjacency', [[0, 1, 0], [1, 0, 0], [0, 0, 0]], 'graph.adjacency', 'not connected'),
    ('graph.adjacency', [[1, 1, 1], [1, 0, 1], [1, 1, 0]], 'graph.adjacency[0][0]', 'self-loop'),
    ('graph.adjacency', [[0, 1, 1], [0, 0, 1], [1, 1, 0]], 'graph.adjacency[0][1]', 'asymmetric'),
    ('graph.adjacency', [[0, 1], [1, 0]], 'graph.adjacency', '3x3'),
    ('graph.adjacency', [[0, 1, -1], [1, 0, 1], [-1, 1, 0]], 'graph.adjacency[0][2]', '>= 0'),
    ('gains.observer.c4', 1.0e6, 'gains.observer', 'not Hurwitz'),
    ('gains.observer.c1', 300.0, 'gains.observer', 'unstable when sampled'),
    ('gains.estimator.kb1', 1.0, 'gains.estimator.kb1', 'Theorem 1'),
    ('gains.estimator.alpha_min', 0.03, 'gains.estimator.alpha_min', 'unstable when sampled'),
    ('variant.controller', 'pid', 'variant.controller', 'must be one of'),
    ('leader.trajectory', 'spiral', 'leader.trajectory', 'must be one of'),
    ('leader.radius', 2.0, 'leader.radius', 'unknown key'),
]


@pytest.mark.parametrize(('path', 'value', 'key', 'reason'), BAD,
                         ids=[f'{p}={v!r}'[:60] for p, v, _, _ in BAD])
def test_bad_scenarios_are_refused_naming_the_key(paper_dict, path, value, key, reason):
    data = mutate(paper_dict, path, delete=True) if value == 'DELETE' else \
        mutate(paper_dict, path, value)
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    assert info.value.key == key, str(info.value)
    assert reason in info.value.reason, str(info.value)
    assert str(info.value).startswith(key)


def test_unreadable_and_invalid_yaml_files(tmp_path):
    with pytest.raises(ConfigError, match='cannot read'):
        load_scenario(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('scenario: [unclosed\n')
    with pytest.raises(ConfigError, match='not valid YAML'):
        load_scenario(bad)


def test_h_matrix_positive_definite_for_valid_graphs():
    """Lemma 1: connected graph + one leader link -> H > 0 (checked on random graphs)."""
    from formation_control.core.graph import h_matrix, is_connected, random_connected_graph
    rng = np.random.default_rng(3)
    for n in (1, 2, 5, 20, 60):
        adjacency, links = random_connected_graph(n, n // 2, 1, rng)
        assert n == 1 or is_connected(adjacency)
        assert np.linalg.eigvalsh(h_matrix(adjacency, links)).min() > 0
    # and not without a leader link
    adjacency, _ = random_connected_graph(5, 2, 1, rng)
    assert np.linalg.eigvalsh(h_matrix(adjacency, np.zeros(5))).min() == pytest.approx(0, abs=1e-9)


# -- sampled kinematic gains (core/sampled.py) ----------------------------------------------

@pytest.mark.parametrize('controller, k1, accepted', [
    # shunting: k1 < A / (B T) = 2 / (1 * 0.01) = 200
    ('shunting', 199.0, True), ('shunting', 200.0, False), ('shunting', 1e9, False),
    # the baselines: k1 < 2 / T = 200
    ('backstepping', 199.0, True), ('backstepping', 200.0, False), ('smc', 1e9, False),
])
def test_k1_beyond_the_sampled_along_track_bound_is_refused(paper_dict, controller, k1,
                                                            accepted):
    data = mutate(paper_dict, 'variant.controller', controller)
    data.setdefault('gains', {}).setdefault('kinematic', {})['k1'] = k1
    if accepted:
        assert scenario_from_dict(data).gains.kinematic.k1 == k1
        return
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    assert info.value.key == 'gains.kinematic.k1'
    assert 'unstable when sampled at control_period 0.01 s' in info.value.reason
    assert 'below' in info.value.reason and '200' in info.value.reason


def test_the_along_track_bound_is_where_the_sampled_map_leaves_the_unit_circle():
    from formation_control.core import sampled
    from formation_control.core.kinematic import KinematicGains

    period = 0.01
    for a, b in ((2.0, 1.0), (5.0, 0.5), (0.5, 3.0)):
        limit = sampled.along_track_limit(KinematicGains(A=a, B=b), period, 'shunting')
        below = sampled.along_track_matrix(KinematicGains(k1=0.999 * limit, A=a, B=b), period)
        above = sampled.along_track_matrix(KinematicGains(k1=1.001 * limit, A=a, B=b), period)
        assert sampled.radius(below) < 1.0 < sampled.radius(above), (a, b)


def test_lateral_gains_unstable_when_sampled_are_refused(paper_dict):
    data = copy.deepcopy(paper_dict)
    data.setdefault('gains', {}).setdefault('kinematic', {})['k3'] = 300.0
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    assert info.value.key == 'gains.kinematic.k3'
    assert 'lateral-heading tracking error unstable when sampled' in info.value.reason
