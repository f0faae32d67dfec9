"""Generators: graphs (connected, the right degrees), formation shapes, whole scenarios."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from formation_control.core import generators
from formation_control.core.graph import is_connected
from formation_control.core.leader import LeaderParams, leader_state, slot_positions
from formation_control.core.params import scenario_from_dict

SIZES = (1, 2, 3, 4, 7, 30)


def degrees(adjacency: np.ndarray) -> list[int]:
    return [int(d) for d in adjacency.sum(axis=1)]


def assert_simple_graph(adjacency: np.ndarray) -> None:
    np.testing.assert_array_equal(adjacency, adjacency.T)
    assert np.all(np.diag(adjacency) == 0)
    assert set(np.unique(adjacency)) <= {0.0, 1.0}
    assert is_connected(adjacency)


@pytest.mark.parametrize('n', SIZES)
def test_path_ring_star_complete_have_their_degrees(n):
    path, ring = generators.path_graph(n), generators.ring_graph(n)
    star, complete = generators.star_graph(n), generators.complete_graph(n)
    for adjacency in (path, ring, star, complete):
        assert_simple_graph(adjacency)
    if n >= 2:
        assert degrees(path) == [1] + [2] * (n - 2) + [1]
        assert degrees(star) == [n - 1] + [1] * (n - 1)
    assert degrees(complete) == [n - 1] * n
    assert degrees(ring) == ([2] * n if n >= 3 else degrees(path))
    assert path.sum() / 2 == n - 1 and star.sum() / 2 == n - 1


@pytest.mark.parametrize(('n', 'k', 'seed'),
                         list(itertools.product((2, 5, 30), (1, 2, 4), (0, 1))))
def test_k_nearest_links_each_follower_to_its_nearest_and_is_connected(n, k, seed):
    rng = np.random.default_rng(seed)
    # two far clusters, so that the k-nearest graph alone would fall apart
    positions = np.concatenate([rng.uniform(0, 5, (n // 2, 2)),
                                rng.uniform(100, 105, (n - n // 2, 2))])
    adjacency = generators.k_nearest_graph(positions, k)
    assert_simple_graph(adjacency)
    dist = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    np.fill_diagonal(dist, np.inf)
    for i in range(n):
        for j in np.argsort(dist[i])[:min(k, n - 1)]:
            assert adjacency[i, j] == 1.0
    assert min(degrees(adjacency)) >= min(k, n - 1)


@pytest.mark.parametrize('seed', range(20))
def test_random_graphs_are_connected_with_a_spanning_tree_at_least(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 40))
    adjacency = generators.random_graph(n, rng, extra_edges=int(rng.integers(0, n + 1)))
    assert_simple_graph(adjacency)
    assert adjacency.sum() / 2 >= n - 1


def test_leader_links_spread_evenly_or_drawn():
    assert list(generators.leader_link_indices(10, 1)) == [0]
    assert list(generators.leader_link_indices(10, 3)) == [0, 3, 6]
    assert list(generators.leader_link_indices(4, 9)) == [0, 1, 2, 3]
    drawn = generators.leader_link_indices(30, 5, np.random.default_rng(2))
    assert len(set(drawn)) == 5 and all(0 <= i < 30 for i in drawn)


@pytest.mark.parametrize('n', (1, 2, 5, 9, 16))
def test_formation_shapes(n):
    s = 3.0
    line = generators.formation('line', n, s)
    assert np.allclose(line[:, 0], s)                        # one row, one spacing behind
    assert np.allclose(np.diff(line[:, 1]), s) and abs(line[:, 1].mean()) < 1e-12
    wedge = generators.formation('wedge', n, s)
    assert np.all(wedge[:, 0] > 0)                           # all behind the apex (leader)
    assert np.allclose(np.abs(wedge[:, 1]), wedge[:, 0])     # on the two 45-degree arms
    if n >= 2:
        assert np.allclose(wedge[0], [s, s]) and np.allclose(wedge[1], [s, -s])
    circle = generators.formation('circle', n, s)
    radius = np.linalg.norm(circle, axis=1)
    assert np.allclose(radius, radius[0]) and radius[0] >= s
    if n >= 2:
        gaps = np.linalg.norm(circle - np.roll(circle, 1, axis=0), axis=1)
        assert np.allclose(gaps, gaps[0]) and gaps[0] >= s - 1e-9
    grid = generators.formation('grid', n, s)
    cols = math.ceil(math.sqrt(n))
    assert np.all(grid[:, 0] >= s) and len(np.unique(grid[:, 0])) == math.ceil(n / cols)
    for shape in (line, wedge, circle, grid):               # no two slots closer than s
        if n >= 2:
            gap = np.linalg.norm(shape[:, None] - shape[None], axis=-1)
            assert gap[~np.eye(n, dtype=bool)].min() >= s - 1e-9


def test_unknown_kinds_are_refused():
    with pytest.raises(ValueError, match='unknown graph kind'):
        generators.graph('tree', 4)
    with pytest.raises(ValueError, match='unknown formation'):
        generators.formation('blob', 4)
    with pytest.raises(ValueError, match='unknown trajectory'):
        generators.leader_section('spiral')


#: Every graph kind with every formation, trajectory and frame at least once (a Latin-style
#: selection of the 192 combinations, fixed so the test list is the same at every run).
COMBINATIONS = [(g, f, t, fr) for i, (g, f, t, fr) in enumerate(itertools.product(
    generators.GRAPHS, generators.FORMATIONS, generators.TRAJECTORIES, generators.FRAMES))
    if i % 5 == 0 or (f == 'wedge' and fr == 'world')]


@pytest.mark.parametrize(('kind', 'shape', 'trajectory', 'frame'), COMBINATIONS)
def test_generated_scenarios_are_valid_and_start_near_their_slots(kind, shape, trajectory,
                                                                  frame):
    data = generators.scenario_dict(12, kind, shape, leader_links=2, seed=4,
                                    trajectory=trajectory, frame=frame)
    scn = scenario_from_dict(data)          # validated: connected, linked, stable gains
    assert scn.robot_ids == list(range(1, 13))
    assert sum(f.leader_link > 0 for f in scn.followers) == 2
    offsets = np.array([f.offset for f in scn.followers])
    slots = slot_positions(leader_state(scn.leader, 0.0), offsets, scn.leader_frame)
    poses = np.array([f.initial_pose for f in scn.followers])
    assert np.all(np.abs(poses[:, :2] - slots) <= 1.0 + 1e-9)
    heading = leader_state(scn.leader, 0.0)[2]
    assert np.all(np.abs(np.angle(np.exp(1j * (poses[:, 2] - heading)))) <= 0.5 + 1e-9)
    # the world-frame formation is the same shape turned to the leader's start heading
    world = generators.rotate(generators.formation(shape, 12), heading)
    expected = world if frame == 'world' else generators.formation(shape, 12)
    np.testing.assert_allclose(offsets, expected, atol=1e-12)
    assert all(f.offset_frame == frame for f in scn.followers)


def test_scenario_dict_is_reproducible_from_its_seed():
    a = generators.scenario_dict(9, 'random', 'grid', leader_links=3, seed=5, random_links=True)
    b = generators.scenario_dict(9, 'random', 'grid', leader_links=3, seed=5, random_links=True)
    c = generators.scenario_dict(9, 'random', 'grid', leader_links=3, seed=6, random_links=True)
    assert a == b and a != c


def test_leader_frame_trajectories_are_wide_enough_for_the_formation():
    data = generators.scenario_dict(15, 'path', 'line', trajectory='sinusoid', frame='leader',
                                    seed=1)
    widest = max(abs(f['offset'][1]) for f in data['followers'])
    p = data['leader']
    kappa = p['amplitude'] * p['frequency'] ** 2          # a sinusoid's tightest curvature
    assert kappa * widest <= 1.0 / 3.0 + 1e-12
    scenario_from_dict(data)       # the leader-frame feasibility check passes
    LeaderParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in p.items()})
