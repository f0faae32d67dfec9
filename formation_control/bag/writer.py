"""Writing rosbag2 bags (``rosbags``): the always-closing writer, and a run to a bag.

:class:`BagWriter` is the thin wrapper around the ``rosbags`` writer that every bag of the
package goes through (``simulate``, the recorders). :func:`write_run` writes a
:class:`~formation_control.core.recording.RunArrays` with the messages of the topic table,
serialised by :mod:`formation_control.ros.codec`: the bytes the nodes publish (the same as
rosbags' serialisation, test/test_dds_messages.py), with the information age of each
leader estimate where the follower nodes put it. Importable without rclpy.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import yaml
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from formation_control.core.angles import yaw_to_quaternion
from formation_control.core.recording import RunArrays
from formation_control.ros import codec
from formation_control.ros.names import (
    CLOCK,
    CLOCK_TOPIC,
    LEADER_CHILD_FRAME,
    LEADER_TOPIC,
    ODOMETRY,
    ROBOT_TOPIC_TYPES,
    SCENARIO_TOPIC,
    STORAGES,
    STRING,
    body_frame,
    period_ns,
    robot_frame,
    robot_topic,
)

#: The typestore every message of this package is (de)serialised with.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
assert set(_PLUGINS) == set(STORAGES)

#: Per-robot topic suffix -> (message type, RunArrays field).
ROBOT_TOPICS: dict[str, tuple[str, str]] = {
    suffix: (msgtype, field) for (suffix, msgtype), field in zip(
        ROBOT_TOPIC_TYPES.items(), ('leader_estimate', 'info_age', 'pose', 'effort', 'cmd',
                                    'state_estimate', 'disturbance_estimate', 'truth',
                                    'disturbance'), strict=True)}

#: Keys of the bag's custom metadata written by :func:`write_run` (absent in live bags).
CUSTOM_STEPS = 'formation_control.steps'
CUSTOM_ROBOT_IDS = 'formation_control.robot_ids'
CUSTOM_WALL_S = 'formation_control.wall_s'

_ZERO = QosTime(0, 0)
#: Offered QoS of the scenario topic: reliable, transient local (latched), depth 1, so that
#: ``ros2 bag play`` republishes it like the live system does.
SCENARIO_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE,
                   QosDurability.TRANSIENT_LOCAL, _ZERO, _ZERO, QosLiveliness.AUTOMATIC, _ZERO,
                   False)


#: A recorder's data reaches the disk every FLUSH_BYTES of messages or FLUSH_PERIOD_S wall
#: seconds (an MCAP chunk closed and flushed, a sqlite3 commit; with the next message), so
#: that a recorder killed -9 leaves at most about that much unwritten.
FLUSH_BYTES = 64 * 1024
FLUSH_PERIOD_S = 0.5


class BagWriteError(OSError):
    """Writing the bag failed (a full disk): the message says where and what is safe."""


def normalise_msgtype(msgtype: str) -> str:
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
                f'unknown bag storage {storage!r}: expected one of {list(STORAGES)}')
        self.path = Path(path)
        self.storage = storage
        self._writer: Writer | None = None
        self._closed = False
        self._topics: dict[str, Connection] = {}
        self._lock = threading.Lock()
        self._count = 0
        self._safe = 0                   # messages on disk (complete chunks, committed)
        self._flushed_at = time.monotonic()
        self.failure: str | None = None  # why writing stopped (a full disk), None if it did not

    @property
    def is_open(self) -> bool:
        """Whether the bag is open for writing."""
        return self._writer is not None

    @property
    def message_count(self) -> int:
        """Number of messages written so far."""
        return self._count

    @property
    def safe_count(self) -> int:
        """Messages already on disk (complete MCAP chunks, committed sqlite3 rows)."""
        return self._safe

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
        writer = Writer(self.path, version=9, storage_plugin=_PLUGINS[self.storage])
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
                self._safe = self._count
            except OSError as exc:       # the disk is full: what is on it stays readable
                failed_before = self.failure is not None
                self.failure = self.failure or self._failure_text(exc)
                with contextlib.suppress(Exception):
                    writer.abort()
                if not failed_before:
                    raise BagWriteError(self.failure) from None
            except BaseException:
                try:
                    writer.abort()
                except Exception:  # already failing: keep the first error
                    pass
                raise

    def _failure_text(self, exc: OSError) -> str:
        return (f'cannot write the bag {self.path}: {exc.strerror or exc}; '
                f'{self._safe} messages are safe in it')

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

    def add_topic(self, name: str, msgtype: str, qos: Sequence[Qos] = ()) -> Connection:
        """Register topic ``name`` of type ``msgtype`` and return its handle.

        ``msgtype`` is a type of the typestore (:data:`TYPESTORE`), e.g.
        ``'nav_msgs/msg/Odometry'``; ``qos`` the QoS profiles its publishers offered
        (stored as rosbag2's ``offered_qos_profiles``). Adding the same topic again with
        the same type returns the existing handle.
        """
        msgtype = normalise_msgtype(msgtype)
        if msgtype not in TYPESTORE.types:
            raise ValueError(f'unknown message type {msgtype!r} for topic {name!r} '
                             '(not in the ROS 2 Jazzy typestore)')
        if not all(isinstance(q, Qos) for q in qos):
            raise ValueError(f'invalid qos for topic {name!r}: expected rosbags Qos values, '
                             f'got {list(qos)!r}')
        with self._lock:
            writer = self._require_open()
            existing = self._topics.get(name)
            if existing is not None:
                if existing.msgtype != msgtype:
                    raise ValueError(f'topic {name!r} was added with type {existing.msgtype!r},'
                                     f' not {msgtype!r}')
                return existing
            conn = writer.add_connection(name, msgtype, typestore=TYPESTORE,
                                         offered_qos_profiles=list(qos))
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
            if self.failure is not None:
                raise BagWriteError(self.failure)
            writer = self._require_open()
            try:
                self._flush_if_due(writer, int(timestamp_ns))
                writer.write(conn, int(timestamp_ns), cdr_bytes)
                self._count += 1
            except OSError as exc:        # a full disk, a file-size limit
                self.failure = self._failure_text(exc)
                raise BagWriteError(self.failure) from None

    def _flush_if_due(self, writer: Writer, timestamp_ns: int) -> None:
        """Put what was written on disk every FLUSH_BYTES or FLUSH_PERIOD_S (kill -9 safe).

        An MCAP chunk is closed only before a message newer than all of it: readers order
        messages of equal time by their offset in the chunk, so a tie split over two chunks
        would come back in the wrong order.
        """
        storage = writer.storage
        now = time.monotonic()
        if self.storage == 'mcap':
            chunk = storage.chunk  # type: ignore[union-attr]
            pending = chunk.bio.tell()
            due = pending >= FLUSH_BYTES or now - self._flushed_at >= FLUSH_PERIOD_S
            if pending and due and timestamp_ns > chunk.message_end_time:
                storage.close_chunk()  # type: ignore[union-attr]
                storage.bio.flush()  # type: ignore[union-attr]
            else:
                return
        elif now - self._flushed_at >= FLUSH_PERIOD_S:
            storage.conn.commit()  # type: ignore[union-attr]
        else:
            return
        self._safe, self._flushed_at = self._count, now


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
    result = period_ns(period)
    if result <= 0:
        raise ValueError(f'control period must be positive, got {period!r} s')
    return result


def _any_finite(arr: np.ndarray) -> list:
    return np.isfinite(arr).any(axis=-1).tolist()


def write_run(path: str | Path, run: RunArrays, storage: str = 'mcap') -> Path:
    """Write every signal of ``run`` to a new bag at ``path``; return the bag path.

    One message per topic and step; a sample whose values are all NaN is not written.
    The scenario goes once (t = 0) to ``/formation/scenario`` as YAML; steps, robot ids and
    wall time also go to the bag's custom metadata so :func:`read_run` restores them exactly.
    """
    period = _period_ns_of(run)
    ids = [int(i) for i in run.robot_ids]
    leader = run.leader.tolist()
    leader_ok = _any_finite(run.leader)
    per_robot = {field: (getattr(run, field).tolist(), _any_finite(getattr(run, field)))
                 for _, field in ROBOT_TOPICS.values()}
    info_age = np.where(np.isfinite(run.info_age), run.info_age, 0.0).tolist()
    leader_codec = codec.OdometryEncoder(LEADER_CHILD_FRAME)
    robot_codecs = [codec.OdometryEncoder(robot_frame(i)) for i in ids]
    pose_codec = codec.PoseEncoder()
    age_codec = codec.AgeEncoder()
    effort_codec = codec.WheelEffortEncoder()
    twist_codecs = [codec.TwistEncoder(body_frame(i)) for i in ids]
    vector_codec = codec.Vector3Encoder()

    with BagWriter(path, storage) as bag:
        bag.set_custom_data(CUSTOM_STEPS, str(run.steps))
        bag.set_custom_data(CUSTOM_ROBOT_IDS, ','.join(str(i) for i in ids))
        bag.set_custom_data(CUSTOM_WALL_S, repr(float(run.wall_s)))
        scen = bag.add_topic(SCENARIO_TOPIC, STRING, [SCENARIO_QOS])
        clock = bag.add_topic(CLOCK_TOPIC, CLOCK)
        lead = bag.add_topic(LEADER_TOPIC, ODOMETRY)
        handles = {suffix: [bag.add_topic(robot_topic(i, suffix), msgtype) for i in ids]
                   for suffix, (msgtype, _) in ROBOT_TOPICS.items()}
        raw = bag.write_raw
        string = TYPESTORE.types[STRING](scenario_to_yaml(run.scenario))
        raw(scen, 0, TYPESTORE.serialize_cdr(string, STRING))
        # (message of one step and robot: topic suffix, RunArrays field, encode(t_ns, values))
        messages = (
            ('leader_estimate', 'leader_estimate',
             lambda t_ns, v, k, n: leader_codec.encode(t_ns, v)),
            # its age goes with every estimate (0 where the run has none), as a node sends it
            ('leader_estimate_age', 'leader_estimate',
             lambda t_ns, v, k, n: age_codec.encode(t_ns, info_age[k][n])),
            ('pose', 'pose',
             lambda t_ns, v, k, n: pose_codec.encode(t_ns, v[0], v[1],
                                                     *yaw_to_quaternion(v[2]))),
            ('wheel_effort', 'effort', lambda t_ns, v, k, n: effort_codec.encode(t_ns, v)),
            ('cmd_vel', 'cmd', lambda t_ns, v, k, n: twist_codecs[n].encode(t_ns, v)),
            ('state_estimate', 'state_estimate',
             lambda t_ns, v, k, n: robot_codecs[n].encode(t_ns, v)),
            ('disturbance_estimate', 'disturbance_estimate',
             lambda t_ns, v, k, n: vector_codec.encode(t_ns, v)),
            ('ground_truth', 'truth', lambda t_ns, v, k, n: robot_codecs[n].encode(t_ns, v)),
            ('disturbance', 'disturbance', lambda t_ns, v, k, n: vector_codec.encode(t_ns, v)),
        )
        for k in range(run.steps):
            t_ns = k * period
            raw(clock, t_ns, codec.encode_clock(t_ns))
            if leader_ok[k]:
                raw(lead, t_ns, leader_codec.encode(t_ns, leader[k]))
            for n in range(len(ids)):
                for suffix, field, encode in messages:
                    values, ok = per_robot[field]
                    if ok[k][n]:
                        raw(handles[suffix][n], t_ns, encode(t_ns, values[k][n], k, n))
    return Path(path)
