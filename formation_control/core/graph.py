"""Communication graph: adjacency, Laplacian L, H = L + diag(a_i0), checks (Lemma 1)."""

from __future__ import annotations

import numpy as np


def laplacian(adjacency: np.ndarray) -> np.ndarray:
    """Graph Laplacian L = D - A of the followers' graph."""
    return np.diag(adjacency.sum(axis=1)) - adjacency


def h_matrix(adjacency: np.ndarray, leader_links: np.ndarray) -> np.ndarray:
    """H = L + diag(a_10, ..., a_n0), positive definite by Lemma 1."""
    return laplacian(adjacency) + np.diag(leader_links)


def is_connected(adjacency: np.ndarray) -> bool:
    """Whether the undirected graph is connected (breadth-first search)."""
    n = adjacency.shape[0]
    if n == 0:
        return False
    seen = {0}
    frontier = [0]
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(adjacency[i] > 0):
            if int(j) not in seen:
                seen.add(int(j))
                frontier.append(int(j))
    return len(seen) == n


def reaches_leader(adjacency: np.ndarray, leader_links: np.ndarray) -> np.ndarray:
    """Boolean per follower: is there a path from it to a follower that hears the leader."""
    n = adjacency.shape[0]
    reached = leader_links > 0
    frontier = [int(i) for i in np.flatnonzero(reached)]
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(adjacency[i] > 0):
            if not reached[j]:
                reached[j] = True
                frontier.append(int(j))
    return reached if n else np.zeros(0, bool)


def neighbour_table(adjacency: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour indices and weights, padded to the maximum degree (weight 0 pads).

    Returns (index (N, D) int, weight (N, D) float); padding indexes the follower itself.
    """
    n = adjacency.shape[0]
    lists = [np.flatnonzero(adjacency[i] > 0) for i in range(n)]
    width = max((len(x) for x in lists), default=0)
    index = np.tile(np.arange(n)[:, None], (1, width))
    weight = np.zeros((n, width))
    for i, js in enumerate(lists):
        index[i, :len(js)] = js
        weight[i, :len(js)] = adjacency[i, js]
    return index, weight


def random_connected_graph(n: int, extra_edges: int, leader_links: int,
                           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Make a random connected graph: a random spanning tree plus extra unit edges.

    Returns (adjacency (n, n), leader_links (n,)) with ``leader_links`` followers linked.
    """
    adjacency = np.zeros((n, n))
    order = rng.permutation(n)
    for k in range(1, n):
        i, j = order[k], order[rng.integers(0, k)]
        adjacency[i, j] = adjacency[j, i] = 1.0
    for _ in range(extra_edges):
        i, j = rng.integers(0, n, size=2)
        if i != j:
            adjacency[i, j] = adjacency[j, i] = 1.0
    links = np.zeros(n)
    links[rng.choice(n, size=min(max(leader_links, 1), n), replace=False)] = 1.0
    return adjacency, links
