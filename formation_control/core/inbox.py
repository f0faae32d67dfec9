"""A follower's inbox: what it holds of each input, and which message each step uses.

One set of rules, used by the follower node (:class:`Inbox`, one robot, messages arriving
over DDS in any order) and by the in-process engine
(:class:`~formation_control.core.team_inbox.TeamInbox`, every robot at
once, nothing lost). Sources of follower i: its own measured pose, the leader's state if
a_i0 > 0 (source :data:`LEADER`; lag 0: step k uses the state of step k) and the leader
estimate of each graph neighbour j (lag 1: step k uses E_j[k-1]). With a fault model
(:mod:`formation_control.core.faults`) a message may be dropped or delayed; the model is a
pure function of the message, so which message a step uses is known in advance.

- lockstep (:meth:`Inbox.lockstep_inputs`): step k is computed exactly when pose k, the
  leader's state k (if linked and the model lets it through) and the estimate each
  neighbour's link names (:meth:`Link.wanted`) are held; what is missing is *awaited*,
  never replaced by an older message. A source given up on (:meth:`Inbox.give_up`: the
  node saw its publisher leave the graph, or it was silent past the node's wall-clock
  timeout) is no longer awaited: it is left out (counted in ``left_out``) until it is
  heard again; a wanted message of it that is held is still used. A lost pose is not
  awaited for ever: when a later pose is held and the next one is not (:meth:`Inbox.superseded`),
  the next one was lost and the plant has gone on, and the node may skip to the later one
  (:meth:`Inbox.skip_to`; the core predicts over the gap, as in realtime).
- realtime (:meth:`Inbox.realtime_inputs`): step k is computed on pose k with the newest
  usable message of each source not older than ``max_age`` steps (``stale_after``).
- staleness: a message older than ``max_age`` steps before the last step is dropped on
  arrival (``stale``, :mod:`formation_control.core.inputs`).
- a pose stamped more than ``future_steps`` after the follower's newest is dropped
  (``future_stamp``) unless it is the :data:`REBASE_AFTER_POSES`-th of such poses in a
  row, each one step after the last: then the plant has gone on while the follower was
  frozen or cut off, and the pose is accepted (counted in ``rebased``).
- future stamps: in realtime a leader state or estimate stamped more than the node's
  ``future_steps`` (its ``future_tolerance`` in sim seconds) after its current step is
  dropped (``future_stamp``). In lockstep the leader state of step k may arrive any time
  before step k (a replay paced by the wall clock runs ahead of the run), so it is held
  if it is at most :data:`LOCKSTEP_HOLD_STEPS` steps after the next step to compute,
  whatever the clocks say: a count of steps, not a time, bounds what a link holds (at
  most ``LOCKSTEP_HOLD_STEPS + max_age + 1`` messages, about 200 bytes each).
- information age (:func:`information_age`): the sim seconds since the follower's estimate
  was last tied to the leader's state: 0 when it heard the leader this step, else the
  smallest of its neighbours' ages plus the age of their message, else its previous age
  plus the time since its previous step. It travels with the published estimate.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np

from formation_control.core.faults import LEADER, FaultModel, LinkFates, LinkFaults
from formation_control.core.inputs import Accepted, Dropped, Incoming, check_input
from formation_control.core.plausible import Plausibility

#: Default sim seconds after which a leader state or neighbour estimate is too old to use.
STALE_AFTER_S = 0.5
#: Default sim seconds without information from the leader after which a follower is
#: *cut off* (it reports itself degraded).
CUTOFF_AFTER_S = 0.5
#: Lockstep: how many steps after the next step to compute a leader state or neighbour
#: estimate may be stamped and still be held (later: ``future_stamp``); bounds memory
#: (a few hundred kB per link) whatever the rate of a source that runs ahead.
LOCKSTEP_HOLD_STEPS = 4096
#: Consecutive poses, each one step after the last, all stamped beyond the node's future
#: tolerance, after which the plant is taken to have gone on without this follower (it was
#: frozen or cut off from the plant for longer than the tolerance): the newest is accepted.
#: One stray far-future stamp is still dropped.
REBASE_AFTER_POSES = 10


def max_age_steps(stale_after: float, period: float) -> int:
    """``stale_after`` in control steps (at least 1): the oldest message still used."""
    return max(1, int(round(stale_after / period)))


def information_age(previous: np.ndarray | float, elapsed: float,
                    leader_heard: np.ndarray | bool, neighbour_info: np.ndarray,
                    neighbour_age: np.ndarray | float, heard: np.ndarray | bool
                    ) -> np.ndarray:
    """Information age of the estimate published at this step, element-wise over robots.

    ``previous`` (...,) the age published at the previous step, ``elapsed`` sim seconds
    since it; ``leader_heard`` (...,) whether this step used the leader's state;
    ``neighbour_info`` (..., D) the ages the neighbours' messages carried, ``neighbour_age``
    (..., D) or scalar how old those messages are [s], ``heard`` (..., D) which were used
    (or True: all of them). Rounded to whole nanoseconds: the age travels so
    (``ros.codec.AgeEncoder``), and the engine then uses what a node receives, exactly.
    """
    through = np.where(heard, neighbour_info + neighbour_age, np.inf).min(axis=-1,
                                                                           initial=np.inf)
    tied = np.where(leader_heard, 0.0, through)
    return np.round(np.where(np.isfinite(tied), tied, previous + elapsed), 9)


class Link:
    """Receiving end of one directed link: the messages held and which one a step uses."""

    def __init__(self, fates: LinkFates, lag: int) -> None:
        """Set up a link with the fates of its messages and its lag (1: neighbours, 0: leader)."""
        self.fates = fates
        self.lag = lag
        self.trivial = fates.trivial
        self._held: dict[int, tuple[np.ndarray, float]] = {}
        self.newest = -1          # newest step received (kept, dropped by the model, stale)
        self.injected = 0         # messages dropped by the fault model

    @staticmethod
    def fault_free(lag: int) -> Link:
        """Return a link on which nothing is lost, delayed or changed."""
        return Link(LinkFates(LinkFaults(), (0, 0, 0)), lag)

    def usable_from(self, m: int) -> int | None:
        """First receiver step that may use the message of step m (None: dropped)."""
        delay = self.fates.delay(m)
        return None if delay is None else m + self.lag + delay

    def receive(self, m: int, value: np.ndarray, info: float = 0.0) -> bool:
        """Hold the message of step m unless the model drops it; return whether kept."""
        self.newest = max(self.newest, m)
        if self.fates.dropped(m):
            self.injected += 1
            return False
        self._held[m] = (value, info)
        return True

    def wanted(self, k: int, max_age: int) -> int | None:
        """Step of the message step k uses: the newest usable one at most ``max_age`` old.

        A pure function of the model (whether it has arrived or not); None if there is no
        such message (all dropped or delayed beyond ``max_age``, or k < lag).
        """
        newest = k - self.lag
        if self.trivial:
            return newest if newest >= 0 else None
        for m in range(newest, max(k - max_age, 0) - 1, -1):
            first = self.usable_from(m)
            if first is not None and first <= k:
                return m
        return None

    def get(self, m: int) -> tuple[np.ndarray, float] | None:
        """Value (noise added) and information age of the held message of step m."""
        held = self._held.get(m)
        if held is None:
            return None
        value, info = held
        noise = self.fates.noise(m)
        return (value if noise is None else value + noise), info

    def take(self, k: int, max_age: int) -> tuple[int, np.ndarray, float] | None:
        """Newest held message usable at step k and at most ``max_age`` steps old."""
        for m in sorted(self._held, reverse=True):
            if k - m > max_age:
                break
            first = self.usable_from(m)
            if first is not None and first <= k:
                got = self.get(m)
                assert got is not None
                return m, got[0], got[1]
        return None

    def prune(self, k: int, max_age: int) -> None:
        """Forget messages too old to be used at step k or later."""
        for m in [m for m in self._held if k - m > max_age]:
            del self._held[m]

    def held(self, m: int) -> bool:
        """Whether the message of step m has arrived (and was not dropped)."""
        return m in self._held


class Heard(NamedTuple):
    """A neighbour's estimate used at a step: its value, its step, its information age."""

    value: np.ndarray
    step: int
    info: float


class Selection(NamedTuple):
    """The inputs of one step, and (lockstep) the sources it still waits for."""

    pose: np.ndarray
    leader: np.ndarray | None
    heard: dict[int, Heard]
    awaited: list[int]            # source ids (LEADER = the leader)


class Inbox:
    """One follower's inputs: its pose, the leader's state, its neighbours' estimates.

    ``frame`` and ``child`` are the frame ids every leader state and estimate must carry
    (``child`` also for no other input; a pose needs ``frame`` only).
    """

    def __init__(self, model: FaultModel, robot_id: int, neighbour_ids: Sequence[int],
                 linked: bool, period: float, lockstep: bool, frame: str, child: str,
                 stale_after: float = STALE_AFTER_S,
                 plausibility: Plausibility | None = None) -> None:
        """Set up the links of follower ``robot_id`` (``linked``: it hears the leader).

        ``plausibility``: the reach of each source (None: any well-formed message passes).
        """
        self.plausibility = plausibility
        self.period = period
        self.lockstep = lockstep
        self.frame, self.child = frame, child
        self.stale_after = stale_after        # sets max_age too
        self.neighbours = {j: Link(model.fates(j, robot_id), lag=1) for j in neighbour_ids}
        self.leader = Link(model.fates(LEADER, robot_id), lag=0) if linked else None
        self.poses: dict[int, np.ndarray] = {}      # lockstep: poses not yet used
        self.newest_pose = -1
        self.last_step = -1
        self._skipped_to: int | None = None  # lockstep: the step after lost poses
        self._ahead = (-1, 0)                # newest pose beyond the tolerance, how many in a row
        self.rebased = 0                     # times the plant was found to have gone on
        self.silent: set[int] = set()       # lockstep: sources given up on (LEADER too)
        self.left_out: dict[int, int] = {}  # source -> steps computed without it
        self.info_age = 0.0                 # of the estimate published at the last step

    @property
    def stale_after(self) -> float:
        """Sim seconds after which a message is too old to use (settable while running)."""
        return self._stale_after

    @stale_after.setter
    def stale_after(self, seconds: float) -> None:
        self._stale_after = seconds
        #: ``stale_after`` in steps: the oldest estimate (and leader state) still used.
        self.max_age = max_age_steps(seconds, self.period)

    def links(self) -> list[tuple[int, Link]]:
        """Every source with its link: the leader's first (if linked), then the neighbours'."""
        first = [(LEADER, self.leader)] if self.leader is not None else []
        return first + list(self.neighbours.items())

    def link(self, source: int) -> Link:
        """Return the link of a source (``LEADER`` or a neighbour id)."""
        link = self.leader if source == LEADER else self.neighbours.get(source)
        if link is None:
            raise KeyError(f'no input from source {source}')
        return link

    # -- arrivals ---------------------------------------------------------------------------
    def offer_pose(self, message: Incoming | None, reference: int, future_steps: int
                   ) -> Accepted | Dropped:
        """Validate a measured pose; hold it (lockstep) or just note it (realtime)."""
        newest = max(self.newest_pose, self.last_step)
        verdict = check_input(message, newest=newest, reference=reference,
                              future_steps=future_steps, frame=self.frame)
        took_clock = False
        if (isinstance(verdict, Dropped) and verdict.cause == 'future_stamp'
                and verdict.step is not None):
            last, count = self._ahead
            self._ahead = (verdict.step, count + 1 if verdict.step == last + 1 else 1)
            if self._ahead[1] >= REBASE_AFTER_POSES:
                # the plant has gone on: its clock is this follower's (see the constant)
                verdict = check_input(message, newest=newest, reference=verdict.step,
                                      future_steps=0, frame=self.frame)
                took_clock = True
                self.rebased += 1
        if isinstance(verdict, Accepted):
            self._ahead = (-1, 0)
            self.newest_pose = verdict.step
            if self.lockstep:
                self.poses[verdict.step] = verdict.values
                if took_clock and verdict.step > self.next_step:
                    self.skip_to(verdict.step)   # the poses before it were sent and lost
        return verdict

    def offer(self, source: int, message: Incoming | None, reference: int, future_steps: int
              ) -> Accepted | Dropped:
        """Validate a leader state or neighbour estimate and hold it (model permitting).

        ``reference`` and ``future_steps`` bound its stamp in realtime; in lockstep the
        bound is :data:`LOCKSTEP_HOLD_STEPS` after the next step to compute.
        """
        link = self.link(source)
        if self.lockstep:
            reference, future_steps = self.last_step + 1, LOCKSTEP_HOLD_STEPS
        verdict = check_input(message, newest=link.newest, reference=reference,
                              future_steps=future_steps, frame=self.frame, child=self.child,
                              oldest=self.last_step - self.max_age)
        if (isinstance(verdict, Accepted) and self.plausibility is not None
                and not self.plausibility.check(source, verdict.step, verdict.values)):
            # not held and not the source's newest: its honest message of this step may follow
            return Dropped('implausible', verdict.step)
        if isinstance(verdict, Accepted):
            # a leader state carries no information age: it *is* the leader's
            link.receive(verdict.step, verdict.values,
                         0.0 if source == LEADER else verdict.info)
        elif verdict.cause == 'stale' and verdict.step is not None:
            link.newest = verdict.step
        return verdict

    def heard_again(self, source: int) -> bool:
        """Stop treating a source as given up on; return whether it was."""
        if source in self.silent:
            self.silent.discard(source)
            return True
        return False

    # -- which messages a step uses ----------------------------------------------------------
    @property
    def next_step(self) -> int:
        """Lockstep: the step to compute next (the one after the last, unless skipped to)."""
        return self.last_step + 1 if self._skipped_to is None else self._skipped_to

    def superseded(self) -> int | None:
        """Lockstep: the newest held pose if the next step's pose is missing and it is later.

        The plant's poses come in order over a reliable topic, so a later pose held without
        the next one means that one will not come: it was sent while this follower's match
        with the plant was down (its lease ran out on a peer, or the peer's) and the plant,
        no longer waiting for this follower, has gone on.
        """
        k = self.next_step
        if k in self.poses or not self.poses:
            return None
        newest = max(self.poses)
        return newest if newest > k else None

    def skip_to(self, k: int) -> int:
        """Lockstep: compute step k next, giving up on the poses before it; return how many."""
        skipped = k - self.next_step
        if skipped <= 0 or k not in self.poses:
            raise ValueError(f'cannot skip from step {self.next_step} to step {k}')
        for step in [s for s in self.poses if s < k]:
            del self.poses[step]
        self._skipped_to = k
        return skipped

    def lockstep_inputs(self, k: int) -> Selection | None:
        """Return the inputs of step k and what is still awaited; None without pose k."""
        pose = self.poses.get(k)
        if pose is None:
            return None
        awaited = []
        leader = None
        if self.leader is not None and self.leader.wanted(k, 0) == k:
            got = self.leader.get(k)
            if got is not None:
                leader = got[0]
            elif LEADER not in self.silent:
                awaited.append(LEADER)
        heard: dict[int, Heard] = {}
        for j, link in self.neighbours.items():
            m = link.wanted(k, self.max_age)
            if m is None:
                continue                  # the model lets nothing through: left out
            held = link.get(m)
            if held is not None:
                heard[j] = Heard(held[0], m, held[1])
            elif j not in self.silent:
                awaited.append(j)         # given up on: left out, never an older one
        return Selection(pose, leader, heard, awaited)

    def realtime_inputs(self, k: int, pose: np.ndarray) -> Selection:
        """Return the inputs of step k: the newest usable message of each source."""
        leader = None
        if self.leader is not None:
            newest = self.leader.take(k, self.max_age)
            if newest is not None:
                leader = newest[1]
        heard = {}
        for j, link in self.neighbours.items():
            got = link.take(k, self.max_age)
            if got is not None:
                heard[j] = Heard(got[1], got[0], got[2])
        return Selection(pose, leader, heard, [])

    def give_up(self, sources: Iterable[int]) -> None:
        """Stop waiting for these sources (lockstep) until they are heard again."""
        self.silent.update(sources)

    def commit(self, k: int, selection: Selection) -> dict[int, float]:
        """Record that step k runs on ``selection``; return each used estimate's age [s].

        Updates the information age, the left-out counts (steps without a message the
        rules wanted: given up on, or lost in realtime), and forgets what no later step
        can use.
        """
        gap = k - self.last_step if self.last_step >= 0 else 1
        heard = selection.heard
        ages = {j: (k - h.step) * self.period for j, h in heard.items()}
        self.info_age = float(information_age(
            self.info_age, gap * self.period, selection.leader is not None,
            np.fromiter((h.info for h in heard.values()), float, len(heard)),
            np.fromiter(ages.values(), float, len(heard)), True))
        missing = [j for j, link in self.neighbours.items()
                   if j not in selection.heard and link.wanted(k, self.max_age) is not None]
        if (self.leader is not None and selection.leader is None
                and self.leader.wanted(k, 0) == k):
            missing.insert(0, LEADER)
        for source in missing:
            self.left_out[source] = self.left_out.get(source, 0) + 1
        self.last_step = k
        self._skipped_to = None
        for _, link in self.links():
            link.prune(k, self.max_age)
        for step in [s for s in self.poses if s <= k]:
            del self.poses[step]
        return ages

    # -- state, for health ------------------------------------------------------------------
    def source_age(self, link: Link) -> float | None:
        """Sim seconds between the last step and the newest message of a link (None: none)."""
        if link.newest < 0:
            return None
        return max(self.last_step - link.newest, 0) * self.period

    def silence(self) -> tuple[list[int], bool]:
        """Return the silent neighbours and whether the leader is silent (linked only).

        Lockstep: those given up on. Realtime: those with nothing recent enough for the
        last step.
        """
        if self.lockstep:
            return (sorted(j for j in self.silent if j != LEADER),
                    self.leader is not None and LEADER in self.silent)
        return (sorted(j for j, link in self.neighbours.items() if self._stale(link)),
                self.leader is not None and self._stale(self.leader))

    def _stale(self, link: Link) -> bool:
        if self.last_step < self.max_age:
            return False                      # the run has only just started
        age = self.source_age(link)
        return age is None or age > self.stale_after
