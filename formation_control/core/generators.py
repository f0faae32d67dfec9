"""Generated teams: communication graphs, formations and whole scenarios.

Graphs are symmetric adjacency matrices with unit weights over n followers (index 0 is
follower 1): ``path``, ``ring``, ``star`` (follower 1 is the centre), ``complete``,
``k_nearest`` (each follower talks to its k nearest slots, made connected) and
``random`` (a random spanning tree plus random extra edges). Formations are offsets in
the leader's frame (x forward, y left), with the paper's sign convention slot = leader -
offset, so a positive x offset is behind the leader: ``line`` (abreast, one row behind
the leader), ``wedge`` (a V with the leader at its apex), ``circle`` (around the leader)
and ``grid`` (rows behind the leader). ``scenario_dict`` puts them together into a
complete scenario (plain data, as a YAML file holds it) that ``params.scenario_from_dict``
accepts; it leaves the gains out, so they are designed for its graph and period
(``core/design.py``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from formation_control.core.graph import is_connected
from formation_control.core.leader import LeaderParams, leader_state

GRAPHS = ('path', 'ring', 'star', 'complete', 'k_nearest', 'random')
FORMATIONS = ('line', 'wedge', 'circle', 'grid')
TRAJECTORIES = ('line', 'circle', 'sinusoid', 'figure_eight')
FRAMES = ('world', 'leader')

#: The section 4 robot (config/paper.yaml).
PAPER_ROBOT = {'m1': 0.36, 'm2': 0.3892, 'd1': 10.0, 'd2': 0.0, 'b': 0.75, 'c': 0.135,
               'r': 0.15}


def _symmetric(n: int, edges: list[tuple[int, int]]) -> np.ndarray:
    adjacency = np.zeros((n, n))
    for i, j in edges:
        if i != j:
            adjacency[i, j] = adjacency[j, i] = 1.0
    return adjacency


def path_graph(n: int) -> np.ndarray:
    """Followers in a chain 1 - 2 - ... - n."""
    return _symmetric(n, [(i, i + 1) for i in range(n - 1)])


def ring_graph(n: int) -> np.ndarray:
    """Close a chain into a cycle (a path for n < 3)."""
    edges = [(i, i + 1) for i in range(n - 1)]
    if n >= 3:
        edges.append((n - 1, 0))
    return _symmetric(n, edges)


def star_graph(n: int) -> np.ndarray:
    """Follower 1 at the centre, linked to every other follower."""
    return _symmetric(n, [(0, i) for i in range(1, n)])


def complete_graph(n: int) -> np.ndarray:
    """Every follower talks to every other."""
    return np.ones((n, n)) - np.eye(n)


def k_nearest_graph(positions: np.ndarray, k: int) -> np.ndarray:
    """Each follower linked to its k nearest neighbours (by position), symmetric, connected.

    Components left unconnected are joined by their closest pair of followers, so the
    result is connected whatever k (at least 1) is.
    """
    positions = np.asarray(positions, dtype=float)
    n = positions.shape[0]
    dist = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    np.fill_diagonal(dist, np.inf)
    edges = [(i, int(j)) for i in range(n) for j in np.argsort(dist[i])[:min(k, n - 1)]]
    adjacency = _symmetric(n, edges)
    while n > 1 and not is_connected(adjacency):
        component = _component(adjacency, 0)
        inside = np.zeros(n, bool)
        inside[component] = True
        cross = np.where(inside[:, None] & ~inside[None, :], dist, np.inf)
        i, j = np.unravel_index(np.argmin(cross), cross.shape)
        adjacency[i, j] = adjacency[j, i] = 1.0
    return adjacency


def _component(adjacency: np.ndarray, start: int) -> list[int]:
    seen, frontier = {start}, [start]
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(adjacency[i] > 0):
            if int(j) not in seen:
                seen.add(int(j))
                frontier.append(int(j))
    return sorted(seen)


def random_graph(n: int, rng: np.random.Generator, extra_edges: int | None = None
                 ) -> np.ndarray:
    """Make a random spanning tree (each new follower joins a random earlier one) + extra edges.

    ``extra_edges`` defaults to n // 2 random pairs (repeats and self-pairs are skipped).
    """
    order = rng.permutation(n)
    edges = [(int(order[k]), int(order[rng.integers(0, k)])) for k in range(1, n)]
    for _ in range(n // 2 if extra_edges is None else extra_edges):
        i, j = rng.integers(0, n, size=2)
        edges.append((int(i), int(j)))
    return _symmetric(n, edges)


def graph(kind: str, n: int, rng: np.random.Generator | None = None,
          positions: np.ndarray | None = None, k: int = 3, extra_edges: int | None = None
          ) -> np.ndarray:
    """Return the adjacency of a graph of kind ``kind`` (one of GRAPHS) over n followers.

    ``positions`` (n, 2) and ``k`` make a k_nearest graph; ``rng`` and ``extra_edges``
    a random one.
    """
    if n < 1:
        raise ValueError(f'a team needs at least one follower, got {n}')
    if kind == 'path':
        return path_graph(n)
    if kind == 'ring':
        return ring_graph(n)
    if kind == 'star':
        return star_graph(n)
    if kind == 'complete':
        return complete_graph(n)
    if kind == 'k_nearest':
        if positions is None:
            raise ValueError('a k_nearest graph needs the followers\' positions')
        return k_nearest_graph(positions, k)
    if kind == 'random':
        return random_graph(n, np.random.default_rng(0) if rng is None else rng, extra_edges)
    raise ValueError(f'unknown graph kind {kind!r}; choose one of {list(GRAPHS)}')


def leader_link_indices(n: int, count: int, rng: np.random.Generator | None = None
                        ) -> np.ndarray:
    """Which followers hear the leader: ``count`` of them, spread evenly or drawn by ``rng``.

    Without ``rng`` the choice is deterministic: index 0 (follower 1) and then evenly
    spaced ids, so a path is linked at its end (its hardest case) and a star at its centre.
    """
    count = min(max(int(count), 1), n)
    if rng is not None:
        return np.sort(rng.choice(n, size=count, replace=False))
    return np.unique(np.floor(np.arange(count) * n / count).astype(int))


def formation(kind: str, n: int, spacing: float = 3.0) -> np.ndarray:
    """Offsets (n, 2) in the leader's frame (x forward, y left), slot = leader - offset."""
    if n < 1:
        raise ValueError(f'a team needs at least one follower, got {n}')
    s = float(spacing)
    k = np.arange(n)
    if kind == 'line':         # one row abreast, one spacing behind the leader
        return np.stack([np.full(n, s), (k - (n - 1) / 2.0) * s], axis=-1)
    if kind == 'wedge':        # a V: rows 1, 1, 2, 2, ... back, alternately right and left
        row = k // 2 + 1
        side = np.where(k % 2 == 0, 1.0, -1.0)
        return np.stack([row * s, side * row * s], axis=-1)
    if kind == 'circle':       # around the leader, neighbours one spacing apart
        radius = s if n < 3 else max(s, s / (2.0 * math.sin(math.pi / n)))   # chord = s
        angle = 2.0 * math.pi * k / n
        return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    if kind == 'grid':         # rows of ceil(sqrt(n)) behind the leader
        cols = int(math.ceil(math.sqrt(n)))
        return np.stack([s * (1 + k // cols), s * (k % cols - (cols - 1) / 2.0)], axis=-1)
    raise ValueError(f'unknown formation {kind!r}; choose one of {list(FORMATIONS)}')


def rotate(offsets: np.ndarray, angle: float) -> np.ndarray:
    """Rotate offsets (..., 2) by ``angle`` [rad] (leader frame -> world frame)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.stack([c * offsets[..., 0] - s * offsets[..., 1],
                     s * offsets[..., 0] + c * offsets[..., 1]], axis=-1)


def leader_section(kind: str, heading: float = 0.0, origin: tuple[float, float] = (0.0, 0.0),
                   speed: float = 1.0, min_radius: float = 0.0) -> dict[str, Any]:
    """Return a leader section of kind ``kind`` (one of TRAJECTORIES).

    Moderate paths: a 25 m circle, a sinusoid of 3 m amplitude at 0.15 rad/s (heading
    swings of 24 degrees, tightest radius 15 m), a figure-eight 30 m wide (tightest radius
    about 3 m at the ends of its loops, reached after about 50 s). ``min_radius`` [m]
    widens them so that no turn is tighter (a formation in the leader's frame needs its
    slots to stay on the outer side of the turning centre).
    """
    base = {'trajectory': kind, 'origin': [float(origin[0]), float(origin[1])],
            'heading': float(heading), 'speed_ramp': 2.0}
    if kind == 'line':
        return {**base, 'speed': speed}
    if kind == 'circle':
        return {**base, 'speed': speed, 'radius': max(25.0, min_radius), 'clockwise': False}
    if kind == 'sinusoid':      # curvature a f^2 at the crests
        frequency = 0.15
        amplitude = min(3.0, 1.0 / (max(min_radius, 1e-9) * frequency ** 2))
        return {**base, 'speed': speed, 'amplitude': amplitude, 'frequency': frequency,
                'phase': 0.0}
    if kind == 'figure_eight':  # tightest radius about A / 4.8, at the ends of the loops
        amplitude = max(15.0, 4.8 * min_radius)
        return {**base, 'amplitude': amplitude, 'frequency': 0.9 * speed / amplitude}
    raise ValueError(f'unknown trajectory {kind!r}; choose one of {list(TRAJECTORIES)}')


def _disturbance(rng: np.random.Generator) -> dict[str, Any]:
    """Disturbances of the paper scenario's size: bias + amplitude sin(frequency t + phase)."""
    def signal(bias: float, amp: tuple[float, float]) -> dict[str, float]:
        return {'bias': float(rng.uniform(-bias, bias)), 'amplitude': float(rng.uniform(*amp)),
                'frequency': float(rng.uniform(0.3, 0.8)),
                'phase': float(rng.uniform(0.0, 2.0 * math.pi))}
    return {'delta1': signal(0.3, (0.1, 0.5)), 'delta2': signal(0.1, (0.1, 0.3))}


def scenario_dict(followers: int, graph_kind: str = 'random', formation_kind: str = 'wedge',
                  leader_links: int = 1, seed: int = 0, trajectory: str = 'sinusoid',
                  heading: float | None = None, frame: str = 'world', spacing: float = 3.0,
                  duration: float = 30.0, control_period: float = 0.01,
                  plant_substeps: int = 10, position_spread: float = 1.0,
                  heading_spread: float = 0.5, random_links: bool = False,
                  nearest: int = 3, extra_edges: int | None = None,
                  leader: dict[str, Any] | None = None, name: str | None = None
                  ) -> dict[str, Any]:
    """Return a complete scenario (plain data) for a generated team; gains are left out.

    Offsets come from ``formation_kind``; in the ``world`` frame (the paper's) they are
    the leader-frame shape turned to the leader's initial heading, so the formation starts
    behind the leader. Initial poses are uniformly within ``position_spread`` [m] of the
    slot at t = 0 and within ``heading_spread`` [rad] of the leader's heading. The
    followers linked to the leader are spread evenly over the ids (``leader_link_indices``)
    or, with ``random_links``, drawn from the seed; so are the random graph, poses and
    disturbances. ``heading`` (default: drawn from the seed) turns the whole trajectory.
    ``nearest`` is the k of a k_nearest graph, ``extra_edges`` the number of random pairs
    added to a random graph's spanning tree (default n // 2). ``leader`` replaces the
    generated leader section (``trajectory`` and ``heading`` are then not used).
    """
    if frame not in FRAMES:
        raise ValueError(f'unknown formation frame {frame!r}; choose one of {list(FRAMES)}')
    rng = np.random.default_rng(seed)
    n = int(followers)
    if heading is None:
        heading = float(rng.uniform(-math.pi, math.pi))
    shape = formation(formation_kind, n, spacing)
    # a leader-frame slot must stay outside the turning centre: radius >= 3 |offset_y|
    min_radius = 3.0 * float(np.abs(shape[:, 1]).max()) if frame == 'leader' else 0.0
    if leader is None:
        leader = leader_section(trajectory, heading=heading, min_radius=min_radius)
    values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                              for k, v in leader.items()}
    params = LeaderParams(**values)
    start = leader_state(params, 0.0)
    world = rotate(shape, float(start[2]))
    offsets = shape if frame == 'leader' else world
    slots = start[:2] - world
    adjacency = graph(graph_kind, n, rng=rng, positions=slots, k=nearest,
                      extra_edges=extra_edges)
    linked = leader_link_indices(n, leader_links, rng if random_links else None)
    entries = []
    for i in range(n):
        position = slots[i] + rng.uniform(-position_spread, position_spread, 2)
        theta = float(start[2] + rng.uniform(-heading_spread, heading_spread))
        entry = {'id': i + 1, 'offset': [float(offsets[i, 0]), float(offsets[i, 1])],
                 'initial_pose': [float(position[0]), float(position[1]), theta],
                 'leader_link': 1.0 if i in linked else 0.0,
                 'disturbance': _disturbance(rng)}
        if frame == 'leader':
            entry['offset_frame'] = 'leader'
        entries.append(entry)
    label = name or f'{graph_kind}-{n}-{formation_kind}'
    return {
        'scenario': {'name': label, 'duration': float(duration),
                     'control_period': float(control_period), 'plant_substeps': plant_substeps,
                     'seed': int(seed)},
        'leader': leader,
        'robot': dict(PAPER_ROBOT),
        'followers': entries,
        'graph': {'adjacency': adjacency.tolist()},
    }
