"""Network fault model: per-link drop, delay, noise and partitions.

A follower node applies it on the *receiving* side of its inputs: every neighbour's
``/robot_j/leader_estimate`` (link ``j>i``) and, for a linked follower, ``/leader/state``
(link ``leader>i``). The fate of a message (dropped or not, its delay, its noise) is a pure
function of (seed, sender, receiver, step of the message), drawn from a seeded generator in
blocks of :data:`BLOCK` steps, so a run is reproducible and a lockstep follower knows in
advance which message a step will use: a dropped or delayed estimate never makes it wait.
This module holds the fates (:class:`LinkFates`); what a follower keeps of what arrives and
which message each step uses is :mod:`formation_control.core.inbox`.

Semantics, the same in lockstep and realtime (DESIGN.md "Time"):

- the estimate E_j[m] that j published at step m is *usable* by i from step
  ``m + lag + delay(m)`` on (``lag`` = 1 for neighbour estimates: step k uses E_j[k-1];
  0 for the leader's state), unless it is dropped (probability ``drop``, or sent during a
  partition that separates j from i);
- at step k the follower uses, of each neighbour, the newest usable estimate not older than
  ``max_age`` steps, with its age (k - m) T (the core carries it forward by that age); if
  there is none the neighbour is left out of that step's consensus;
- the leader's state is used only when the state of step k itself is usable (a leader link
  has no delay); otherwise the follower drives on its own prediction of the leader;
- Gaussian noise of std ``noise_std`` is added to all five values of a received message.

The file format (YAML, ``formation-control run --faults FILE``)::

    seed: 7                             # default: the scenario's seed
    default: {drop: 0.3, delay_steps: 2}   # every follower-to-follower link
    leader: {drop: 0.1}                 # every leader link (drop, noise_std only)
    links:                              # per link, overriding default / leader key by key
      "1>2": {drop: 0.5}                #   what 2 receives from 1
      "2-3": {delay_s: 0.05}            #   both directions
      "leader>1": {noise_std: 0.01}
    partitions:                         # windows of sim time [start, end) in which links
      - {start: 2.0, end: 4.0, groups: [[leader, 1], [2, 3]]}   # across groups are cut

Link fields: ``drop`` (probability in [0, 1]), ``delay_steps`` (integer >= 0) or
``delay_s`` (sim seconds, rounded to steps), ``jitter_steps`` (an extra delay uniform in
0..jitter_steps), ``noise_std`` (>= 0), ``wall_delay_s`` (>= 0, leader links too: wall
seconds the receiving node holds every message of the link before its inbox sees it; a
slow link in timing only, which changes no step's inputs, so a lockstep run still equals
the engine; it is not part of :attr:`LinkFaults.active`). A partition cuts a link when
both ends are listed, in different groups; an id not listed keeps its links.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_control.core import config
from formation_control.core.config import ConfigError
from formation_control.core.params import Scenario

#: Sender id of the leader in link keys and partitions.
LEADER = 0
LEADER_NAME = 'leader'
#: Steps whose fates are drawn at once (from one generator per link and block).
BLOCK = 256
#: Key prefix of every fault-file error.
PREFIX = 'faults'


@dataclass(frozen=True)
class LinkFaults:
    """Faults of one directed link (what the receiver does to what it hears)."""

    drop: float = 0.0
    delay_steps: int = 0
    jitter_steps: int = 0
    noise_std: float = 0.0
    wall_delay_s: float = 0.0

    @property
    def active(self) -> bool:
        """Whether the link changes anything."""
        return bool(self.drop or self.delay_steps or self.jitter_steps or self.noise_std)


@dataclass(frozen=True)
class Partition:
    """A window of sim time [start, end) during which links across groups are cut."""

    start: float
    end: float
    groups: tuple[frozenset[int], ...]

    def cuts(self, sender: int, receiver: int) -> bool:
        """Whether this partition separates ``sender`` from ``receiver``."""
        a = [n for n, g in enumerate(self.groups) if sender in g]
        b = [n for n, g in enumerate(self.groups) if receiver in g]
        return bool(a and b and a[0] != b[0])


class LinkFates:
    """The fate of every message on one directed link: dropped, delayed, noise added.

    A pure function of (seed, sender, receiver, step of the message): the same questions
    get the same answers in any order, in any process.
    """

    def __init__(self, faults: LinkFaults, key: tuple[int, int, int],
                 cut: tuple[tuple[int, int], ...] = ()) -> None:
        """Set up the fates of a link: its faults, RNG key (seed, sender, receiver), cuts."""
        self.faults = faults
        self.key = key
        self.cut = cut
        #: Nothing ever happens on this link (every message kept, no delay, no noise).
        self.trivial = not faults.active and not cut
        self._blocks: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _block(self, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        block = self._blocks.get(b)
        if block is None:
            f = self.faults
            rng = np.random.default_rng([*self.key, b, 0xFA17])
            dropped = rng.random(BLOCK) < f.drop
            delay = f.delay_steps + (rng.integers(0, f.jitter_steps + 1, BLOCK)
                                     if f.jitter_steps else np.zeros(BLOCK, dtype=int))
            noise = (rng.normal(0.0, f.noise_std, (BLOCK, 5)) if f.noise_std
                     else np.zeros((BLOCK, 5)))
            block = (dropped, delay.astype(int), noise)
            if len(self._blocks) > 4:
                self._blocks.pop(min(self._blocks))
            self._blocks[b] = block
        return block

    def dropped(self, m: int) -> bool:
        """Whether the model drops the message of step m."""
        if self.trivial:
            return False
        if any(lo <= m < hi for lo, hi in self.cut):
            return True
        if not self.faults.drop:
            return False
        return bool(self._block(m // BLOCK)[0][m % BLOCK])

    def delay(self, m: int) -> int | None:
        """Extra steps before the message of step m may be used (None: dropped)."""
        if self.trivial:
            return 0
        if self.dropped(m):
            return None
        if self.faults.delay_steps or self.faults.jitter_steps:
            return int(self._block(m // BLOCK)[1][m % BLOCK])
        return 0

    def noise(self, m: int) -> np.ndarray | None:
        """Noise added to the message of step m (None: no noise on this link)."""
        if not self.faults.noise_std:
            return None
        return self._block(m // BLOCK)[2][m % BLOCK]


@dataclass(frozen=True)
class FaultModel:
    """The faults of a whole run: per directed link, plus partitions and a seed."""

    seed: int
    period: float
    links: dict[tuple[int, int], LinkFaults]   # (sender, receiver) -> faults; absent: none
    partitions: tuple[Partition, ...] = ()

    @staticmethod
    def none(period: float, seed: int = 0) -> FaultModel:
        """Return the model of a run without faults."""
        return FaultModel(seed=seed, period=period, links={})

    def fates(self, sender: int, receiver: int) -> LinkFates:
        """Return the fates of link ``sender > receiver`` (``LEADER`` = the leader)."""
        faults = self.links.get((sender, receiver), LinkFaults())
        windows = []
        for p in self.partitions:
            if p.cuts(sender, receiver):
                # a message of step m is sent at m T: cut for start <= m T < end
                windows.append((math.ceil(p.start / self.period - 1e-9),
                                math.ceil(p.end / self.period - 1e-9)))
        return LinkFates(faults, (self.seed, sender, receiver), tuple(windows))

    @property
    def active(self) -> bool:
        """Whether any link has a fault or any partition is configured."""
        return bool(self.partitions) or any(f.active for f in self.links.values())


# -- loading -------------------------------------------------------------------------------

_LINK_KEYS = {f.name for f in dataclasses.fields(LinkFaults)} | {'delay_s'}
_TOP_KEYS = {'seed', 'default', 'leader', 'links', 'partitions'}
_PARTITION_KEYS = ('start', 'end', 'groups')


def _link_fields(data: Any, key: str, period: float, leader: bool) -> dict[str, Any]:
    config.mapping(data, key, f'a mapping of {sorted(_LINK_KEYS)}')
    config.known_keys(data, _LINK_KEYS, key)
    out: dict[str, Any] = {}
    for name, value in data.items():
        sub = f'{key}.{name}'
        if leader and name in ('delay_steps', 'delay_s', 'jitter_steps'):
            raise ConfigError(sub, 'a leader link has no delay: the leader\'s state of step '
                              'k is used at step k or not at all (use drop)')
        if name == 'drop':
            out['drop'] = config.number(value, sub, 0.0, 1.0)
        elif name in ('noise_std', 'wall_delay_s'):
            out[name] = config.non_negative(value, sub)
        elif name == 'delay_s':
            out['delay_steps'] = int(round(config.non_negative(value, sub) / period))
        else:
            out[name] = config.integer(value, sub, minimum=0)
    if 'delay_s' in data and 'delay_steps' in data:
        raise ConfigError(f'{key}.delay_s', 'give delay_steps or delay_s, not both')
    return out


def _endpoint(text: str, key: str, ids: Iterable[int]) -> int:
    text = text.strip()
    if text == LEADER_NAME:
        return LEADER
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(key, f'{text!r} is neither a robot id nor {LEADER_NAME!r}') from None
    if value not in ids:
        raise ConfigError(key, f'no follower with id {value} in the scenario')
    return value


def _member(value: Any, key: str, ids: list[int]) -> int:
    if value == LEADER_NAME:
        return LEADER
    try:
        robot_id = config.integer(value, key)
    except ConfigError:
        robot_id = None
    if robot_id not in ids:
        raise ConfigError(key, f'expected a follower id of {ids} or {LEADER_NAME!r}, '
                          f'got {value!r}')
    return robot_id


def _partition(part: Any, key: str, ids: list[int]) -> Partition:
    config.mapping(part, key, 'a mapping with start, end, groups')
    config.known_keys(part, _PARTITION_KEYS, key)
    config.required_keys(part, _PARTITION_KEYS, key)
    start = config.non_negative(part['start'], f'{key}.start')
    end = config.non_negative(part['end'], f'{key}.end')
    if end <= start:
        raise ConfigError(f'{key}.end', f'must be after start ({start}), got {end}')
    groups = part['groups']
    if not isinstance(groups, list) or len(groups) < 2 or \
            not all(isinstance(g, list) and g for g in groups):
        raise ConfigError(f'{key}.groups', 'expected at least two non-empty lists of ids')
    seen: set[int] = set()
    members = []
    for g, group in enumerate(groups):
        ms = frozenset(_member(v, f'{key}.groups[{g}]', ids) for v in group)
        if ms & seen:
            raise ConfigError(f'{key}.groups[{g}]', 'an id is in more than one group')
        seen |= ms
        members.append(ms)
    return Partition(start, end, tuple(members))


def fault_model_from_dict(data: Any, scn: Scenario) -> FaultModel:
    """Build and validate a fault model for ``scn`` from plain data (ConfigError if bad)."""
    period = scn.scenario.control_period
    if data is None:
        data = {}
    config.mapping(data, PREFIX)
    config.known_keys(data, _TOP_KEYS, PREFIX)
    seed = scn.scenario.seed
    if 'seed' in data:
        seed = config.integer(data['seed'], f'{PREFIX}.seed', minimum=0)
    ids = scn.robot_ids
    default = _link_fields(data.get('default', {}), f'{PREFIX}.default', period, False)
    leader = _link_fields(data.get('leader', {}), f'{PREFIX}.leader', period, True)
    fields: dict[tuple[int, int], dict[str, Any]] = {}
    for i in ids:
        for j in scn.neighbours_of(i):
            fields[(j, i)] = dict(default)
        if scn.follower(i).leader_link > 0:
            fields[(LEADER, i)] = dict(leader)
    links = config.mapping(data.get('links', {}), f'{PREFIX}.links',
                           'a mapping "sender>receiver": {...}')
    for name, values in links.items():
        key = f'{PREFIX}.links.{name}'
        text = str(name)
        if '>' in text:
            a, b = text.split('>', 1)
            pairs = [(_endpoint(a, key, ids), _endpoint(b, key, ids))]
        elif '-' in text:
            a, b = text.split('-', 1)
            ea, eb = _endpoint(a, key, ids), _endpoint(b, key, ids)
            pairs = [(ea, eb), (eb, ea)]
        else:
            raise ConfigError(key, 'expected "j>i" (i receives from j), "i-j" (both ways) '
                              'or "leader>i"')
        for sender, receiver in pairs:
            if receiver == LEADER:
                raise ConfigError(key, 'the leader receives nothing')
            if (sender, receiver) not in fields:
                what = ('not linked to the leader (a_i0 = 0)' if sender == LEADER
                        else f'not a graph edge (a_{receiver}{sender} = 0)')
                raise ConfigError(key, f'{sender}>{receiver}: {what}')
            fields[(sender, receiver)].update(
                _link_fields(values, key, period, sender == LEADER))
    raw_parts = data.get('partitions', [])
    if not isinstance(raw_parts, list):
        raise ConfigError(f'{PREFIX}.partitions', 'expected a list of {start, end, groups}')
    partitions = tuple(_partition(part, f'{PREFIX}.partitions[{n}]', ids)
                       for n, part in enumerate(raw_parts))
    return FaultModel(seed=seed, period=period,
                      links={edge: LinkFaults(**f) for edge, f in fields.items()},
                      partitions=partitions)


def load_faults(path: str | Path, scn: Scenario) -> FaultModel:
    """Load and validate a fault file for ``scn`` (ConfigError naming the key if bad)."""
    return fault_model_from_dict(config.load_yaml_file(path, f'--faults {path}'), scn)
