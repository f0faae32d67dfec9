"""Every follower's inbox at once, for the in-process engine (the rules of core.inbox).

:class:`TeamInbox` gives each step of the whole team what each follower node's
:class:`~formation_control.core.inbox.Inbox` gives it where nothing is lost: the same
:class:`~formation_control.core.inbox.Link` rules and the same
:func:`~formation_control.core.inbox.information_age`, on arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from formation_control.core import graph
from formation_control.core.inbox import STALE_AFTER_S, Link, information_age, max_age_steps
from formation_control.core.params import Scenario


class TeamSelection(NamedTuple):
    """Inputs of one step for every follower at once (arrays over the follower axis N)."""

    neighbours: np.ndarray        # (..., N, D, 5) the estimates used (D: graph degree)
    weights: np.ndarray           # (N, D) a_ij of those used, 0 for the others
    ages: float | np.ndarray      # how old they are [s]
    leader_gain: np.ndarray       # (N,) a_i0 where the leader's state is used, else 0
    step: int | None              # step of the neighbours' estimates (None: none used)
    heard: np.ndarray             # (N, D) which neighbour estimates are used
    leader_heard: np.ndarray      # (N,) which followers use the leader's state


class TeamInbox:
    """Every follower's inbox at once, for the in-process engine, where nothing is lost.

    Step k of follower i uses what :meth:`Link.wanted` of a fault-free link names: the
    leader's state of step k (if a_i0 > 0) and each neighbour's estimate of step k - 1,
    carried forward by its age; the information age follows :func:`information_age`.
    Arrays may have leading axes before the follower axis (a batch of scenarios).
    """

    def __init__(self, scn: Scenario, stale_after: float = STALE_AFTER_S) -> None:
        """Set up the inboxes of every follower of ``scn``."""
        self.period = scn.scenario.control_period
        self.max_age = max_age_steps(stale_after, self.period)
        self.index, self.weight = graph.neighbour_table(scn.adjacency)
        self.links = scn.leader_links
        self._neighbour_rule = Link.fault_free(lag=1)
        self._leader_rule = Link.fault_free(lag=0)
        self._published: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._linked, self._heard = self.links > 0, self.weight > 0
        self._unlinked, self._unheard = np.zeros_like(self._linked), np.zeros_like(self._heard)
        self._no_neighbours = np.zeros_like(self.weight)
        self.last_step = -1
        self.info_age: np.ndarray | float = 0.0

    def inputs(self, k: int, shape: tuple[int, ...] = ()) -> TeamSelection:
        """Return the inputs of step k; ``shape``: the leading axes of the arrays."""
        m = self._neighbour_rule.wanted(k, self.max_age)
        if self._leader_rule.wanted(k, 0) == k:
            leader, leader_heard = self.links, self._linked
        else:
            leader, leader_heard = 0.0 * self.links, self._unlinked
        if m is None:
            n, d = self.weight.shape
            return TeamSelection(np.zeros(shape + (n, d, 5)), self._no_neighbours,
                                 self.period, leader, None, self._unheard, leader_heard)
        estimates, _ = self._published[m]
        return TeamSelection(estimates[..., self.index, :], self.weight, (k - m) * self.period,
                             leader, m, self._heard, leader_heard)

    def commit(self, k: int, selection: TeamSelection, published: np.ndarray) -> np.ndarray:
        """Record the estimates published at step k; return their information ages."""
        gap = k - self.last_step if self.last_step >= 0 else 1
        if selection.step is None:
            info_heard = np.zeros(self.weight.shape)
        else:
            info_heard = self._published[selection.step][1][..., self.index]
        info = information_age(self.info_age, gap * self.period, selection.leader_heard,
                               info_heard, selection.ages, selection.heard)
        self._published[k] = (published, info)
        # steps are committed one after the other: only the one just too old goes
        self._published.pop(k - self.max_age - 1, None)
        self.last_step, self.info_age = k, info
        return info
