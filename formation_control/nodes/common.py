"""What the nodes share: names, QoS, message conversion, parameters and the spin loop.

Conventions (DESIGN.md, topic table): standard messages only, ``frame_id`` ``'world'``,
every ``header.stamp`` is the sim time ``t_k = k * period_ns`` in integer nanoseconds, so
``k = round(stamp / period_ns)`` recovers the control step exactly. Headings travel as
yaw quaternions and are decoded with the same functions the in-process engine uses
(:mod:`formation_control.core.angles`), so a node sees bit for bit what the engine sees.
Messages are written and read as CDR bytes here (see "message conversion"), the nodes'
subscriptions are ``raw=True``; the per-step topics share one QoS (:func:`stream_qos`).
"""

from __future__ import annotations

import importlib
import json
import os
import signal
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from types import FrameType
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from formation_control import bag
from formation_control.core.angles import quaternion_to_yaw, yaw_to_quaternion
from formation_control.core.params import ConfigError, Scenario, load_scenario

# -- names --------------------------------------------------------------------------------

FRAME_ID = bag.FRAME_ID
LEADER_CHILD_FRAME = bag.LEADER_CHILD_FRAME
WHEEL_NAMES = list(bag.WHEEL_NAMES)
CLOCK_TOPIC = bag.CLOCK_TOPIC
LEADER_TOPIC = bag.LEADER_TOPIC
SCENARIO_TOPIC = bag.SCENARIO_TOPIC
robot_topic = bag.robot_topic

PLANT_NODE = 'plant'
LEADER_NODE = 'leader'
RECORDER_NODE = 'recorder'

MODES = ('lockstep', 'realtime')

#: Exit status of a node: finished or stopped cleanly, failed, refused its configuration,
#: the ROS graph never became complete (plant).
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONFIG = 2
EXIT_GRAPH_TIMEOUT = 3

#: Prefix of the plant's one-line JSON summary on stdout (the orchestrator parses it).
SUMMARY_PREFIX = 'FORMATION_PLANT_SUMMARY '

NS_PER_S = 1_000_000_000


FOLLOWER_NODE = 'follower'


def follower_namespace(robot_id: int) -> str:
    """Namespace of follower ``robot_id``'s node (the robot's namespace)."""
    return f'/robot_{int(robot_id)}'


def follower_fqn(robot_id: int) -> str:
    """Fully qualified node name of follower ``robot_id``: ``/robot_<id>/follower``."""
    return f'{follower_namespace(robot_id)}/{FOLLOWER_NODE}'


def fqn(node_name: str, namespace: str) -> str:
    """Fully qualified node name of a name and a namespace."""
    return f'{namespace.rstrip("/")}/{node_name}'


# -- QoS ----------------------------------------------------------------------------------

#: History depth of the per-step topics: enough for a reader a hundred steps behind.
STREAM_DEPTH = 100
#: History depth of the recorder's readers: it is not waited for, so it may lag more.
RECORDER_DEPTH = 2000


def stream_qos(depth: int = STREAM_DEPTH) -> QoSProfile:
    """QoS of every per-step topic: reliable, keep last ``depth``, transient local.

    Transient local because the plant starts on the graph (endpoints discovered), which
    does not prove that every writer has matched every reader yet: a reader that matches
    a moment late still gets the first samples from the writer's history.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: Reliability choices of the leader-estimate topics (``estimate_reliability``).
RELIABILITIES = ('reliable', 'best_effort')


def estimate_qos(reliability: str = 'reliable', depth: int = STREAM_DEPTH) -> QoSProfile:
    """QoS of the /robot_i/leader_estimate topics: :func:`stream_qos`, or best effort.

    Best effort (a user's choice for a lossy radio link) is volatile as well: a
    best-effort writer does not repair, so there is no history worth keeping.
    """
    if reliability == 'reliable':
        return stream_qos(depth)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def scenario_qos() -> QoSProfile:
    """QoS of /formation/scenario: latched (reliable, transient local, depth 1)."""
    return stream_qos(depth=1)


# -- time ---------------------------------------------------------------------------------


def period_ns_of(scn: Scenario) -> int:
    """Control period in integer nanoseconds."""
    return round(scn.scenario.control_period * NS_PER_S)


def step_of(t_ns: int, period_ns: int) -> int:
    """Return the control step k of a stamp ``t_k = k * period_ns`` [ns]."""
    return (t_ns + period_ns // 2) // period_ns


# -- message conversion: CDR ---------------------------------------------------------------
#
# The nodes publish and take serialised messages (rclpy ``publish(bytes)`` and ``raw=True``
# subscriptions): a typed rclpy message costs tens of microseconds to build and as much to
# convert on each side, most of a step's cost in Python. The messages are fixed-layout
# standard messages, so they are written from a template with ``struct`` and read at
# offsets found from their strings. Wire format: the XCDR1 that rmw_fastrtps uses (4-byte
# encapsulation header, then every primitive aligned to its size from the header's end).
# test/test_dds_messages.py checks both directions against rclpy's own serialisation.

_CDR_LE = b'\x00\x01\x00\x00'


class _CdrTemplate:
    """Builds the byte template of one message layout (values left zero)."""

    def __init__(self) -> None:
        self.buf = bytearray(_CDR_LE)

    def _align(self, size: int) -> None:
        self.buf += bytes(-(len(self.buf) - 4) % size)

    def u32(self, value: int) -> None:
        self._align(4)
        self.buf += struct.pack('<I', value)

    def string(self, text: str) -> None:
        data = text.encode() + b'\0'
        self.u32(len(data))
        self.buf += data

    def header(self, frame_id: str) -> None:
        self.u32(0)       # stamp.sec (int32, written per message)
        self.u32(0)       # stamp.nanosec
        self.string(frame_id)

    def doubles(self, count: int) -> int:
        """Reserve ``count`` float64; return their offset."""
        self._align(8)
        offset = len(self.buf)
        self.buf += bytes(8 * count)
        return offset


class _CdrReader:
    """Reads a serialised message: the header, strings, then doubles at their offsets."""

    __slots__ = ('data', 'pos', 'order')

    def __init__(self, data: bytes) -> None:
        self.data = data
        # encapsulation 0x0001: little endian, 0x0000: big endian (another host)
        self.order = '<' if data[1] == 1 else '>'
        self.pos = 4

    def _align(self, size: int) -> None:
        self.pos += -(self.pos - 4) % size

    def u32(self) -> int:
        self._align(4)
        (value,) = struct.unpack_from(self.order + 'I', self.data, self.pos)
        self.pos += 4
        return value

    def stamp_ns(self) -> int:
        sec, nanosec = struct.unpack_from(self.order + 'iI', self.data, self.pos)
        self.pos += 8
        return sec * NS_PER_S + nanosec

    def string(self) -> str:
        size = self.u32()
        text = self.data[self.pos:self.pos + size - 1].decode()
        self.pos += size
        return text

    def skip_string(self) -> None:
        size = self.u32()     # (not `self.pos += self.u32()`: u32 moves pos itself)
        self.pos += size

    def doubles(self, count: int) -> tuple[float, ...]:
        if count == 0:
            return ()      # an empty sequence has no alignment padding before it
        self._align(8)
        values = struct.unpack_from(f'{self.order}{count}d', self.data, self.pos)
        self.pos += 8 * count
        return values


#: What a malformed message raises while it is read (it is then dropped).
CDR_ERRORS = (struct.error, IndexError, UnicodeDecodeError, ValueError)

_STAMP = struct.Struct('<iI')
_D3 = struct.Struct('<3d')
_D6 = struct.Struct('<6d')
_D7 = struct.Struct('<7d')
_D2 = struct.Struct('<2d')
_D1 = struct.Struct('<d')


def _stamp_into(buf: bytearray, t_ns: int) -> None:
    _STAMP.pack_into(buf, 4, t_ns // NS_PER_S, t_ns % NS_PER_S)


class OdometryEncoder:
    """nav_msgs/Odometry [x, y, theta, v, omega] of one child frame (yaw as quaternion)."""

    def __init__(self, child_frame: str, frame_id: str = FRAME_ID) -> None:
        """Build the template for ``frame_id`` -> ``child_frame``."""
        t = _CdrTemplate()
        t.header(frame_id)
        t.string(child_frame)
        self._pose = t.doubles(7)          # position xyz, orientation xyzw
        self._covariance = t.doubles(36)   # pose covariance (zero; [0]: see encode)
        self._twist = t.doubles(6)         # linear xyz, angular xyz
        t.doubles(36)
        self._template = bytes(t.buf)

    def encode(self, t_ns: int, state: Sequence[float], info_age: float = 0.0) -> bytes:
        """Serialise the state at sim time ``t_ns``.

        ``info_age`` goes to ``pose.covariance[0]``: on a leader estimate, the sim seconds
        since it was last tied to the leader's state (:data:`INFO_AGE_INDEX`).
        """
        x, y, theta, v, omega = (float(s) for s in state)
        qz, qw = yaw_to_quaternion(theta)
        buf = bytearray(self._template)
        _stamp_into(buf, t_ns)
        _D7.pack_into(buf, self._pose, x, y, 0.0, 0.0, 0.0, float(qz), float(qw))
        if info_age:
            _D1.pack_into(buf, self._covariance, float(info_age))
        _D6.pack_into(buf, self._twist, v, 0.0, 0.0, 0.0, 0.0, omega)
        return bytes(buf)


def decode_odometry(data: bytes) -> tuple[int, np.ndarray]:
    """Stamp [ns] and [x, y, theta, v, omega] of a serialised nav_msgs/Odometry."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    r.skip_string()                        # frame_id
    r.skip_string()                        # child_frame_id
    x, y, _, qx, qy, qz, qw = r.doubles(7)
    r.pos += 8 * 36
    v, _, _, _, _, omega = r.doubles(6)
    return stamp, np.array([x, y, quaternion_to_yaw(qz, qw, qx, qy), v, omega])


#: Index in ``pose.covariance`` of a leader estimate that carries its information age: sim
#: seconds since the estimate was last tied to the leader's state (0 for a follower that
#: hears the leader; through a neighbour, that neighbour's age plus the message's age).
#: Zero where nothing is known (a bag written by the engine, another publisher).
INFO_AGE_INDEX = 0


def decode_odometry_frames(data: bytes) -> tuple[int, str, str, np.ndarray, float]:
    """Stamp [ns], frame_id, child_frame_id, [x, y, theta, v, omega] and information age."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    frame = r.string()
    child = r.string()
    x, y, _, qx, qy, qz, qw = r.doubles(7)
    info = r.doubles(36)[INFO_AGE_INDEX]
    v, _, _, _, _, omega = r.doubles(6)
    return stamp, frame, child, np.array([x, y, quaternion_to_yaw(qz, qw, qx, qy), v, omega]), info


class PoseEncoder:
    """geometry_msgs/PoseStamped of a planar pose given with its yaw quaternion."""

    def __init__(self, frame_id: str = FRAME_ID) -> None:
        """Build the template."""
        t = _CdrTemplate()
        t.header(frame_id)
        self._pose = t.doubles(7)
        self._template = bytes(t.buf)

    def encode(self, t_ns: int, x: float, y: float, qz: float, qw: float) -> bytes:
        """Serialise the pose at sim time ``t_ns``."""
        buf = bytearray(self._template)
        _stamp_into(buf, t_ns)
        _D7.pack_into(buf, self._pose, float(x), float(y), 0.0, 0.0, 0.0, float(qz), float(qw))
        return bytes(buf)


def decode_pose(data: bytes) -> tuple[int, np.ndarray]:
    """Stamp [ns] and [x, y, theta] of a serialised geometry_msgs/PoseStamped."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    r.skip_string()
    x, y, _, qx, qy, qz, qw = r.doubles(7)
    return stamp, np.array([x, y, quaternion_to_yaw(qz, qw, qx, qy)])


def decode_pose_frames(data: bytes) -> tuple[int, str, np.ndarray]:
    """Stamp [ns], frame_id and [x, y, theta] of a serialised geometry_msgs/PoseStamped."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    frame = r.string()
    x, y, _, qx, qy, qz, qw = r.doubles(7)
    return stamp, frame, np.array([x, y, quaternion_to_yaw(qz, qw, qx, qy)])


class WheelEffortEncoder:
    """sensor_msgs/JointState: names [left_wheel, right_wheel], effort [left, right]."""

    def __init__(self, frame_id: str = FRAME_ID) -> None:
        """Build the template."""
        t = _CdrTemplate()
        t.header(frame_id)
        t.u32(len(WHEEL_NAMES))
        for name in WHEEL_NAMES:
            t.string(name)
        t.u32(0)                           # position: empty
        t.u32(0)                           # velocity: empty
        t.u32(2)
        self._effort = t.doubles(2)
        self._template = bytes(t.buf)

    def encode(self, t_ns: int, effort: Sequence[float]) -> bytes:
        """Serialise the efforts at sim time ``t_ns``."""
        buf = bytearray(self._template)
        _stamp_into(buf, t_ns)
        _D2.pack_into(buf, self._effort, float(effort[0]), float(effort[1]))
        return bytes(buf)


def decode_wheel_effort(data: bytes) -> tuple[int, np.ndarray]:
    """Stamp [ns] and efforts [left, right] of a JointState, by joint name.

    NaN (then dropped) unless the names are the two wheels' or absent with two efforts.
    """
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    r.skip_string()
    names = [r.string() for _ in range(r.u32())]
    for _ in range(2):                     # position, velocity
        r.doubles(r.u32())
    effort = r.doubles(r.u32())
    if len(names) == len(effort) and all(w in names for w in WHEEL_NAMES):
        return stamp, np.array([effort[names.index(w)] for w in WHEEL_NAMES])
    if not names and len(effort) == 2:
        return stamp, np.array(effort)
    return stamp, np.full(2, np.nan)


class TwistEncoder:
    """geometry_msgs/TwistStamped of a command [v, omega]."""

    def __init__(self, frame_id: str = FRAME_ID) -> None:
        """Build the template."""
        t = _CdrTemplate()
        t.header(frame_id)
        self._twist = t.doubles(6)
        self._template = bytes(t.buf)

    def encode(self, t_ns: int, cmd: Sequence[float]) -> bytes:
        """Serialise the command at sim time ``t_ns``."""
        buf = bytearray(self._template)
        _stamp_into(buf, t_ns)
        _D6.pack_into(buf, self._twist, float(cmd[0]), 0.0, 0.0, 0.0, 0.0, float(cmd[1]))
        return bytes(buf)


def decode_twist(data: bytes) -> tuple[int, np.ndarray]:
    """Stamp [ns] and [v, omega] of a serialised geometry_msgs/TwistStamped."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    r.skip_string()
    v, _, _, _, _, omega = r.doubles(6)
    return stamp, np.array([v, omega])


class Vector3Encoder:
    """geometry_msgs/Vector3Stamped with x, y (z = 0)."""

    def __init__(self, frame_id: str = FRAME_ID) -> None:
        """Build the template."""
        t = _CdrTemplate()
        t.header(frame_id)
        self._vector = t.doubles(3)
        self._template = bytes(t.buf)

    def encode(self, t_ns: int, xy: Sequence[float]) -> bytes:
        """Serialise the vector at sim time ``t_ns``."""
        buf = bytearray(self._template)
        _stamp_into(buf, t_ns)
        _D3.pack_into(buf, self._vector, float(xy[0]), float(xy[1]), 0.0)
        return bytes(buf)


def decode_vector3(data: bytes) -> tuple[int, np.ndarray]:
    """Stamp [ns] and [x, y] of a serialised geometry_msgs/Vector3Stamped."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    r.skip_string()
    x, y, _ = r.doubles(3)
    return stamp, np.array([x, y])


def encode_clock(t_ns: int) -> bytes:
    """Serialise a rosgraph_msgs/Clock of sim time ``t_ns``."""
    return _CDR_LE + _STAMP.pack(t_ns // NS_PER_S, t_ns % NS_PER_S)


def decode_clock(data: bytes) -> int:
    """Sim time [ns] of a serialised rosgraph_msgs/Clock."""
    return _CdrReader(data).stamp_ns()


#: Message classes of the topic table, by rosbag2 type name.
MESSAGE_CLASSES: dict[str, type] = {
    bag.CLOCK: ClockMsg,
    bag.ODOMETRY: Odometry,
    bag.POSE_STAMPED: PoseStamped,
    bag.JOINT_STATE: JointState,
    bag.TWIST_STAMPED: TwistStamped,
    bag.VECTOR3_STAMPED: Vector3Stamped,
    bag.STRING: String,
}


def message_class(msgtype: str) -> type:
    """Return the Python class of a message type ``pkg/msg/Name`` (or ``pkg/Name``)."""
    if msgtype in MESSAGE_CLASSES:
        return MESSAGE_CLASSES[msgtype]
    parts = msgtype.split('/')
    package, name = parts[0], parts[-1]
    return getattr(importlib.import_module(f'{package}.msg'), name)


def run_topics(scn: Scenario) -> dict[str, str]:
    """Every topic of a run of ``scn`` -> its message type (the recorder's default set)."""
    topics = {SCENARIO_TOPIC: bag.STRING, CLOCK_TOPIC: bag.CLOCK, LEADER_TOPIC: bag.ODOMETRY}
    for robot_id in scn.robot_ids:
        for suffix, (msgtype, _) in bag.ROBOT_TOPICS.items():
            topics[robot_topic(robot_id, suffix)] = msgtype
    return topics


def all_finite(values: np.ndarray) -> bool:
    """Whether every value of a decoded message is finite (others are dropped)."""
    return bool(np.isfinite(values).all())


# -- input validation ---------------------------------------------------------------------

#: Largest magnitude accepted in a pose, state or estimate [m, m/s, rad/s]: a larger one is
#: finite but implausible, and would overflow the laws (dropped as ``out_of_range``).
MAX_ABS_VALUE = 1e6


def check_input(decoded: tuple[int, str, str, np.ndarray, float] | None, period_ns: int,
                child_frame: str | None, newest: int, reference: int, future_steps: int
                ) -> tuple[int, np.ndarray, float] | str:
    """Validate one decoded input message; return (step, values, info age) or a drop cause.

    ``decoded``: (stamp [ns], frame_id, child_frame_id, values, info age), None if the bytes
    could not be decoded. ``child_frame``: the child frame id the source must name (None:
    a message without one, a pose). ``newest``: the newest step accepted from this source
    (-1: none yet); ``reference``: the node's current step (its sim time); a step more than
    ``future_steps`` after it is refused. Causes: see ``health.DROP_CAUSES``.
    """
    if decoded is None:
        return 'malformed'
    t_ns, frame, child, values, info = decoded
    if not (np.isfinite(values).all() and np.isfinite(info)):
        return 'non_finite'
    if np.abs(values).max() > MAX_ABS_VALUE or not 0.0 <= info <= MAX_ABS_VALUE:
        return 'out_of_range'
    if frame != FRAME_ID or (child_frame is not None and child != child_frame):
        return 'unknown_robot_id'
    k = step_of(t_ns, period_ns)
    if k < 0 or k <= newest:
        return 'out_of_order'
    if k > reference + future_steps:
        return 'future_stamp'
    return k, values, float(info)


def decode_or_none(decode: Callable[[bytes], Any], data: bytes) -> Any:
    """Return ``decode(data)``, or None if the bytes are not a valid message."""
    try:
        return decode(data)
    except CDR_ERRORS:
        return None


def decode_pose_input(data: bytes) -> tuple[int, str, str, np.ndarray, float] | None:
    """Decode a PoseStamped into the shape :func:`check_input` takes (no child frame)."""
    decoded = decode_or_none(decode_pose_frames, data)
    if decoded is None:
        return None
    t_ns, frame, pose = decoded
    return t_ns, frame, '', pose, 0.0


def decode_odometry_input(data: bytes) -> tuple[int, str, str, np.ndarray, float] | None:
    """Decode an Odometry into the shape :func:`check_input` takes."""
    return decode_or_none(decode_odometry_frames, data)


# -- parameters ---------------------------------------------------------------------------


def to_float(name: str, value: Any) -> float:
    """Check a parameter is a number and return it as float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(name, f'expected a number, got {value!r}')
    if not np.isfinite(value):
        raise ConfigError(name, f'must be finite, got {value!r}')
    return float(value)


def to_int(name: str, value: Any) -> int:
    """Check a parameter is an integer and return it."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(name, f'expected an integer, got {value!r}')
    return int(value)


def to_bool(name: str, value: Any) -> bool:
    """Check a parameter is a boolean and return it."""
    if not isinstance(value, bool):
        raise ConfigError(name, f'expected true or false, got {value!r}')
    return value


def to_str(name: str, value: Any) -> str:
    """Check a parameter is a string and return it."""
    if not isinstance(value, str):
        raise ConfigError(name, f'expected a string, got {value!r}')
    return value


def to_int_list(name: str, value: Any) -> list[int]:
    """Check a parameter is a list of integers and return it."""
    if not isinstance(value, list | tuple) or any(
            isinstance(v, bool) or not isinstance(v, int) for v in value):
        raise ConfigError(name, f'expected a list of integers, got {value!r}')
    return [int(v) for v in value]


def to_str_list(name: str, value: Any) -> list[str]:
    """Check a parameter is a list of strings and return it."""
    if not isinstance(value, list | tuple) or any(not isinstance(v, str) for v in value):
        raise ConfigError(name, f'expected a list of strings, got {value!r}')
    return list(value)


_scenario_cache: dict[tuple[str, int], Scenario] = {}


def load_scenario_cached(path: str) -> Scenario:
    """Load and validate a scenario once per file version and process.

    With ``--single-process`` every node of a large team loads the same file, and its
    validation (eigenvalues of the graph) is O(N^3). A Scenario is immutable.
    """
    resolved = os.path.realpath(path)
    try:
        key = (resolved, os.stat(resolved).st_mtime_ns)
    except OSError:
        return load_scenario(path)      # raises the ConfigError naming the file
    if key not in _scenario_cache:
        _scenario_cache[key] = load_scenario(resolved)
    return _scenario_cache[key]


# -- the node base class ------------------------------------------------------------------


class FormationNode(Node):
    """Base of the package's nodes: typed parameters, an exit status, clean wind-down.

    ``exit_code`` stays None while the node runs; a node that finishes by itself (the
    plant at the end of the run) sets it, and the spin loop then stops. A node with
    ``drains_input`` (the recorder) takes what is still queued before it is closed.
    """

    drains_input = False

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        """Create the node (``kwargs`` go to ``rclpy.node.Node``)."""
        super().__init__(node_name, **kwargs)
        self.exit_code: int | None = None
        self._flush_publishers: list[Publisher] = []

    # parameters
    def parameter(self, name: str, default: Any, description: str, read_only: bool = False
                  ) -> Any:
        """Declare a parameter and return its value (type is checked by the caller).

        ``read_only``: it can be given at start (command line, params file) but not set
        while the node runs (the node would not act on a change).
        """
        # dynamic typing: `-p k1:=3` (an integer) for a double must not be a type error
        descriptor = ParameterDescriptor(description=description, dynamic_typing=True,
                                         read_only=read_only)
        return self.declare_parameter(name, default, descriptor).value

    def estimate_reliability(self, description: str) -> str:
        """Declare the read-only ``estimate_reliability`` parameter and return its value."""
        reliability = to_str('estimate_reliability', self.parameter(
            'estimate_reliability', 'reliable', description, read_only=True))
        if reliability not in RELIABILITIES:
            raise ConfigError('estimate_reliability', f'must be one of '
                              f'{list(RELIABILITIES)}, got {reliability!r}')
        return reliability

    def default_use_sim_time(self, enabled: bool) -> None:
        """Make ``enabled`` the default of ``use_sim_time`` unless it was given explicitly."""
        # rclpy declares use_sim_time itself (default false) before a subclass can; the
        # overrides from the command line, params file and constructor are kept here.
        overrides = getattr(self, '_parameter_overrides', {})
        if 'use_sim_time' not in overrides:
            self.set_parameters([Parameter('use_sim_time', value=enabled)])

    def scenario_parameter(self) -> Scenario:
        """Declare ``scenario`` (required path) and return the loaded, validated scenario."""
        path = to_str('scenario', self.parameter(
            'scenario', '', 'path of the scenario YAML file (required)', read_only=True))
        if not path:
            raise ConfigError('scenario', 'required parameter missing: the path of the '
                              'scenario YAML (--ros-args -p scenario:=FILE)')
        return load_scenario_cached(path)

    def mode_parameter(self) -> str:
        """Declare ``mode`` and return it: ``lockstep`` (default) or ``realtime``."""
        mode = to_str('mode', self.parameter('mode', 'lockstep', 'lockstep | realtime',
                                             read_only=True))
        if mode not in MODES:
            raise ConfigError('mode', f'must be one of {list(MODES)}, got {mode!r}')
        return mode

    # entities
    def stream_publisher(self, msg_type: type, topic: str, depth: int = STREAM_DEPTH,
                         qos: QoSProfile | None = None) -> Publisher:
        """Create a publisher with :func:`stream_qos` (or ``qos``), flushed at wind-down."""
        # no QoS event handlers (incompatible-QoS warnings): each is one more entity for
        # the executor, measured 15% of a step with the SingleThreadedExecutor; every
        # endpoint of a run has the same QoS anyway
        pub = self.create_publisher(msg_type, topic, qos or stream_qos(depth),
                                    event_callbacks=PublisherEventCallbacks(
                                        use_default_callbacks=False))
        self._flush_publishers.append(pub)
        return pub

    def stream_subscription(self, msg_type: type, topic: str, callback: Callable[[bytes], None],
                            depth: int = STREAM_DEPTH, qos: QoSProfile | None = None
                            ) -> Subscription:
        """Create a raw subscription (the callback gets CDR bytes) with :func:`stream_qos`."""
        return self.create_subscription(msg_type, topic, callback, qos or stream_qos(depth),
                                        raw=True,
                                        event_callbacks=SubscriptionEventCallbacks(
                                            use_default_callbacks=False))

    def steady_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        """Create a timer on the steady wall clock (not sim time)."""
        return self.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))

    # wind-down
    @property
    def pending_count(self) -> int:
        """A counter that still moves while a node drains its input (the recorder)."""
        return 0

    def flush(self, deadline: float) -> None:
        """Wait (until ``time.monotonic()`` reaches ``deadline``) until readers acked all."""
        if not self.context.ok():
            return
        for pub in self._flush_publishers:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            pub.wait_for_all_acked(Duration(nanoseconds=int(remaining * NS_PER_S)))

    def close(self) -> None:
        """Release what must be released before the process exits (e.g. close a bag)."""


# -- spinning -----------------------------------------------------------------------------

#: Environment variable choosing the executor of a node process: ``events`` (default) or
#: ``single_threaded``.
EXECUTOR_ENV = 'FORMATION_CONTROL_EXECUTOR'
EXECUTORS = ('events', 'single_threaded')


def make_executor(kind: str | None = None) -> Executor:
    """Return the executor ``kind`` (default: from ``$FORMATION_CONTROL_EXECUTOR``).

    ``events``: rclpy's EventsExecutor (C++ event queue), measured here 1.5x faster per
    step than the SingleThreadedExecutor, whose every wait walks all entities in Python.
    Only ever driven with ``spin_once(timeout_sec=...)``: its ``spin()`` busy-loops and
    does not see SIGINT.
    """
    kind = kind or os.environ.get(EXECUTOR_ENV) or 'events'
    if kind not in EXECUTORS:
        raise ConfigError(EXECUTOR_ENV, f'must be one of {list(EXECUTORS)}, got {kind!r}')
    return EventsExecutor() if kind == 'events' else SingleThreadedExecutor()



class StopRequest:
    """SIGINT/SIGTERM set a flag that the spin loop polls; a second signal interrupts.

    rclpy's own handlers shut the context down at once, after which nothing can be
    flushed or drained; so the nodes run with ``SignalHandlerOptions.NO`` and this.
    """

    def __init__(self) -> None:
        """Create an unset request."""
        self._event = threading.Event()
        self.signal_name: str | None = None

    def install(self) -> StopRequest:
        """Install the handlers for SIGINT and SIGTERM (main thread only); return self."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self._event.is_set():
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name
        self._event.set()

    def set(self) -> None:  # noqa: A003 (mirrors threading.Event)
        """Request a stop."""
        self._event.set()

    def is_set(self) -> bool:
        """Whether a stop was requested."""
        return self._event.is_set()


def spin_until_done(executor: Executor, nodes: Sequence[FormationNode],
                    stop: StopRequest, timeout_sec: float = 0.1) -> None:
    """Spin until a stop is requested or a node finished by itself.

    ``spin_once`` with a timeout, not ``spin``: the loop must notice the stop flag.
    """
    while not stop.is_set() and all(n.exit_code is None for n in nodes):
        executor.spin_once(timeout_sec=timeout_sec)


def wind_down(executor: Executor, nodes: Iterable[FormationNode],
              flush_timeout: float = 2.0, drain_timeout: float = 5.0) -> None:
    """Flush every node's publishers, let draining nodes take what is queued, close all."""
    nodes = list(nodes)
    if rclpy.ok(context=executor.context):
        deadline = time.monotonic() + flush_timeout
        for node in nodes:
            node.flush(deadline)
        if any(n.drains_input for n in nodes):
            end = time.monotonic() + drain_timeout
            while time.monotonic() < end:
                before = sum(n.pending_count for n in nodes)
                executor.spin_once(timeout_sec=0.05)
                if sum(n.pending_count for n in nodes) == before:
                    break
    for node in nodes:
        node.close()


def run_node(factory: Callable[[], FormationNode], args: list[str] | None,
             logger_name: str) -> int:
    """Jazzy-style main of one node: init, build, spin, wind down, shut down.

    Return the exit status: the node's own (plant), 0 after a stop by signal,
    ``EXIT_CONFIG`` for a bad configuration (logged, naming the key; nothing spins).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest().install()
    node: FormationNode | None = None
    executor: Executor | None = None
    try:
        executor = make_executor()
        node = factory()
        executor.add_node(node)
        spin_until_done(executor, [node], stop)
        wind_down(executor, [node])
        return node.exit_code if node.exit_code is not None else EXIT_OK
    except ConfigError as exc:
        get_logger(logger_name).error(f'bad configuration: {exc}')
        if node is None:
            report_config_error(logger_name, str(exc))
        return EXIT_CONFIG
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_OK
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=0)
        rclpy.try_shutdown()


def report_config_error(node_name: str, message: str) -> None:
    """Publish an ERROR on /diagnostics for a node that refused its configuration.

    A stand-in node of the same name (and namespace, from the command line's remapping)
    publishes it; see ``health.publish_config_error``. Best effort: a failure here must not
    hide the configuration error itself.
    """
    from formation_control.nodes import health

    try:
        node = rclpy.create_node(node_name)
    except Exception:  # noqa: BLE001 (reporting only)
        return
    try:
        hardware = node.get_namespace().strip('/') or node_name
        health.publish_config_error(node, hardware, message)
    except Exception:  # noqa: BLE001
        pass
    finally:
        node.destroy_node()


def print_summary(summary: dict) -> None:
    """Print the plant's summary as one JSON line on stdout."""
    sys.stdout.write(SUMMARY_PREFIX + json.dumps(summary, sort_keys=True) + '\n')
    sys.stdout.flush()


def parse_summary(text: str) -> dict | None:
    """Return the last plant summary found in ``text`` (a plant's stdout), or None."""
    found = None
    for line in text.splitlines():
        if line.startswith(SUMMARY_PREFIX):
            try:
                found = json.loads(line[len(SUMMARY_PREFIX):])
            except json.JSONDecodeError:
                continue
    return found
