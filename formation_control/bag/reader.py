"""Reading rosbag2 bags (``rosbags``): a run back from any bag of the topic table.

:func:`read_run` rebuilds a :class:`~formation_control.core.recording.RunArrays` from a bag
written by :func:`~formation_control.bag.writer.write_run` or by a live recorder (messages
may be missing, duplicated or out of order; unknown topics are ignored). Headings travel
as yaw quaternions, so a heading read back is wrapped to ``(-pi, pi]``; every other value
roundtrips exactly. Importable without rclpy.

Nothing in the bag is trusted (:mod:`.source` opens it): the arrays are sized from the
scenario (or the bag's custom metadata, or the message count), never from a stamp; a stamp
outside the run, a stamp older than the previous one of its topic, a message that does
not decode are counted and reported in one :class:`~.source.BagWarning`, not used.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_control.bag.source import BagError, BagWarning, open_bag
from formation_control.bag.writer import (
    CUSTOM_ROBOT_IDS,
    CUSTOM_STEPS,
    CUSTOM_WALL_S,
    ROBOT_TOPICS,
    TYPESTORE,
    control_period_of,
    normalise_msgtype,
)
from formation_control.core import config, limits
from formation_control.core.angles import quaternion_to_yaw
from formation_control.core.config import ConfigError, parse_yaml
from formation_control.core.recording import RunArrays
from formation_control.ros.names import (
    CLOCK,
    CLOCK_TOPIC,
    JOINT_STATE,
    LEADER_TOPIC,
    NS_PER_S,
    ODOMETRY,
    POSE_STAMPED,
    SCENARIO_TOPIC,
    TIME_REFERENCE,
    TWIST_STAMPED,
    VECTOR3_STAMPED,
    WHEEL_NAMES,
    parse_robot_topic,
    period_ns,
    step_of,
)


def stamp_ns(stamp: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def _decode_odometry(msg: Any) -> tuple[int, tuple[float, ...]]:
    p = msg.pose.pose
    q = p.orientation
    tw = msg.twist.twist
    return stamp_ns(msg.header.stamp), (
        p.position.x, p.position.y, float(quaternion_to_yaw(q.z, q.w, q.x, q.y)),
        tw.linear.x, tw.angular.z)


def _decode_pose(msg: Any) -> tuple[int, tuple[float, ...]]:
    p = msg.pose
    q = p.orientation
    return stamp_ns(msg.header.stamp), (
        p.position.x, p.position.y, float(quaternion_to_yaw(q.z, q.w, q.x, q.y)))


def _decode_joint_state(msg: Any) -> tuple[int, tuple[float, ...]]:
    effort = [float(e) for e in msg.effort]
    names = list(msg.name)
    if all(w in names for w in WHEEL_NAMES) and len(effort) == len(names):
        values = tuple(effort[names.index(w)] for w in WHEEL_NAMES)
    elif len(effort) == 2:
        values = (effort[0], effort[1])
    else:
        values = (math.nan, math.nan)
    return stamp_ns(msg.header.stamp), values


def _decode_twist(msg: Any) -> tuple[int, tuple[float, ...]]:
    return stamp_ns(msg.header.stamp), (msg.twist.linear.x, msg.twist.angular.z)


def _decode_vector3(msg: Any) -> tuple[int, tuple[float, ...]]:
    return stamp_ns(msg.header.stamp), (msg.vector.x, msg.vector.y)


def _decode_age(msg: Any) -> tuple[int, tuple[float, ...]]:
    # the information age of a leader estimate (ros.codec.AgeEncoder)
    stamp = stamp_ns(msg.header.stamp)
    return stamp, ((stamp - stamp_ns(msg.time_ref)) / NS_PER_S,)


_DECODERS: dict[str, Callable[[Any], tuple[int, tuple[float, ...]]]] = {
    ODOMETRY: _decode_odometry,
    POSE_STAMPED: _decode_pose,
    JOINT_STATE: _decode_joint_state,
    TWIST_STAMPED: _decode_twist,
    VECTOR3_STAMPED: _decode_vector3,
    TIME_REFERENCE: _decode_age,
}


def _classify(topic: str, msgtype: str) -> tuple[str, int | None] | None:
    """Return (RunArrays field or 'clock', robot id) for a known topic, else None."""
    if topic == CLOCK_TOPIC:
        key, rid, expected = 'clock', None, CLOCK
    elif topic == LEADER_TOPIC:
        key, rid, expected = 'leader', None, ODOMETRY
    else:
        parsed = parse_robot_topic(topic)
        if parsed is None or parsed[1] not in ROBOT_TOPICS:
            return None
        rid = parsed[0]
        expected, key = ROBOT_TOPICS[parsed[1]]
    if normalise_msgtype(msgtype) != expected:
        warnings.warn(f'ignoring topic {config.short(topic)}: type {config.short(msgtype)}, '
                      f'expected {expected!r}', BagWarning, stacklevel=3)
        return None
    return key, rid


def _period_from_clock(stamps: list[int]) -> int:
    distinct = np.unique(np.asarray(stamps, dtype=np.int64))
    if distinct.size < 2:
        raise ValueError('cannot determine the control period: the bag has no '
                         f"{SCENARIO_TOPIC} with ['scenario']['control_period'] and "
                         f'fewer than two distinct {CLOCK_TOPIC} stamps')
    return int(np.median(np.diff(distinct)))


def _int_list(text: str, key: str) -> list[int]:
    text = text.strip()
    try:
        ids = [int(i) for i in text.split(',')] if text else []
    except ValueError:
        raise ConfigError(key, f'expected comma-separated ids, got {config.short(text)}'
                          ) from None
    return [config.integer(i, key, 1) for i in ids]


def _order_ids(scenario: dict, seen: set[int], custom: dict[str, str]) -> list[int]:
    if custom.get(CUSTOM_ROBOT_IDS) is not None:
        ids = _int_list(custom[CUSTOM_ROBOT_IDS], CUSTOM_ROBOT_IDS)
    else:
        ids = []
        followers = scenario.get('followers') if isinstance(scenario, dict) else None
        if isinstance(followers, list):
            for entry in followers:
                rid = entry.get('id') if isinstance(entry, dict) else None
                if isinstance(rid, int) and not isinstance(rid, bool) and rid not in ids:
                    ids.append(rid)
        ids.extend(sorted(seen - set(ids)))
    if len(ids) > limits.MAX_FOLLOWERS:
        raise ConfigError('robot ids', f'{len(ids)} robots, more than the '
                          f'{limits.MAX_FOLLOWERS} supported')
    return ids


def _scenario_steps(scenario: dict, period: float | None) -> int | None:
    """Return the steps of the run the scenario describes (within the limits), or None."""
    try:
        duration = scenario['scenario']['duration']
    except (KeyError, TypeError):
        return None
    if period is None:
        return None
    duration = config.number(duration, 'scenario.duration', 0.0, limits.MAX_DURATION)
    return int(round(duration / period)) + 1


@dataclass
class _Tally:
    """What was wrong in a bag's messages (reported in one warning)."""

    undecodable: int = 0
    out_of_range: int = 0
    out_of_order: int = 0
    bad_scenario: str = ''

    def report(self, path: Path, steps: int) -> None:
        parts = []
        if self.out_of_range:
            parts.append(f'{self.out_of_range} messages stamped outside the run\'s {steps} '
                         'steps ignored')
        if self.out_of_order:
            parts.append(f'{self.out_of_order} stamped before the previous one of their topic')
        if self.undecodable:
            parts.append(f'{self.undecodable} messages that do not decode ignored')
        if self.bad_scenario:
            parts.append(f'{SCENARIO_TOPIC} ignored ({self.bad_scenario})')
        if parts:
            warnings.warn(f'{path}: ' + '; '.join(parts), BagWarning, stacklevel=3)


def read_run(path: str | Path) -> RunArrays:
    """Rebuild a :class:`RunArrays` from a bag (MCAP or sqlite3, detected from metadata).

    Each message goes to step ``k = round(header.stamp / control_period)`` with the
    control period from the ``/formation/scenario`` topic (or, if that is absent, from the
    ``/clock`` spacing). Missing samples stay NaN; of duplicates the last in the bag wins;
    unknown topics are ignored. Robot ids come from the topic names (ordered as in the
    scenario's follower list). The number of steps is the scenario's (or, without one, the
    largest message count of a topic), cut to the last step with a message, unless the bag
    carries the custom metadata :func:`write_run` stores. Raises :class:`BagError` (one
    line naming the file) for a bag that cannot be read.
    """
    path = Path(path)
    try:
        return _read_run(path)
    except BagError:
        raise
    except (ConfigError, ValueError) as exc:
        key = exc.key if isinstance(exc, ConfigError) else None
        reason = f'{key}: {exc.reason}' if isinstance(exc, ConfigError) else str(exc)
        raise BagError(str(path), config.one_line(reason)) from None


def _read_run(path: Path) -> RunArrays:
    deser = TYPESTORE.deserialize_cdr
    tally = _Tally()
    source = open_bag(path)
    custom = source.custom
    scenario: dict = {}
    clock_stamps: list[int] = []
    samples: dict[tuple[str, int | None], tuple[list[int], list[tuple[float, ...]]]] = {}
    kinds: dict[tuple[str, str], tuple[str, int | None] | None] = {}
    for topic, msgtype, _, data in source.messages():
        if topic == SCENARIO_TOPIC:
            try:
                loaded = parse_yaml(deser(data, normalise_msgtype(msgtype)).data,
                                    SCENARIO_TOPIC)
            except Exception as exc:   # noqa: BLE001 (trust nothing in the bag)
                tally.bad_scenario = config.one_line(str(exc), 100)
                continue
            if isinstance(loaded, dict):
                scenario = loaded
            continue
        if (topic, msgtype) not in kinds:
            kinds[topic, msgtype] = _classify(topic, msgtype)
        key = kinds[topic, msgtype]
        if key is None:
            continue
        try:
            msg = deser(data, normalise_msgtype(msgtype))
            if key[0] == 'clock':
                clock_stamps.append(stamp_ns(msg.clock))
                continue
            stamp, values = _DECODERS[normalise_msgtype(msgtype)](msg)
        except Exception:   # noqa: BLE001 (a damaged message: counted, not used)
            tally.undecodable += 1
            continue
        stamps, vals = samples.setdefault(key, ([], []))
        stamps.append(stamp)
        vals.append(values)

    try:
        period = control_period_of(scenario)
        if period is not None:
            period = config.number(period, 'scenario.control_period',
                                   limits.MIN_CONTROL_PERIOD, limits.MAX_CONTROL_PERIOD)
        scenario_steps = _scenario_steps(scenario, period)
    except (ConfigError, ValueError) as exc:
        tally.bad_scenario = config.one_line(str(exc), 100)
        scenario, period, scenario_steps = {}, None, None
    period_of_steps = period_ns(period) if period is not None else _period_from_clock(
        clock_stamps)
    if period_of_steps <= 0:
        raise ValueError(f'control period must be positive, got {period!r} s')

    def steps_of(stamps: list[int]) -> np.ndarray:
        return step_of(np.asarray(stamps, dtype=np.int64), period_of_steps)

    seen = {rid for (_, rid) in samples if rid is not None}
    ids = _order_ids(scenario, seen, custom)
    if custom.get(CUSTOM_STEPS) is not None:
        try:
            steps = int(custom[CUSTOM_STEPS].strip())
        except ValueError:
            raise ConfigError(CUSTOM_STEPS, f'not an integer: '
                              f'{config.short(custom[CUSTOM_STEPS])}') from None
        steps = config.integer(steps, CUSTOM_STEPS, 0, limits.MAX_STEPS)
        bound, exact = steps, True
    else:
        counts = [len(s) for s, _ in samples.values()] + [len(clock_stamps)]
        bound = scenario_steps if scenario_steps is not None else max(counts)
        bound, exact = min(bound, limits.MAX_STEPS), False
    need, budget = limits.run_bytes(bound, len(ids)), limits.memory_budget()
    if need > budget:
        raise ValueError(f'{bound} steps x {len(ids)} robots need {need >> 20} MiB, more '
                         f'than the {budget >> 20} MiB this machine can spare')
    step_sets = {key: steps_of(s) for key, (s, _) in samples.items()}
    clock_steps = steps_of(clock_stamps)
    if not exact:
        last = [int(ks[(ks >= 0) & (ks < bound)].max(initial=-1))
                for ks in [*step_sets.values(), clock_steps]]
        steps = min(bound, max(last, default=-1) + 1)
    for ks in [*step_sets.values(), clock_steps]:
        tally.out_of_range += int(np.count_nonzero((ks < 0) | (ks >= steps)))
    for stamps, _ in samples.values():
        tally.out_of_order += int(np.count_nonzero(np.diff(np.asarray(stamps,
                                                                      dtype=np.int64)) < 0))
    tally.report(path, steps)

    index = {rid: n for n, rid in enumerate(ids)}
    run = RunArrays.empty(steps, ids, scenario=scenario,
                          control_period=period_of_steps / NS_PER_S)
    if period is not None:
        run.t = np.arange(steps) * period
    if custom.get(CUSTOM_WALL_S) is not None:
        try:
            run.wall_s = float(custom[CUSTOM_WALL_S])
        except ValueError:
            pass

    for (field_name, rid), (_, vals) in samples.items():
        ks = step_sets[field_name, rid]
        arr = np.asarray(vals, dtype=np.float64)
        # keep the last message of each step: unique over the reversed order
        rev_k = ks[::-1]
        uniq, first = np.unique(rev_k, return_index=True)
        rows = arr[::-1][first]
        keep = (uniq >= 0) & (uniq < steps)
        uniq, rows = uniq[keep], rows[keep]
        target = getattr(run, field_name)
        if target.ndim == 2 and rid is not None:      # one value per step and robot
            rows = rows[:, 0]
        if rid is None:
            target[uniq] = rows
        elif rid in index:
            target[uniq, index[rid]] = rows
    return run
