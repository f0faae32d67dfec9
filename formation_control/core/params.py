"""Scenario parameters: dataclasses loaded from YAML and validated.

``load_scenario`` refuses a bad scenario with one ``ConfigError`` that names the key and the
reason: unknown or missing keys, wrong types, non-finite or non-positive values, a graph that
is not connected or symmetric, no follower linked to the leader, H not positive definite
(Lemma 1), observer error dynamics not Hurwitz (Theorem 2) or not stable when sampled, k_b
below the leader's acceleration bound (Theorem 1), a sampled consensus that is unstable
(with the values that would be stable), kinematic gains unstable when sampled
(``core/sampled.py``), a leader-frame slot that the leader's turns would make reverse, a run
too long or too large for this machine (``core/limits.py``).
The ``gains`` section, and each of its groups, may be left out: a missing group is designed
for the scenario's period, robot and leader (``core/design.py``); a given one is checked.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_control.core import config, design, limits, sampled
from formation_control.core import graph as graph_mod
from formation_control.core.config import ConfigError
from formation_control.core.dynamic import DynamicGains
from formation_control.core.estimator import CONSENSUS, ESTIMATORS, EstimatorGains
from formation_control.core.kinematic import CONTROLLERS, KinematicGains
from formation_control.core.leader import TRAJECTORIES, LeaderParams, acceleration_bounds
from formation_control.core.model import DisturbanceParams, RobotParams, Sinusoid
from formation_control.core.observer import OBSERVERS, ObserverGains


@dataclass(frozen=True)
class Settings:
    """Run settings (section ``scenario``)."""

    name: str = 'scenario'
    duration: float = 30.0          # simulated time [s]
    control_period: float = 0.01    # control step T [s] (100 Hz)
    plant_substeps: int = 10        # RK4 sub-steps of the plant per control step (1 kHz)
    seed: int = 0                   # seed of the communication noise


@dataclass(frozen=True)
class FollowerSpec:
    """One follower: id, formation offset, initial pose, leader link a_i0, disturbance."""

    id: int                                       # noqa: A003 (the config's name)
    offset: tuple[float, float]                   # slot = leader position - offset (eq 30)
    initial_pose: tuple[float, float, float]      # x, y, theta
    leader_link: float = 0.0                      # a_i0
    disturbance: DisturbanceParams = DisturbanceParams()
    offset_frame: str = 'world'                   # world (the paper) | leader (turns with it)


@dataclass(frozen=True)
class Variant:
    """Which laws run: the proposed scheme or one of the paper's comparisons."""

    estimator: str = 'proposed'       # proposed | cde
    controller: str = 'shunting'      # shunting | backstepping | smc
    observer: str = 'eso'             # eso | none (pose differences, no compensation)
    comm_noise_std: float = 0.0       # Gaussian noise on communicated estimates
    consensus: str = 'normalised'     # normalised (weighted average) | paper (eq 3's sum)


@dataclass(frozen=True)
class Gains:
    """All controller gains."""

    estimator: EstimatorGains
    observer: ObserverGains
    kinematic: KinematicGains
    dynamic: DynamicGains


#: Frames a follower's offset may be given in.
FRAMES = ('world', 'leader')


@dataclass(frozen=True)
class Scenario:
    """A whole, validated scenario."""

    scenario: Settings
    leader: LeaderParams
    robot: RobotParams
    followers: tuple[FollowerSpec, ...]
    adjacency: np.ndarray = field(compare=False)
    gains: Gains
    variant: Variant = Variant()

    # -- derived views --------------------------------------------------------------
    @property
    def robot_ids(self) -> list[int]:
        """Follower ids in configuration order."""
        return [f.id for f in self.followers]

    @property
    def leader_links(self) -> np.ndarray:
        """a_i0 per follower."""
        return np.array([f.leader_link for f in self.followers], dtype=float)

    @property
    def leader_frame(self) -> np.ndarray:
        """Per follower: is its offset in the leader's frame (bool)."""
        return np.array([f.offset_frame == 'leader' for f in self.followers], dtype=bool)

    @property
    def steps(self) -> int:
        """Number of control steps in the run, including step 0."""
        return int(round(self.scenario.duration / self.scenario.control_period)) + 1

    def index_of(self, robot_id: int) -> int:
        """Position of a robot id on the follower axis."""
        try:
            return self.robot_ids.index(robot_id)
        except ValueError:
            raise ConfigError('robot_id', f'no follower with id {robot_id} in the scenario; '
                              f'ids are {self.robot_ids}') from None

    def follower(self, robot_id: int) -> FollowerSpec:
        """Return the spec of one follower."""
        return self.followers[self.index_of(robot_id)]

    def neighbours_of(self, robot_id: int) -> dict[int, float]:
        """Graph neighbours j of follower i with their weights a_ij."""
        i = self.index_of(robot_id)
        return {self.followers[j].id: float(self.adjacency[i, j])
                for j in np.flatnonzero(self.adjacency[i] > 0)}

    def replace(self, **sections: Any) -> Scenario:
        """Return a copy with whole sections replaced, validated again."""
        return validate(dataclasses.replace(self, **sections))

    def with_variant(self, **changes: Any) -> Scenario:
        """Return a copy with some variant fields changed (validated)."""
        return self.replace(variant=dataclasses.replace(self.variant, **changes))

    def to_dict(self) -> dict[str, Any]:
        """Return the scenario as plain YAML-able data (inverse of ``scenario_from_dict``)."""
        def plain(obj: Any) -> Any:
            if dataclasses.is_dataclass(obj):
                return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
            if isinstance(obj, tuple | list):
                return [plain(x) for x in obj]
            if isinstance(obj, np.ndarray):
                return obj.tolist()
            if isinstance(obj, np.generic):
                return obj.item()
            return obj
        leader = plain(self.leader)
        allowed = LEADER_KEYS[self.leader.trajectory]
        leader = {k: v for k, v in leader.items() if k in allowed}
        return {
            'scenario': plain(self.scenario),
            'leader': leader,
            'robot': plain(self.robot),
            'followers': [plain(f) for f in self.followers],
            'graph': {'adjacency': self.adjacency.tolist()},
            'gains': plain(self.gains),
            'variant': plain(self.variant),
        }


# -- generic typed loading -------------------------------------------------------------

#: Keys that may be left out (they take the dataclass default).
OPTIONAL: dict[type, set[str]] = {
    Settings: {'name', 'seed', 'plant_substeps'},
    FollowerSpec: {'leader_link', 'disturbance', 'offset_frame'},
    RobotParams: {'wheel_torque_max', 'wheel_speed_max'},
    DisturbanceParams: {'delta1', 'delta2'},
    Sinusoid: {'bias', 'amplitude', 'frequency', 'phase'},
    KinematicGains: {'smc_eta_v', 'smc_eta_omega', 'omega_max'},
    EstimatorGains: {'alpha_min', 'max_position_correction', 'max_heading_correction',
                     'leader_share'},
    Variant: {'estimator', 'controller', 'observer', 'comm_noise_std', 'consensus'},
}

#: Keys a leader section may have, per trajectory.
LEADER_KEYS: dict[str, set[str]] = {
    'sinusoid': {'trajectory', 'origin', 'heading', 'speed', 'amplitude', 'frequency', 'phase',
                 'speed_ramp'},
    'line': {'trajectory', 'origin', 'heading', 'speed', 'speed_ramp'},
    'circle': {'trajectory', 'origin', 'heading', 'speed', 'radius', 'clockwise', 'speed_ramp'},
    'figure_eight': {'trajectory', 'origin', 'heading', 'amplitude', 'frequency', 'speed_ramp'},
}


#: Leader keys that may be left out; every other key of the chosen trajectory is required.
LEADER_OPTIONAL = {'clockwise', 'speed_ramp'}


def _convert(kind: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(kind)
    if kind is float:
        return config.number(value, key)
    if kind is int:
        return config.integer(value, key)
    if kind is bool:
        return config.boolean(value, key)
    if kind is str:
        return config.string(value, key)
    if origin is tuple:
        args = typing.get_args(kind)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(key, f'expected a list of {len(args)} numbers, got '
                              f'{config.short(value)}')
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, f'{key}[{i}]') for i, (a, v) in pairs)
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        return _build(kind, value, key)
    raise TypeError(f'no loader for {kind!r}')  # a programming error, not a config error


def _build(cls: type, data: Any, key: str, allowed: set[str] | None = None) -> Any:
    config.mapping(data, key)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    config.known_keys(data, allowed if allowed is not None else names, key)
    values = {}
    if allowed is None:
        optional = OPTIONAL.get(cls, set())
    else:    # a leader section: the chosen trajectory's keys are required
        optional = set(names) - (allowed - LEADER_OPTIONAL)
    for f in dataclasses.fields(cls):
        sub = f'{key}.{f.name}' if key else f.name
        if f.name in data:
            values[f.name] = _convert(hints[f.name], data[f.name], sub)
        elif f.name not in optional:
            raise ConfigError(sub, 'missing required key')
    return cls(**values)


def _positive(obj: Any, key: str, names: list[str] | None = None, allow_zero: bool = False
              ) -> None:
    """Check that the numeric fields ``names`` (default: all) of a dataclass are > 0 (>= 0)."""
    check = config.non_negative if allow_zero else config.positive
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if (names is None or f.name in names) and not isinstance(value, bool) \
                and isinstance(value, int | float):
            check(value, f'{key}.{f.name}')


def scenario_from_dict(data: Any) -> Scenario:
    """Build and validate a scenario from plain data (a parsed YAML document)."""
    config.mapping(data, '(top level)')
    sections = ['scenario', 'leader', 'robot', 'followers', 'graph', 'gains', 'variant']
    config.known_keys(data, sections)
    # gains (designed when left out) and variant are optional
    config.required_keys(data, sections[:-2], what='section')
    settings = _build(Settings, data['scenario'], 'scenario')
    leader_data = data['leader']
    config.mapping(leader_data, 'leader')
    config.required_keys(leader_data, ['trajectory'], 'leader')
    trajectory = config.choice(leader_data['trajectory'], TRAJECTORIES, 'leader.trajectory')
    leader = _build(LeaderParams, leader_data, 'leader', allowed=LEADER_KEYS[trajectory])
    robot = _build(RobotParams, data['robot'], 'robot')
    followers_data = data['followers']
    limits.check_follower_list(followers_data)
    followers = tuple(_build(FollowerSpec, f, f'followers[{i}]')
                      for i, f in enumerate(followers_data))
    limits.check_settings(settings, len(followers))     # before the gain design samples it
    graph_data = data['graph']
    config.mapping(graph_data, 'graph', 'a mapping with key adjacency')
    config.known_keys(graph_data, ['adjacency'], 'graph')
    config.required_keys(graph_data, ['adjacency'], 'graph')
    adjacency = _adjacency(graph_data['adjacency'], len(followers))
    variant = _build(Variant, data.get('variant', {}), 'variant')
    # the paper's consensus sums the errors: designed gains are divided by the largest w_i
    weight = 1.0 if variant.consensus != 'paper' else \
        max(1.0, float(np.max(adjacency.sum(axis=1) + [f.leader_link for f in followers])))
    gains = _gains(data.get('gains', {}), settings, leader, robot, weight)
    return validate(Scenario(settings, leader, robot, followers, adjacency, gains, variant))


def _gains(data: Any, settings: Settings, leader: LeaderParams, robot: RobotParams,
           weight: float) -> Gains:
    """Return the given gain groups, and the designed ones for the groups left out."""
    config.mapping(data, 'gains')
    hints = typing.get_type_hints(Gains)
    config.known_keys(data, list(hints), 'gains')
    designed = design.default_gains(settings.control_period, settings.duration, leader,
                                    robot, weight)
    groups: dict[str, Any] = {name: _build(kind, data[name], f'gains.{name}') if name in data
                              else getattr(designed, name) for name, kind in hints.items()}
    return Gains(**groups)


def _adjacency(value: Any, n: int) -> np.ndarray:
    key = 'graph.adjacency'
    if not isinstance(value, list) or len(value) != n:
        raise ConfigError(key, f'expected a {n}x{n} matrix (one row per follower), got '
                          f'{config.short(value)}')
    rows = []
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != n:
            raise ConfigError(f'{key}[{i}]', f'expected {n} numbers, got {config.short(row)}')
        rows.append([config.number(x, f'{key}[{i}][{j}]') for j, x in enumerate(row)])
    return np.array(rows, dtype=float).reshape(n, n)


def validate(s: Scenario) -> Scenario:
    """Check a scenario's values and the paper's conditions; return it unchanged."""
    st = s.scenario
    limits.check_settings(st, len(s.followers))
    _positive(s.robot, 'robot', ['m1', 'm2', 'b', 'r', 'wheel_torque_max', 'wheel_speed_max'])
    _positive(s.robot, 'robot', ['d1', 'd2', 'c'], allow_zero=True)
    _validate_leader(s.leader)
    _positive(s.gains.estimator, 'gains.estimator',
              [f.name for f in dataclasses.fields(EstimatorGains) if f.name != 'leader_share'])
    if not 0.0 <= s.gains.estimator.leader_share < 1.0:
        raise ConfigError('gains.estimator.leader_share',
                          f'must be in [0, 1), got {s.gains.estimator.leader_share}')
    _positive(s.gains.observer, 'gains.observer')
    _positive(s.gains.kinematic, 'gains.kinematic', ['k1', 'k2', 'k3', 'A', 'B', 'omega_max'])
    _positive(s.gains.kinematic, 'gains.kinematic', ['smc_eta_v', 'smc_eta_omega'],
              allow_zero=True)
    _positive(s.gains.dynamic, 'gains.dynamic')
    config.choice(s.variant.estimator, ESTIMATORS, 'variant.estimator')
    config.choice(s.variant.controller, CONTROLLERS, 'variant.controller')
    config.choice(s.variant.observer, OBSERVERS, 'variant.observer')
    config.choice(s.variant.consensus, CONSENSUS, 'variant.consensus')
    _positive(s.variant, 'variant', ['comm_noise_std'], allow_zero=True)
    _validate_followers(s)
    _validate_graph(s)
    _validate_gains(s)
    return s


def _validate_leader(p: LeaderParams) -> None:
    _positive(p, 'leader', ['speed_ramp'], allow_zero=True)
    if p.trajectory in ('sinusoid', 'line', 'circle'):
        _positive(p, 'leader', ['speed'])
    if p.trajectory == 'circle':
        _positive(p, 'leader', ['radius'])
    if p.trajectory == 'figure_eight':
        _positive(p, 'leader', ['amplitude', 'frequency'])


def _validate_followers(s: Scenario) -> None:
    seen: dict[int, int] = {}
    for i, f in enumerate(s.followers):
        if f.id < 1:
            raise ConfigError(f'followers[{i}].id', f'robot ids are positive integers, got {f.id}')
        if f.id in seen:
            raise ConfigError(f'followers[{i}].id',
                              f'duplicate robot id {f.id} (also followers[{seen[f.id]}])')
        seen[f.id] = i
        if f.leader_link < 0:
            raise ConfigError(f'followers[{i}].leader_link', f'must be >= 0, got {f.leader_link}')
        config.choice(f.offset_frame, FRAMES, f'followers[{i}].offset_frame')
    refusal = design.check_leader_frame(
        s.leader, s.scenario.duration,
        {i: f.offset[1] for i, f in enumerate(s.followers) if f.offset_frame == 'leader'})
    if refusal is not None:
        raise ConfigError(refusal.key, refusal.reason)


def _validate_graph(s: Scenario) -> None:
    a, ids = s.adjacency, s.robot_ids
    key = 'graph.adjacency'
    for i in range(len(ids)):
        if a[i, i] != 0:
            raise ConfigError(f'{key}[{i}][{i}]', f'self-loop on robot {ids[i]} (a_ii must be 0)')
        for j in range(len(ids)):
            if a[i, j] < 0:
                raise ConfigError(f'{key}[{i}][{j}]', f'weights must be >= 0, got {a[i, j]}')
            if a[i, j] != a[j, i]:
                raise ConfigError(f'{key}[{i}][{j}]',
                                  f'asymmetric: a({ids[i]},{ids[j]}) = {a[i, j]} but '
                                  f'a({ids[j]},{ids[i]}) = {a[j, i]}; the graph is undirected')
    if not graph_mod.is_connected(a):
        raise ConfigError(key, 'the followers\' graph is not connected')
    if not np.any(s.leader_links > 0):
        raise ConfigError('followers[].leader_link',
                          'no follower is linked to the leader (every a_i0 is 0)')
    h_min = float(np.linalg.eigvalsh(graph_mod.h_matrix(a, s.leader_links)).min())
    if h_min <= 0:
        raise ConfigError('graph', f'H = L + diag(a_i0) is not positive definite '
                          f'(smallest eigenvalue {h_min:.3g}; Lemma 1)')


def _validate_gains(s: Scenario) -> None:
    refusal = design.check_observer(s.robot, s.gains.observer, s.scenario.control_period) \
        if s.variant.observer == 'eso' else None
    refusal = refusal or design.check_estimator(
        s.gains.estimator, s.adjacency, s.leader_links, s.scenario.control_period,
        normalised=s.variant.consensus == 'normalised',
        switching=s.variant.estimator == 'proposed',
        bounds=acceleration_bounds(s.leader, s.scenario.duration))
    refusal = refusal or sampled.check_kinematic(
        s.gains.kinematic, s.scenario.control_period, s.variant.controller, s.leader,
        s.scenario.duration)
    if refusal is not None:
        raise ConfigError(refusal.key, refusal.reason)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario YAML file."""
    return scenario_from_dict(config.load_yaml_file(path))


def gain_values(scn: Scenario) -> dict[str, float]:
    """Every gain of a scenario by its parameter name ``gains.<section>.<name>``."""
    return {f'gains.{section.name}.{f.name}': float(getattr(getattr(scn.gains, section.name),
                                                            f.name))
            for section in dataclasses.fields(scn.gains)
            for f in dataclasses.fields(getattr(scn.gains, section.name))}


def with_overrides(scn: Scenario, changes: dict[str, Any], robot_id: int | None = None
                   ) -> Scenario:
    """Return ``scn`` with gains and a leader link replaced, validated again.

    ``changes`` maps ``gains.<section>.<name>`` to a number, and ``leader_link`` to the new
    a_i0 of follower ``robot_id``. Raises ConfigError naming the key: an unknown gain, a
    value that is not a finite number, or one the scenario's validation refuses (a
    negative gain, a non-Hurwitz observer, ...); a condition on several keys names the
    keys that were changed too.
    """
    groups: dict[str, dict[str, float]] = {}
    sections: dict[str, Any] = {}
    for key, value in changes.items():
        if key == 'leader_link' and robot_id is not None:
            link = config.number(value, key)
            sections['followers'] = tuple(dataclasses.replace(f, leader_link=link)
                                          if f.id == robot_id else f for f in scn.followers)
            continue
        parts = key.split('.')
        if len(parts) != 3 or parts[0] != 'gains' or not hasattr(scn.gains, parts[1]) or \
                not hasattr(getattr(scn.gains, parts[1]), parts[2]):
            raise ConfigError(key, 'no such gain')
        groups.setdefault(parts[1], {})[parts[2]] = config.number(value, key)
    if groups:
        sections['gains'] = dataclasses.replace(scn.gains, **{
            name: dataclasses.replace(getattr(scn.gains, name), **values)
            for name, values in groups.items()})
    try:
        return scn.replace(**sections)
    except ConfigError as exc:
        if exc.key in changes:
            raise
        changed = ', '.join(f'{k}={v}' for k, v in changes.items())
        raise ConfigError(exc.key, f'{exc.reason} (with {changed})') from None
