"""Gain design: stable by construction on any graph, Theorem 1 kept, refusals that work."""

from __future__ import annotations

import copy
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_control.core import design, engine, estimator, generators, observer
from formation_control.core.leader import acceleration_bounds, slot_positions
from formation_control.core.params import ConfigError, load_scenario, scenario_from_dict

PAPER = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'
PAPER_DICT = yaml.safe_load(PAPER.read_text())
PERIOD = 0.01


def graphs(rng: np.random.Generator) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Stars, paths, rings, complete, k-nearest and random graphs up to N = 100.

    Leader links: one at follower 1, one at the last follower, a random subset, and all.
    """
    out = []
    for n in (1, 2, 3, 5, 10, 30, 100):
        positions = rng.uniform(-20, 20, (n, 2))
        kinds = {'path': generators.path_graph(n), 'ring': generators.ring_graph(n),
                 'star': generators.star_graph(n), 'complete': generators.complete_graph(n),
                 'k_nearest': generators.k_nearest_graph(positions, 3),
                 'random': generators.random_graph(n, rng)}
        for kind, adjacency in kinds.items():
            for label, links in (('first', [0]), ('last', [n - 1]),
                                 ('random', rng.choice(n, size=max(1, n // 4), replace=False)),
                                 ('all', range(n))):
                a0 = np.zeros(n)
                a0[list(links)] = rng.uniform(0.5, 2.0) if label == 'random' else 1.0
                out.append((f'{kind}-{n}-{label}', adjacency, a0))
    return out


GRAPHS = graphs(np.random.default_rng(11))


def designed_estimator(period: float = PERIOD, weight: float = 1.0) -> estimator.EstimatorGains:
    scn = load_scenario(PAPER)
    dv, dw = acceleration_bounds(scn.leader, scn.scenario.duration)
    return design.design_estimator(period, dv, dw, weight=weight)


@pytest.mark.parametrize('period', [0.001, 0.01, 0.05])
def test_designed_consensus_is_convex_on_every_graph(period):
    """T (k_a + k_b/alpha_min) <= 1 and T k_x <= 1: every follower's update is convex."""
    gains = designed_estimator(period)
    slope = max(gains.ka1 + gains.kb1 / gains.alpha_min, gains.ka2 + gains.kb2 / gains.alpha_min)
    assert period * slope <= 1.0 + 1e-12
    assert period * max(gains.kx, gains.ky, gains.ktheta) <= 1.0 + 1e-12
    for name, adjacency, a0 in GRAPHS:
        a0 = design.effective_leader_links(adjacency, a0, gains.leader_share)
        for gain in (slope, gains.kx):
            step = design.step_per_follower(adjacency, a0, period, gain, normalised=True)
            assert design.is_convex(adjacency, a0, step), name


def test_designed_consensus_has_spectral_radius_below_1_on_every_graph_at_100_hz():
    """The linearised sampled map at the tanh's steepest slope, N up to 100."""
    gains = designed_estimator(PERIOD)
    slope = max(gains.ka1 + gains.kb1 / gains.alpha_min, gains.ka2 + gains.kb2 / gains.alpha_min)
    for name, adjacency, a0 in GRAPHS:
        for share in (0.0, gains.leader_share):
            links = design.effective_leader_links(adjacency, a0, share)
            for gain in (slope, gains.kx):
                step = design.step_per_follower(adjacency, links, PERIOD, gain, normalised=True)
                assert design.consensus_radius(adjacency, links, step) < 1.0, name


def test_designed_gains_for_the_paper_consensus_are_stable_on_every_graph():
    """The un-normalised sum (eq 3) with designed gains divided by the largest weight."""
    for name, adjacency, a0 in GRAPHS:
        weight = float(np.max(adjacency.sum(axis=1) + a0))
        gains = designed_estimator(weight=weight)
        slope = gains.ka1 + gains.kb1 / gains.alpha_min
        for gain in (slope, gains.kx):
            step = design.step_per_follower(adjacency, a0, PERIOD, gain, normalised=False)
            assert design.consensus_radius(adjacency, a0, step) < 1.0, name


def test_designed_gains_keep_theorem_1():
    for trajectory in generators.TRAJECTORIES:
        data = generators.scenario_dict(4, 'ring', 'wedge', trajectory=trajectory, seed=3)
        scn = scenario_from_dict(data)
        dv, dw = acceleration_bounds(scn.leader, scn.scenario.duration)
        assert scn.gains.estimator.kb1 >= dv and scn.gains.estimator.kb2 >= dw


def test_designed_observer_is_the_papers_yaml_at_100_hz_and_stable_when_slower():
    robot = load_scenario(PAPER).robot
    chosen = load_scenario(PAPER).gains.observer
    at_100 = design.design_observer(robot, 0.01)
    for name in ('c1', 'c2', 'c3', 'c4', 'c5'):
        assert getattr(at_100, name) == pytest.approx(getattr(chosen, name), rel=0.02)
    for period in (0.001, 0.02, 0.05, 0.1):
        gains = design.design_observer(robot, period)
        assert observer.continuous_poles(robot, gains).real.max() < 0
        assert observer.discrete_radius(robot, gains, period) < 1.0


@settings(max_examples=200, deadline=None)
@given(own=st.floats(-5, 5), neighbours=st.lists(st.floats(-5, 5), min_size=0, max_size=6),
       weights=st.lists(st.floats(0.1, 3.0), min_size=6, max_size=6),
       leader=st.floats(-5, 5), linked=st.booleans(), t=st.floats(0.0, 50.0),
       lost=st.lists(st.booleans(), min_size=7, max_size=7), configured=st.booleans())
def test_every_designed_velocity_update_is_a_convex_combination(own, neighbours, weights,
                                                                leader, linked, t, lost,
                                                                configured):
    """The nonlinear step itself (any error, any alpha(t)) stays in the hull of its inputs.

    Also when messages were lost (``lost``): normalised by the configured weights, what was
    not heard keeps its weight on the follower's own value.
    """
    gains = designed_estimator()
    d = len(neighbours)
    est = np.zeros(5)
    est[3] = est[4] = own
    nbr = np.zeros((d, 5))
    nbr[:, 3] = nbr[:, 4] = neighbours
    lead = np.zeros(5)
    lead[3] = lead[4] = leader
    w_all = np.array(weights[:d])
    heard_nbr = ~np.array(lost[:d], dtype=bool) if configured else np.ones(d, bool)
    heard_leader = linked and not (configured and lost[6])
    gain = np.array(1.0 if heard_leader else 0.0)
    w = np.where(heard_nbr, w_all, 0.0)
    extra = {'degree': np.array(w_all.sum()), 'leader_link': np.array(1.0 if linked else 0.0)} \
        if configured else {}
    err = estimator.consensus_error(est, nbr, w, lead, gain, normalise=True,
                                    leader_share=gains.leader_share, **extra)
    new = estimator.estimator_step(est, estimator.estimator_rate(est, err, gains, t), PERIOD)
    heard = [own, *np.array(neighbours)[heard_nbr]] + ([leader] if heard_leader else [])
    for channel in (3, 4):
        assert min(heard) - 1e-12 <= new[channel] <= max(heard) + 1e-12


#: config/paper.yaml's gains before the design (the printed k_a, k_b; k_x 20, alpha_min 0.2),
#: with which the issue's larger teams were refused or did not converge.
PRINTED = {'estimator': {'ka1': 15.0, 'ka2': 15.0, 'kb1': 5.0, 'kb2': 5.0, 'kx': 20.0,
                         'ky': 20.0, 'ktheta': 20.0, 'c': 1.0, 'alpha_min': 0.2},
           **{k: v for k, v in PAPER_DICT['gains'].items() if k != 'estimator'}}


def paper_gains_on(data: dict, consensus: str = 'paper') -> dict:
    data = copy.deepcopy(data)
    data['gains'] = copy.deepcopy(PRINTED)
    data['variant'] = {'consensus': consensus}
    return data


def issue_cases() -> list[tuple[str, dict]]:
    random10 = generators.scenario_dict(10, 'random', 'grid', leader_links=2, seed=1)
    star8 = generators.scenario_dict(8, 'star', 'wedge', seed=1)
    for f in star8['followers']:       # a leaf hears the leader, not the centre
        f['leader_link'] = 1.0 if f['id'] == 2 else 0.0
    return [('random10', random10), ('star8', star8)]


@pytest.mark.parametrize(('name', 'data'), issue_cases(), ids=[n for n, _ in issue_cases()])
def test_refused_gains_name_remedies_that_work(name, data):
    """The paper's gains on larger graphs are refused; each remedy in the message passes."""
    bad = paper_gains_on(data)
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(bad)
    assert info.value.key == 'gains.estimator.alpha_min'
    reason = info.value.reason
    assert 'spectral radius' in reason and 'stable with' in reason
    remedies = reason.split('stable with ', 1)[1].split(', or ')
    assert any('leave gains.estimator out' in r for r in remedies)
    tried = 0
    for remedy in remedies:
        fixed = copy.deepcopy(bad)
        if remedy.startswith('leave gains.estimator out'):
            del fixed['gains']['estimator']
        else:
            for key, value in re.findall(r'(\w+) [<>]= ([0-9.e+-]+)', remedy):
                if key == 'control_period':
                    fixed['scenario']['control_period'] = float(value)
                else:
                    fixed['gains']['estimator'][key] = float(value)
        scenario_from_dict(fixed)     # does not raise
        tried += 1
    assert tried >= 3


def test_explicit_gains_still_validated_under_normalised_consensus():
    data = paper_gains_on(generators.scenario_dict(6, 'path', 'line', seed=2), 'normalised')
    data['gains']['estimator']['alpha_min'] = 0.03      # T (k_a + k_b/alpha) = 1.8 > 1
    data['gains']['estimator']['kb1'] = data['gains']['estimator']['kb2'] = 5.0
    try:
        scenario_from_dict(data)
    except ConfigError as exc:       # not convex; refused only if the radius says so
        assert 'spectral radius' in exc.reason
    data['gains']['estimator']['alpha_min'] = 0.001
    with pytest.raises(ConfigError, match='unstable when sampled'):
        scenario_from_dict(data)


def test_gains_may_be_left_out_group_by_group():
    data = copy.deepcopy(PAPER_DICT)
    del data['gains']['estimator']
    free = scenario_from_dict(data)
    assert free.gains.observer.c1 == PAPER_DICT['gains']['observer']['c1']
    # the paper's consensus: the designed gains are divided by the largest weight, 3
    summed = scenario_from_dict({**data, 'variant': {'consensus': 'paper'}})
    assert summed.gains.estimator.ka1 == pytest.approx(free.gains.estimator.ka1 / 3.0)
    assert summed.gains.estimator.alpha_min == pytest.approx(3.0 * free.gains.estimator.alpha_min)
    del data['gains']
    again = scenario_from_dict(data)
    assert scenario_from_dict(again.to_dict()).to_dict() == again.to_dict()
    with pytest.raises(ConfigError, match='gains.estimatr'):
        scenario_from_dict({**data, 'gains': {'estimatr': {}}})


def designed_paper():
    data = copy.deepcopy(PAPER_DICT)
    del data['gains']
    data['variant'].pop('consensus')
    return scenario_from_dict(data)


def slot_errors(scn, run) -> np.ndarray:
    offsets = np.array([f.offset for f in scn.followers], float)
    slots = slot_positions(run.leader, offsets, scn.leader_frame)
    return np.linalg.norm(run.truth[..., :2] - slots, axis=-1)


@pytest.mark.parametrize('which', ['paper.yaml', 'designed', 'printed'])
def test_the_paper_scenario_converges_with_its_gains_and_with_the_designed_ones(which):
    """At least as well as with the gains before the design (final 0.028/0.040/0.038 m)."""
    if which == 'paper.yaml':
        scn = load_scenario(PAPER)
    elif which == 'designed':
        scn = designed_paper()
    else:
        scn = scenario_from_dict(paper_gains_on(PAPER_DICT))
    run = engine.run(scn)
    err = slot_errors(scn, run)
    assert err[run.t >= 20.0].max() < 0.05
    assert np.all(err[-1] <= np.array([0.028, 0.040, 0.038]) + 5e-4)


def test_sampled_stable_accepts_the_paper_triangle_but_not_a_faster_one():
    scn = scenario_from_dict(paper_gains_on(PAPER_DICT))
    g = scn.gains.estimator
    slope = g.ka1 + g.kb1 / g.alpha_min
    step = design.step_per_follower(scn.adjacency, scn.leader_links, PERIOD, slope, False)
    assert not design.is_convex(scn.adjacency, scn.leader_links, step)    # 0.4 * 3 > 1
    assert design.consensus_radius(scn.adjacency, scn.leader_links, step) < 1.0
    limit = design.largest_stable_scale(scn.adjacency, scn.leader_links, step)
    assert design.consensus_radius(scn.adjacency, scn.leader_links, 1.01 * limit * step) >= 1.0
    assert design.consensus_radius(scn.adjacency, scn.leader_links, 0.99 * limit * step) < 1.0


def test_follower_gains_table_in_the_papers_form():
    scn = designed_paper()
    rows = design.follower_gains(scn.gains.estimator, scn.adjacency, scn.leader_links)
    # follower 1 hears the leader: a_10 raised to 9 d_1 = 18, w_1 = 20
    assert [r['weight'] for r in rows] == pytest.approx([20.0, 2.0, 2.0])
    assert rows[0]['leader'] == pytest.approx(18.0)
    assert rows[0]['ka1'] == pytest.approx(scn.gains.estimator.ka1 / 20.0)
    assert rows[1]['alpha_min'] == pytest.approx(2.0 * scn.gains.estimator.alpha_min)
    assert dataclasses.asdict(scn.gains.estimator)['kb1'] == rows[2]['kb1']
