"""Rosbag2 recording and replay of a run, without ROS (the ``rosbags`` library).

A run is stored with standard messages on the topics of the design (one namespace
``robot_<id>`` per follower, ``frame_id`` ``'world'``, every ``header.stamp`` the sim time
``t_k`` computed in integer nanoseconds as ``k * period_ns``). :func:`write_run` writes a
:class:`~formation_control.core.recording.RunArrays` to a bag, :func:`read_run` rebuilds one
from a bag written by :func:`write_run` or by a live DDS recorder (messages may be missing,
duplicated or out of order; unknown topics are ignored). :class:`BagWriter` is the thin,
always-closing wrapper around the ``rosbags`` writer that both use.

Headings travel as yaw quaternions, so a heading read back from a bag is wrapped to
``(-pi, pi]``; every other value roundtrips exactly.
"""

from __future__ import annotations

import math
import re
import threading
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import yaml
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from formation_control.core import angles
from formation_control.core.recording import RunArrays

#: The typestore every message of this package is (de)serialised with.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

#: Storage names accepted by :class:`BagWriter`.
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}

FRAME_ID = 'world'
LEADER_CHILD_FRAME = 'leader'
WHEEL_NAMES = ('left_wheel', 'right_wheel')

CLOCK_TOPIC = '/clock'
LEADER_TOPIC = '/leader/state'
SCENARIO_TOPIC = '/formation/scenario'

CLOCK = 'rosgraph_msgs/msg/Clock'
ODOMETRY = 'nav_msgs/msg/Odometry'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'
VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
STRING = 'std_msgs/msg/String'

#: Per-robot topic suffix -> (message type, RunArrays field).
ROBOT_TOPICS: dict[str, tuple[str, str]] = {
    'leader_estimate': (ODOMETRY, 'leader_estimate'),
    'pose': (POSE_STAMPED, 'pose'),
    'wheel_effort': (JOINT_STATE, 'effort'),
    'cmd_vel': (TWIST_STAMPED, 'cmd'),
    'state_estimate': (ODOMETRY, 'state_estimate'),
    'disturbance_estimate': (VECTOR3_STAMPED, 'disturbance_estimate'),
    'ground_truth': (ODOMETRY, 'truth'),
    'disturbance': (VECTOR3_STAMPED, 'disturbance'),
}

#: Keys of the bag's custom metadata written by :func:`write_run` (absent in live bags).
CUSTOM_STEPS = 'formation_control.steps'
CUSTOM_ROBOT_IDS = 'formation_control.robot_ids'
CUSTOM_WALL_S = 'formation_control.wall_s'

#: Offered QoS of the scenario topic: reliable, transient local (latched), depth 1, so that
#: ``ros2 bag play`` republishes it like the live system does.
SCENARIO_QOS = (
    '- history: keep_last\n  depth: 1\n  reliability: reliable\n'
    '  durability: transient_local\n  deadline: {sec: 0, nsec: 0}\n'
    '  lifespan: {sec: 0, nsec: 0}\n  liveliness: automatic\n'
    '  liveliness_lease_duration: {sec: 0, nsec: 0}\n'
    '  avoid_ros_namespace_conventions: false\n')

_ROBOT_TOPIC_RE = re.compile(r'^/robot_(\d+)/([A-Za-z0-9_]+)$')
_NS_PER_S = 1_000_000_000

_T = TYPESTORE.types
_Time = _T['builtin_interfaces/msg/Time']
_Header = _T['std_msgs/msg/Header']
_Point = _T['geometry_msgs/msg/Point']
_Quaternion = _T['geometry_msgs/msg/Quaternion']
_Pose = _T['geometry_msgs/msg/Pose']
_PoseWithCovariance = _T['geometry_msgs/msg/PoseWithCovariance']
_Vector3 = _T['geometry_msgs/msg/Vector3']
_Twist = _T['geometry_msgs/msg/Twist']
_TwistWithCovariance = _T['geometry_msgs/msg/TwistWithCovariance']
_Odometry = _T[ODOMETRY]
_PoseStamped = _T[POSE_STAMPED]
_JointState = _T[JOINT_STATE]
_TwistStamped = _T[TWIST_STAMPED]
_Vector3Stamped = _T[VECTOR3_STAMPED]
_Clock = _T[CLOCK]
_String = _T[STRING]


def robot_topic(robot_id: int, suffix: str) -> str:
    """Return the topic name ``/robot_<id>/<suffix>``."""
    return f'/robot_{int(robot_id)}/{suffix}'


def yaw_to_quaternion(theta: Any) -> tuple[Any, Any]:
    """Return ``(z, w)`` of the quaternion of a rotation by ``theta`` about z.

    Works element-wise on arrays; ``x`` and ``y`` of the quaternion are zero. Same
    function as :func:`formation_control.core.angles.yaw_to_quaternion`.
    """
    return angles.yaw_to_quaternion(theta)


def quaternion_to_yaw(x: Any, y: Any, z: Any, w: Any) -> Any:
    """Return the yaw (rotation about z, in ``(-pi, pi]``) of quaternion ``(x, y, z, w)``.

    Works element-wise on arrays. Note the message order ``x, y, z, w`` here;
    :func:`formation_control.core.angles.quaternion_to_yaw` (same formula, bit for bit)
    takes ``(z, w, x=0, y=0)``.
    """
    return angles.quaternion_to_yaw(z, w, x, y)


def _normalise_msgtype(msgtype: str) -> str:
    """Return ``pkg/msg/Name`` for ``pkg/Name`` or ``pkg/msg/Name``."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    return msgtype


class BagWriter:
    """Write a rosbag2 bag (version 9, MCAP or sqlite3) that is always closed readable.

    Use as a context manager, or call :meth:`open` and :meth:`close` explicitly (the live
    recorder). Leaving the ``with`` block by an exception still closes the bag properly
    (index and ``metadata.yaml`` written), so what was written before stays readable.
    Message definitions are stored with every topic, so any rosbag2/MCAP reader can decode.
    Writes are serialised by a lock, so executor threads may share one writer.
    """

    def __init__(self, path: str | Path, storage: str = 'mcap') -> None:
        """Prepare a bag at ``path`` (a directory that must not exist yet).

        ``storage`` is ``'mcap'`` (default) or ``'sqlite3'``.
        """
        if storage not in STORAGES:
            raise ValueError(
                f'unknown bag storage {storage!r}: expected one of {sorted(STORAGES)}')
        self.path = Path(path)
        self.storage = storage
        self._writer: Writer | None = None
        self._closed = False
        self._topics: dict[str, Connection] = {}
        self._lock = threading.Lock()
        self._count = 0

    @property
    def is_open(self) -> bool:
        """Whether the bag is open for writing."""
        return self._writer is not None

    @property
    def message_count(self) -> int:
        """Number of messages written so far."""
        return self._count

    @property
    def topics(self) -> dict[str, str]:
        """Topics added so far, name -> message type."""
        return {name: conn.msgtype for name, conn in self._topics.items()}

    def open(self) -> BagWriter:
        """Create the bag directory and open the storage; return ``self``."""
        if self._writer is not None:
            return self
        if self._closed:
            raise RuntimeError(f'bag {self.path} was already closed; a bag is written once')
        if self.path.exists():
            raise FileExistsError(f'bag path {self.path} exists already, not overwriting')
        writer = Writer(self.path, version=9, storage_plugin=STORAGES[self.storage])
        writer.open()
        self._writer = writer
        return self

    def close(self) -> None:
        """Close the bag (write index and metadata). Safe to call more than once."""
        with self._lock:
            writer, self._writer = self._writer, None
            if writer is None:
                return
            self._closed = True
            try:
                writer.close()
            except BaseException:
                try:
                    writer.abort()
                except Exception:  # already failing: keep the first error
                    pass
                raise

    def __enter__(self) -> BagWriter:
        """Open the bag."""
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        """Close the bag, also when leaving by an exception (which then propagates)."""
        self.close()
        return False

    def _require_open(self) -> Writer:
        if self._writer is None:
            state = 'closed' if self._closed else 'not open'
            raise RuntimeError(f'bag {self.path} is {state}')
        return self._writer

    def set_custom_data(self, key: str, value: str) -> None:
        """Store a ``key: value`` string pair in the bag's ``custom_data`` metadata."""
        self._require_open().set_custom_data(key, str(value))

    def add_topic(self, name: str, msgtype: str, qos_profiles: str = '') -> Connection:
        """Register topic ``name`` of type ``msgtype`` and return its handle.

        ``msgtype`` is a type of the ROS 2 Jazzy typestore, e.g. ``'nav_msgs/msg/Odometry'``.
        ``qos_profiles`` is the rosbag2 ``offered_qos_profiles`` YAML (a list of profile
        dicts); empty for none. Adding the same topic again with the same type returns the
        existing handle.
        """
        msgtype = _normalise_msgtype(msgtype)
        if msgtype not in TYPESTORE.types:
            raise ValueError(f'unknown message type {msgtype!r} for topic {name!r} '
                             '(not in the ROS 2 Jazzy typestore)')
        try:
            qos = parse_qos(qos_profiles) if qos_profiles else []
        except Exception as exc:  # rosbags raises several types here
            raise ValueError(f'invalid qos_profiles for topic {name!r}: {exc}') from None
        with self._lock:
            writer = self._require_open()
            existing = self._topics.get(name)
            if existing is not None:
                if existing.msgtype != msgtype:
                    raise ValueError(f'topic {name!r} was added with type {existing.msgtype!r},'
                                     f' not {msgtype!r}')
                return existing
            conn = writer.add_connection(name, msgtype, typestore=TYPESTORE,
                                         offered_qos_profiles=qos)
            self._topics[name] = conn
            return conn

    def _connection(self, topic: str | Connection) -> Connection:
        name = topic.topic if isinstance(topic, Connection) else topic
        conn = self._topics.get(name)
        if conn is None:
            raise ValueError(f'unknown topic {name!r}: call add_topic() before writing to it')
        return conn

    def write(self, topic: str | Connection, timestamp_ns: int, message: Any) -> None:
        """Serialise a typed ``rosbags`` message and write it at ``timestamp_ns``."""
        conn = self._connection(topic)
        data = TYPESTORE.serialize_cdr(message, conn.msgtype)
        self.write_raw(conn, timestamp_ns, data)

    def write_raw(self, topic: str | Connection, timestamp_ns: int,
                  cdr_bytes: bytes | memoryview) -> None:
        """Write an already CDR-serialised message (as rclpy delivers it) at ``timestamp_ns``."""
        conn = self._connection(topic)
        with self._lock:
            self._require_open().write(conn, int(timestamp_ns), cdr_bytes)
            self._count += 1


# ------------------------------------------------------------------------------------------
# RunArrays -> bag


def _plain(value: Any) -> Any:
    """Return ``value`` with numpy scalars/arrays and tuples turned into plain YAML types."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def scenario_to_yaml(scenario: dict) -> str:
    """Return the YAML text of a scenario dict as stored on ``/formation/scenario``."""
    return yaml.safe_dump(_plain(scenario), sort_keys=False)


def control_period_of(scenario: dict) -> float | None:
    """Return ``scenario['scenario']['control_period']`` as float, or None if absent."""
    try:
        value = scenario['scenario']['control_period']
    except (KeyError, TypeError):
        return None
    return None if value is None else float(value)


def _period_ns_of(run: RunArrays) -> int:
    period = control_period_of(run.scenario)
    if period is None:
        if run.steps < 2:
            raise ValueError('cannot determine the control period: scenario has no '
                             "['scenario']['control_period'] and the run has < 2 steps")
        period = float(run.t[1] - run.t[0])
    period_ns = round(period * _NS_PER_S)
    if period_ns <= 0:
        raise ValueError(f'control period must be positive, got {period!r} s')
    return period_ns


def _any_finite(arr: np.ndarray) -> list[list[bool]] | list[bool]:
    return np.isfinite(arr).any(axis=-1).tolist()


def _odometry(header: Any, child: str, row: Sequence[float], cov: np.ndarray) -> Any:
    x, y, theta, v, omega = row
    qz, qw = yaw_to_quaternion(theta)
    return _Odometry(
        header, child,
        _PoseWithCovariance(_Pose(_Point(x, y, 0.0), _Quaternion(0.0, 0.0, float(qz), float(qw))),
                            cov),
        _TwistWithCovariance(_Twist(_Vector3(v, 0.0, 0.0), _Vector3(0.0, 0.0, omega)), cov))


def write_run(path: str | Path, run: RunArrays, storage: str = 'mcap') -> Path:
    """Write every signal of ``run`` to a new bag at ``path``; return the bag path.

    One message per topic and step; a sample whose values are all NaN is not written.
    The scenario goes once (t = 0) to ``/formation/scenario`` as YAML; steps, robot ids and
    wall time also go to the bag's custom metadata so :func:`read_run` restores them exactly.
    """
    period_ns = _period_ns_of(run)
    ids = [int(i) for i in run.robot_ids]
    zeros36 = np.zeros(36)
    empty = np.zeros(0)
    wheel_names = list(WHEEL_NAMES)
    robot_childs = [f'robot_{i}' for i in ids]

    leader = run.leader.tolist()
    leader_ok = _any_finite(run.leader)
    per_robot = {field: (getattr(run, field).tolist(), _any_finite(getattr(run, field)))
                 for _, field in ROBOT_TOPICS.values()}

    with BagWriter(path, storage) as bag:
        bag.set_custom_data(CUSTOM_STEPS, str(run.steps))
        bag.set_custom_data(CUSTOM_ROBOT_IDS, ','.join(str(i) for i in ids))
        bag.set_custom_data(CUSTOM_WALL_S, repr(float(run.wall_s)))
        scen = bag.add_topic(SCENARIO_TOPIC, STRING, SCENARIO_QOS)
        clock = bag.add_topic(CLOCK_TOPIC, CLOCK)
        lead = bag.add_topic(LEADER_TOPIC, ODOMETRY)
        handles = {suffix: [bag.add_topic(robot_topic(i, suffix), msgtype) for i in ids]
                   for suffix, (msgtype, _) in ROBOT_TOPICS.items()}
        ser = TYPESTORE.serialize_cdr
        raw = bag.write_raw

        raw(scen, 0, ser(_String(scenario_to_yaml(run.scenario)), STRING))
        for k in range(run.steps):
            t_ns = k * period_ns
            stamp = _Time(t_ns // _NS_PER_S, t_ns % _NS_PER_S)
            header = _Header(stamp, FRAME_ID)
            raw(clock, t_ns, ser(_Clock(stamp), CLOCK))
            if leader_ok[k]:
                raw(lead, t_ns, ser(_odometry(header, LEADER_CHILD_FRAME, leader[k], zeros36),
                                    ODOMETRY))
            for n in range(len(ids)):
                vals, ok = per_robot['leader_estimate']
                if ok[k][n]:
                    msg = _odometry(header, LEADER_CHILD_FRAME, vals[k][n], zeros36)
                    raw(handles['leader_estimate'][n], t_ns, ser(msg, ODOMETRY))
                vals, ok = per_robot['pose']
                if ok[k][n]:
                    x, y, theta = vals[k][n]
                    qz, qw = yaw_to_quaternion(theta)
                    msg = _PoseStamped(header, _Pose(_Point(x, y, 0.0),
                                                     _Quaternion(0.0, 0.0, float(qz), float(qw))))
                    raw(handles['pose'][n], t_ns, ser(msg, POSE_STAMPED))
                vals, ok = per_robot['effort']
                if ok[k][n]:
                    msg = _JointState(header, wheel_names, empty, empty,
                                      np.array(vals[k][n], dtype=np.float64))
                    raw(handles['wheel_effort'][n], t_ns, ser(msg, JOINT_STATE))
                vals, ok = per_robot['cmd']
                if ok[k][n]:
                    v, omega = vals[k][n]
                    msg = _TwistStamped(header, _Twist(_Vector3(v, 0.0, 0.0),
                                                       _Vector3(0.0, 0.0, omega)))
                    raw(handles['cmd_vel'][n], t_ns, ser(msg, TWIST_STAMPED))
                vals, ok = per_robot['state_estimate']
                if ok[k][n]:
                    msg = _odometry(header, robot_childs[n], vals[k][n], zeros36)
                    raw(handles['state_estimate'][n], t_ns, ser(msg, ODOMETRY))
                vals, ok = per_robot['disturbance_estimate']
                if ok[k][n]:
                    msg = _Vector3Stamped(header, _Vector3(*vals[k][n], 0.0))
                    raw(handles['disturbance_estimate'][n], t_ns, ser(msg, VECTOR3_STAMPED))
                vals, ok = per_robot['truth']
                if ok[k][n]:
                    msg = _odometry(header, robot_childs[n], vals[k][n], zeros36)
                    raw(handles['ground_truth'][n], t_ns, ser(msg, ODOMETRY))
                vals, ok = per_robot['disturbance']
                if ok[k][n]:
                    msg = _Vector3Stamped(header, _Vector3(*vals[k][n], 0.0))
                    raw(handles['disturbance'][n], t_ns, ser(msg, VECTOR3_STAMPED))
    return Path(path)


# ------------------------------------------------------------------------------------------
# bag -> RunArrays


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def _decode_odometry(msg: Any) -> tuple[int, tuple[float, ...]]:
    p = msg.pose.pose
    q = p.orientation
    tw = msg.twist.twist
    return _stamp_ns(msg.header.stamp), (
        p.position.x, p.position.y, float(quaternion_to_yaw(q.x, q.y, q.z, q.w)),
        tw.linear.x, tw.angular.z)


def _decode_pose(msg: Any) -> tuple[int, tuple[float, ...]]:
    p = msg.pose
    q = p.orientation
    return _stamp_ns(msg.header.stamp), (
        p.position.x, p.position.y, float(quaternion_to_yaw(q.x, q.y, q.z, q.w)))


def _decode_joint_state(msg: Any) -> tuple[int, tuple[float, ...]]:
    effort = [float(e) for e in msg.effort]
    names = list(msg.name)
    if all(w in names for w in WHEEL_NAMES) and len(effort) == len(names):
        values = tuple(effort[names.index(w)] for w in WHEEL_NAMES)
    elif len(effort) == 2:
        values = (effort[0], effort[1])
    else:
        values = (math.nan, math.nan)
    return _stamp_ns(msg.header.stamp), values


def _decode_twist(msg: Any) -> tuple[int, tuple[float, ...]]:
    return _stamp_ns(msg.header.stamp), (msg.twist.linear.x, msg.twist.angular.z)


def _decode_vector3(msg: Any) -> tuple[int, tuple[float, ...]]:
    return _stamp_ns(msg.header.stamp), (msg.vector.x, msg.vector.y)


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
        match = _ROBOT_TOPIC_RE.match(conn.topic)
        if match is None or match.group(2) not in ROBOT_TOPICS:
            return None
        msgtype, key = ROBOT_TOPICS[match.group(2)]
        rid = int(match.group(1))
    if _normalise_msgtype(conn.msgtype) != msgtype:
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
                loaded = yaml.safe_load(deser(data, conn.msgtype).data)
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
                    clock_stamps.append(_stamp_ns(msg.clock))
                    continue
                stamp, values = _DECODERS[conn.msgtype](msg)
                stamps, vals = samples.setdefault(key, ([], []))
                stamps.append(stamp)
                vals.append(values)

    period = control_period_of(scenario)
    period_ns = round(period * _NS_PER_S) if period is not None else _period_from_clock(
        clock_stamps)
    if period_ns <= 0:
        raise ValueError(f'control period must be positive, got {period!r} s')
    half = period_ns // 2

    def steps_of(stamps: list[int]) -> np.ndarray:
        return (np.asarray(stamps, dtype=np.int64) + half) // period_ns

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
    run = RunArrays.empty(steps, ids, scenario=scenario, control_period=period_ns / _NS_PER_S)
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
        if rid is None:
            target[uniq] = rows
        elif rid in index:
            target[uniq, index[rid]] = rows
    return run
