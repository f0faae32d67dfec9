"""Generated scenarios: the paper's robot, leader and gains with N followers.

Used by the benchmarks and by tests that need larger teams: followers on a grid of slots
behind the leader, a random connected graph (a spanning tree plus extra edges) with
several followers linked to the leader (weights scaled down for high degrees), random
initial poses near the slots and random
disturbances of the paper scenario's size.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from formation_control.core.graph import random_connected_graph
from formation_control.core.leader import leader_state
from formation_control.core.model import DisturbanceParams, Sinusoid
from formation_control.core.params import FollowerSpec, Scenario


def team_scenario(base: Scenario, n: int, seed: int = 0, leader_links: int | None = None,
                  extra_edges: int | None = None, spread: float = 2.0) -> Scenario:
    """Return ``base`` with ``n`` generated followers (ids 1..n) and a random graph."""
    rng = np.random.default_rng(seed)
    links = max(1, n // 10) if leader_links is None else leader_links
    adjacency, a0 = random_connected_graph(n, n if extra_edges is None else extra_edges,
                                           links, rng)
    # Scale the weights so that no follower's total weight exceeds the paper graph's (3):
    # the sampled consensus stays stable with the paper's gains at any degree.
    scale = min(1.0, 3.0 / float((adjacency.sum(axis=1) + a0).max()))
    adjacency, a0 = adjacency * scale, a0 * scale
    start = leader_state(base.leader, 0.0)
    cols = int(np.ceil(np.sqrt(n)))
    followers = []
    for i in range(n):
        offset = (3.0 + 2.0 * (i // cols), 2.0 * (i % cols) - (cols - 1))
        slot = start[:2] - np.array(offset)
        pose = (*(slot + rng.uniform(-spread, spread, 2)), float(rng.uniform(-0.5, 0.5)))
        dist = DisturbanceParams(
            Sinusoid(*rng.uniform([-0.3, 0.1, 0.3, 0.0], [0.3, 0.5, 0.8, 6.28])),
            Sinusoid(*rng.uniform([-0.1, 0.1, 0.3, 0.0], [0.1, 0.3, 0.8, 6.28])))
        followers.append(FollowerSpec(id=i + 1, offset=offset, initial_pose=pose,
                                      leader_link=float(a0[i]), disturbance=dist))
    return dataclasses.replace(base, followers=tuple(followers), adjacency=adjacency)
