"""Reading rosbag2 bags (``rosbags``): a run back from any bag of the topic table.

:func:`read_run` rebuilds a :class:`~formation_control.core.recording.RunArrays` from a bag
written by :func:`~formation_control.bag.writer.write_run` or by a live recorder (messages
may be missing, duplicated or out of order; unknown topics are ignored). Headings travel
as yaw quaternions, so a heading read back is wrapped to ``(-pi, pi]``; every other value
roundtrips exactly. Importable without rclpy.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader

from formation_control.bag.writer import (
    CUSTOM_ROBOT_IDS,
    CUSTOM_STEPS,
    CUSTOM_WALL_S,
    ROBOT_TOPICS,
    TYPESTORE,
    control_period_of,
    normalise_msgtype,
)
from formation_control.core.angles import quaternion_to_yaw
from formation_control.core.config import parse_yaml
from formation_control.core.recording import RunArrays
from formation_control.ros.codec import INFO_AGE_INDEX
from formation_control.ros.names import (
    CLOCK,
    CLOCK_TOPIC,
    JOINT_STATE,
    LEADER_TOPIC,
    NS_PER_S,
    ODOMETRY,
    POSE_STAMPED,
    SCENARIO_TOPIC,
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


_DECODERS: dict[str, Callable[[Any], tuple[int, tuple[float, ...]]]] = {
    ODOMETRY: _decode_odometry,
    POSE_STAMPED: _decode_pose,
    JOINT_STATE: _decode_joint_state,
    TWIST_STAMPED: _decode_twist,
    VECTOR3_STAMPED: _decode_vector3,
}


def _classify(conn: Connection) -> tuple[str, int | None] | None:
    """Return (RunArrays field or 'clock', robot id) for a known topic, else None."""
    if conn.topic == CLOCK_TOPIC:
        key, rid, msgtype = 'clock', None, CLOCK
    elif conn.topic == LEADER_TOPIC:
        key, rid, msgtype = 'leader', None, ODOMETRY
    else:
        parsed = parse_robot_topic(conn.topic)
        if parsed is None or parsed[1] not in ROBOT_TOPICS:
            return None
        rid = parsed[0]
        msgtype, key = ROBOT_TOPICS[parsed[1]]
    if normalise_msgtype(conn.msgtype) != msgtype:
        warnings.warn(f'ignoring topic {conn.topic!r}: type {conn.msgtype!r}, expected '
                      f'{msgtype!r}', stacklevel=3)
        return None
    return key, rid


def _custom_metadata(reader: Reader) -> dict[str, str]:
    custom = getattr(getattr(reader.storage, 'metadata', None), 'custom', None)
    return dict(custom) if isinstance(custom, dict) else {}


def _period_from_clock(stamps: list[int]) -> int:
    distinct = np.unique(np.asarray(stamps, dtype=np.int64))
    if distinct.size < 2:
        raise ValueError('cannot determine the control period: the bag has no '
                         f"{SCENARIO_TOPIC} with ['scenario']['control_period'] and "
                         f'fewer than two distinct {CLOCK_TOPIC} stamps')
    return int(np.median(np.diff(distinct)))


def _order_ids(scenario: dict, seen: set[int], custom: dict[str, str]) -> list[int]:
    if custom.get(CUSTOM_ROBOT_IDS) is not None:
        text = custom[CUSTOM_ROBOT_IDS].strip()
        return [int(i) for i in text.split(',')] if text else []
    ids: list[int] = []
    followers = scenario.get('followers') if isinstance(scenario, dict) else None
    if isinstance(followers, list):
        for entry in followers:
            if isinstance(entry, dict) and 'id' in entry and int(entry['id']) not in ids:
                ids.append(int(entry['id']))
    ids.extend(sorted(seen - set(ids)))
    return ids


def read_run(path: str | Path) -> RunArrays:
    """Rebuild a :class:`RunArrays` from a bag (MCAP or sqlite3, detected from metadata).

    Each message goes to step ``k = round(header.stamp / control_period)`` with the
    control period from the ``/formation/scenario`` topic (or, if that is absent, from the
    ``/clock`` spacing). Missing samples stay NaN; of duplicates the last in the bag wins;
    unknown topics are ignored. Robot ids come from the topic names (ordered as in the
    scenario's follower list) and the number of steps from the latest stamp, unless the
    bag carries the custom metadata :func:`write_run` stores.
    """
    path = Path(path)
    deser = TYPESTORE.deserialize_cdr
    scenario: dict = {}
    clock_stamps: list[int] = []
    samples: dict[tuple[str, int | None], tuple[list[int], list[tuple[float, ...]]]] = {}
    with Reader(path) as reader:
        custom = _custom_metadata(reader)
        scenario_conns = [c for c in reader.connections if c.topic == SCENARIO_TOPIC]
        if scenario_conns:
            for conn, _, data in reader.messages(connections=scenario_conns):
                loaded = parse_yaml(deser(data, conn.msgtype).data, SCENARIO_TOPIC)
                if isinstance(loaded, dict):
                    scenario = loaded
        known = {}
        for conn in reader.connections:
            cls = _classify(conn)
            if cls is not None:
                known[conn.id] = cls
        if known:
            conns = [c for c in reader.connections if c.id in known]
            for conn, _, data in reader.messages(connections=conns):
                key = known[conn.id]
                msg = deser(data, conn.msgtype)
                if key[0] == 'clock':
                    clock_stamps.append(stamp_ns(msg.clock))
                    continue
                stamp, values = _DECODERS[conn.msgtype](msg)
                stamps, vals = samples.setdefault(key, ([], []))
                stamps.append(stamp)
                vals.append(values)
                if key[0] == 'leader_estimate':       # its information age travels along
                    stamps, vals = samples.setdefault(('info_age', key[1]), ([], []))
                    stamps.append(stamp)
                    vals.append((float(msg.pose.covariance[INFO_AGE_INDEX]),))

    period = control_period_of(scenario)
    period_of_steps = period_ns(period) if period is not None else _period_from_clock(
        clock_stamps)
    if period_of_steps <= 0:
        raise ValueError(f'control period must be positive, got {period!r} s')

    def steps_of(stamps: list[int]) -> np.ndarray:
        return step_of(np.asarray(stamps, dtype=np.int64), period_of_steps)

    if custom.get(CUSTOM_STEPS) is not None:
        steps = int(custom[CUSTOM_STEPS])
    else:
        last = [int(steps_of(s).max()) for s, _ in samples.values() if s]
        if clock_stamps:
            last.append(int(steps_of(clock_stamps).max()))
        steps = max(last) + 1 if last else 0
        steps = max(steps, 0)

    seen = {rid for (_, rid) in samples if rid is not None}
    ids = _order_ids(scenario, seen, custom)
    index = {rid: n for n, rid in enumerate(ids)}
    run = RunArrays.empty(steps, ids, scenario=scenario,
                          control_period=period_of_steps / NS_PER_S)
    if period is not None:
        run.t = np.arange(steps) * period
    if custom.get(CUSTOM_WALL_S) is not None:
        run.wall_s = float(custom[CUSTOM_WALL_S])

    for (field, rid), (stamps, vals) in samples.items():
        ks = steps_of(stamps)
        arr = np.asarray(vals, dtype=np.float64)
        # keep the last message of each step: unique over the reversed order
        rev_k = ks[::-1]
        uniq, first = np.unique(rev_k, return_index=True)
        rows = arr[::-1][first]
        keep = (uniq >= 0) & (uniq < steps)
        uniq, rows = uniq[keep], rows[keep]
        target = getattr(run, field)
        if target.ndim == 2 and rid is not None:      # one value per step and robot
            rows = rows[:, 0]
        if rid is None:
            target[uniq] = rows
        elif rid in index:
            target[uniq, index[rid]] = rows
    return run
