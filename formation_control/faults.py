"""Network fault model: per-link drop, delay, noise and partitions (pure numpy, no rclpy).

A follower node applies it on the *receiving* side of its inputs: every neighbour's
``/robot_j/leader_estimate`` (link ``j>i``) and, for a linked follower, ``/leader/state``
(link ``leader>i``). The fate of a message (dropped or not, its delay, its noise) is a pure
function of (seed, sender, receiver, step of the message), drawn from a seeded generator in
blocks of :data:`BLOCK` steps, so a run is reproducible and a lockstep follower knows in
advance which message a step will use: a dropped or delayed estimate never makes it wait.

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
0..jitter_steps), ``noise_std`` (>= 0). A partition cuts a link when both ends are listed,
in different groups; an id not listed keeps its links.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from formation_control.core.params import ConfigError, Scenario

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

    def link(self, sender: int, receiver: int, lag: int) -> Link:
        """Return the receiving end of link ``sender > receiver`` (``LEADER`` = the leader)."""
        faults = self.links.get((sender, receiver), LinkFaults())
        windows = []
        for p in self.partitions:
            if p.cuts(sender, receiver):
                # a message of step m is sent at m T: cut for start <= m T < end
                windows.append((math.ceil(p.start / self.period - 1e-9),
                                math.ceil(p.end / self.period - 1e-9)))
        return Link(faults, (self.seed, sender, receiver), lag, tuple(windows))

    @property
    def active(self) -> bool:
        """Whether any link has a fault or any partition is configured."""
        return bool(self.partitions) or any(f.active for f in self.links.values())


class Link:
    """Receiving end of one directed link: the messages held and their fates.

    ``receive`` keeps a message unless the model drops it; ``wanted`` says which message
    step k must use (lockstep: wait for it if it has not arrived); ``take`` returns the
    newest usable one that has arrived (realtime, or a neighbour no longer waited for).
    """

    def __init__(self, faults: LinkFaults, key: tuple[int, int, int], lag: int,
                 cut: tuple[tuple[int, int], ...] = ()) -> None:
        """Set up a link with its faults, RNG key (seed, sender, receiver), lag and cuts."""
        self.faults = faults
        self.key = key
        self.lag = lag
        self.cut = cut
        self.trivial = not faults.active and not cut
        self._blocks: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._held: dict[int, tuple[np.ndarray, float]] = {}
        self.newest = -1          # newest step received (kept or dropped)
        self.injected = 0         # messages dropped by the model

    # -- fates ---------------------------------------------------------------------------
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

    def usable_from(self, m: int) -> int | None:
        """First receiver step that may use the message of step m (None: dropped)."""
        if self.trivial:
            return m + self.lag
        if self.dropped(m):
            return None
        delay = 0
        if self.faults.delay_steps or self.faults.jitter_steps:
            delay = int(self._block(m // BLOCK)[1][m % BLOCK])
        return m + self.lag + delay

    def noise(self, m: int) -> np.ndarray | None:
        """Noise added to the message of step m (None: no noise on this link)."""
        if not self.faults.noise_std:
            return None
        return self._block(m // BLOCK)[2][m % BLOCK]

    # -- messages ------------------------------------------------------------------------
    def receive(self, m: int, value: np.ndarray, info: float = 0.0) -> bool:
        """Hold the message of step m unless the model drops it; return whether kept."""
        self.newest = max(self.newest, m)
        if self.dropped(m):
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
        noise = self.noise(m)
        return (value if noise is None else value + noise), info

    def take(self, k: int, max_age: int) -> tuple[int, np.ndarray, float] | None:
        """Newest held message usable at step k and at most ``max_age`` steps old."""
        for m in sorted(self._held, reverse=True):
            if k - m > max_age:
                break
            first = self.usable_from(m)
            if first is not None and first <= k:
                value, info = self.get(m)
                return m, value, info
        return None

    def prune(self, k: int, max_age: int) -> None:
        """Forget messages too old to be used at step k or later."""
        for m in [m for m in self._held if k - m > max_age]:
            del self._held[m]

    def held(self, m: int) -> bool:
        """Whether the message of step m has arrived (and was not dropped)."""
        return m in self._held


# -- loading -------------------------------------------------------------------------------

_LINK_KEYS = {f.name for f in dataclasses.fields(LinkFaults)} | {'delay_s'}
_TOP_KEYS = {'seed', 'default', 'leader', 'links', 'partitions'}


def _number(value: Any, key: str, lo: float = 0.0, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, f'expected a number, got {value!r}')
    if not math.isfinite(value) or not lo <= value <= hi:
        bound = f'in [{lo}, {hi}]' if math.isfinite(hi) else f'>= {lo}'
        raise ConfigError(key, f'must be finite and {bound}, got {value!r}')
    return float(value)


def _integer(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(key, f'expected an integer >= 0, got {value!r}')
    return int(value)


def _link_fields(data: Any, key: str, period: float, leader: bool) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ConfigError(key, f'expected a mapping of {sorted(_LINK_KEYS)}, got {data!r}')
    out: dict[str, Any] = {}
    for name, value in data.items():
        sub = f'{key}.{name}'
        if name not in _LINK_KEYS:
            raise ConfigError(sub, f'unknown key; allowed keys are {sorted(_LINK_KEYS)}')
        if leader and name in ('delay_steps', 'delay_s', 'jitter_steps'):
            raise ConfigError(sub, 'a leader link has no delay: the leader\'s state of step '
                              'k is used at step k or not at all (use drop)')
        if name == 'drop':
            out['drop'] = _number(value, sub, 0.0, 1.0)
        elif name == 'noise_std':
            out['noise_std'] = _number(value, sub)
        elif name == 'delay_s':
            out['delay_steps'] = int(round(_number(value, sub) / period))
        else:
            out[name] = _integer(value, sub)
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
    if isinstance(value, bool) or not isinstance(value, int) or value not in ids:
        raise ConfigError(key, f'expected a follower id of {ids} or {LEADER_NAME!r}, '
                          f'got {value!r}')
    return value


def fault_model_from_dict(data: Any, scn: Scenario) -> FaultModel:
    """Build and validate a fault model for ``scn`` from plain data (ConfigError if bad)."""
    period = scn.scenario.control_period
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(PREFIX, f'expected a mapping, got {type(data).__name__}')
    for name in data:
        if name not in _TOP_KEYS:
            raise ConfigError(f'{PREFIX}.{name}',
                              f'unknown key; allowed keys are {sorted(_TOP_KEYS)}')
    seed = scn.scenario.seed
    if 'seed' in data:
        seed = _integer(data['seed'], f'{PREFIX}.seed')
    ids = scn.robot_ids
    default = _link_fields(data.get('default', {}), f'{PREFIX}.default', period, False)
    leader = _link_fields(data.get('leader', {}), f'{PREFIX}.leader', period, True)
    fields: dict[tuple[int, int], dict[str, Any]] = {}
    for i in ids:
        for j in scn.neighbours_of(i):
            fields[(j, i)] = dict(default)
        if scn.follower(i).leader_link > 0:
            fields[(LEADER, i)] = dict(leader)
    links = data.get('links', {})
    if not isinstance(links, dict):
        raise ConfigError(f'{PREFIX}.links', 'expected a mapping "sender>receiver": {...}')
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
    partitions = []
    raw_parts = data.get('partitions', [])
    if not isinstance(raw_parts, list):
        raise ConfigError(f'{PREFIX}.partitions', 'expected a list of {start, end, groups}')
    for n, part in enumerate(raw_parts):
        key = f'{PREFIX}.partitions[{n}]'
        if not isinstance(part, dict):
            raise ConfigError(key, 'expected a mapping with start, end, groups')
        for name in part:
            if name not in ('start', 'end', 'groups'):
                raise ConfigError(f'{key}.{name}',
                                  "unknown key; allowed keys are ['end', 'groups', 'start']")
        for name in ('start', 'end', 'groups'):
            if name not in part:
                raise ConfigError(f'{key}.{name}', 'missing required key')
        start = _number(part['start'], f'{key}.start')
        end = _number(part['end'], f'{key}.end')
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
        partitions.append(Partition(start, end, tuple(members)))
    return FaultModel(seed=seed, period=period,
                      links={edge: LinkFaults(**f) for edge, f in fields.items()},
                      partitions=tuple(partitions))


def load_faults(path: str | Path, scn: Scenario) -> FaultModel:
    """Load and validate a fault file for ``scn`` (ConfigError naming the key if bad)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f'--faults {path}', f'cannot read: {exc.strerror}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'--faults {path}', f'not valid YAML: {exc}') from None
    return fault_model_from_dict(data, scn)
