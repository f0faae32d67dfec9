"""The nodes' messages as CDR bytes: fixed-layout encoders and offset-based decoders.

The nodes publish and take serialised messages (rclpy ``publish(bytes)`` and ``raw=True``
subscriptions): a typed rclpy message costs tens of microseconds to build and as much to
convert on each side, most of a step's cost in Python (``bench/bench_codec.py`` measures
both). The messages are fixed-layout standard messages, so they are written from a
template with ``struct`` and read at offsets found from their strings. Wire format: the
XCDR1 that rmw_fastrtps uses (4-byte encapsulation header, then every primitive aligned to
its size from the header's end); big-endian messages (another host) are read too.
test/test_dds_messages.py checks both directions against rclpy's own serialisation, and
that the bytes equal rosbags' serialisation (the bags hold these bytes).

Headings travel as yaw quaternions and are decoded with the functions the in-process
engine uses (:mod:`formation_control.core.angles`), so a node sees bit for bit what the
engine sees. Importable without rclpy (``struct`` and numpy only).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import TypeVar

import numpy as np

from formation_control.core.angles import quaternion_to_yaw, yaw_to_quaternion
from formation_control.core.inputs import Incoming
from formation_control.ros.names import FRAME_ID, NS_PER_S, WHEEL_NAMES, step_of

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


_STAMP = struct.Struct('<iI')
_D3 = struct.Struct('<3d')
_D6 = struct.Struct('<6d')
_D7 = struct.Struct('<7d')
_D2 = struct.Struct('<2d')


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
        t.doubles(36)                      # pose covariance: zero (unknown)
        self._twist = t.doubles(6)         # linear xyz, angular xyz
        t.doubles(36)
        self._template = bytes(t.buf)

    def encode(self, t_ns: int, state: Sequence[float]) -> bytes:
        """Serialise the state at sim time ``t_ns`` (covariances zero)."""
        x, y, theta, v, omega = (float(s) for s in state)
        qz, qw = yaw_to_quaternion(theta)
        buf = bytearray(self._template)
        _stamp_into(buf, t_ns)
        _D7.pack_into(buf, self._pose, x, y, 0.0, 0.0, 0.0, float(qz), float(qw))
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


def decode_odometry_frames(data: bytes) -> tuple[int, str, str, np.ndarray]:
    """Stamp [ns], frame_id, child_frame_id and [x, y, theta, v, omega]."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    frame = r.string()
    child = r.string()
    x, y, _, qx, qy, qz, qw = r.doubles(7)
    r.pos += 8 * 36
    v, _, _, _, _, omega = r.doubles(6)
    return stamp, frame, child, np.array([x, y, quaternion_to_yaw(qz, qw, qx, qy), v, omega])


def decode_stamp(data: bytes) -> int:
    """Header stamp [ns] of a serialised stamped message (its first field)."""
    return _CdrReader(data).stamp_ns()


#: ``source`` of a leader estimate's age (sensor_msgs/TimeReference): ``time_ref`` is a
#: time of the leader's clock, the sim time of the leader state the estimate was last tied
#: to (directly or through neighbours).
AGE_SOURCE = 'leader'


class AgeEncoder:
    """sensor_msgs/TimeReference of a leader estimate: its information age.

    ``header.stamp`` is the estimate's stamp ``t_k``, ``time_ref`` = ``t_k`` - age: the sim
    time of the leader state the estimate was last tied to; ``source`` :data:`AGE_SOURCE`.
    The age travels in whole nanoseconds (:func:`~formation_control.core.inbox.
    information_age` rounds it so), so the receiver gets back the sender's float exactly.
    """

    def __init__(self, frame_id: str = FRAME_ID) -> None:
        """Build the template."""
        t = _CdrTemplate()
        t.header(frame_id)
        t._align(4)
        self._time_ref = len(t.buf)       # time_ref.sec, .nanosec (written per message)
        t.u32(0)
        t.u32(0)
        t.string(AGE_SOURCE)
        self._template = bytes(t.buf)

    def encode(self, t_ns: int, info_age: float) -> bytes:
        """Serialise the age [s] of the estimate stamped ``t_ns``."""
        buf = bytearray(self._template)
        _stamp_into(buf, t_ns)
        ref = t_ns - round(float(info_age) * NS_PER_S)
        _STAMP.pack_into(buf, self._time_ref, ref // NS_PER_S, ref % NS_PER_S)
        return bytes(buf)


def decode_age(data: bytes) -> tuple[int, float]:
    """Stamp [ns] and information age [s] of a serialised TimeReference (ValueError if < 0)."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    r.skip_string()                        # frame_id
    r._align(4)
    ref = r.stamp_ns()
    r.string()                             # source (decoded: a broken string is refused)
    if ref > stamp:
        raise ValueError('time_ref after the stamp')
    return stamp, (stamp - ref) / NS_PER_S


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


def _read_efforts(r: _CdrReader) -> np.ndarray:
    names = [r.string() for _ in range(r.u32())]
    for _ in range(2):                     # position, velocity
        r.doubles(r.u32())
    effort = r.doubles(r.u32())
    if len(names) == len(effort) and all(w in names for w in WHEEL_NAMES):
        return np.array([effort[names.index(w)] for w in WHEEL_NAMES])
    if not names and len(effort) == 2:
        return np.array(effort)
    return np.full(2, np.nan)


def decode_wheel_effort(data: bytes) -> tuple[int, np.ndarray]:
    """Stamp [ns] and efforts [left, right] of a JointState, by joint name.

    NaN (then dropped) unless the names are the two wheels' or absent with two efforts.
    """
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    r.skip_string()
    return stamp, _read_efforts(r)


def decode_wheel_effort_frames(data: bytes) -> tuple[int, str, np.ndarray]:
    """Stamp [ns], frame_id and efforts [left, right] of a JointState (as above)."""
    r = _CdrReader(data)
    stamp = r.stamp_ns()
    frame = r.string()
    return stamp, frame, _read_efforts(r)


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


# -- decoding for the input validator -----------------------------------------------------

#: What a malformed message raises while it is read (it is then dropped).
CDR_ERRORS = (struct.error, IndexError, UnicodeDecodeError, ValueError)

_T = TypeVar('_T')


def decode_or_none(decode: Callable[[bytes], _T], data: bytes) -> _T | None:
    """Return ``decode(data)``, or None if the bytes are not a valid message."""
    try:
        return decode(data)
    except CDR_ERRORS:
        return None


def decode_pose_input(data: bytes, period: int) -> Incoming | None:
    """Decode a PoseStamped for :func:`~formation_control.core.inputs.check_input`.

    ``period``: the control period [ns] that turns the stamp into a step. None if the
    bytes are not a PoseStamped.
    """
    decoded = decode_or_none(decode_pose_frames, data)
    if decoded is None:
        return None
    t_ns, frame, pose = decoded
    return Incoming(step_of(t_ns, period), frame, '', pose, 0.0)


def decode_odometry_input(data: bytes, period: int) -> Incoming | None:
    """Decode an Odometry for the input validator (information age 0: see AgeEncoder)."""
    decoded = decode_or_none(decode_odometry_frames, data)
    if decoded is None:
        return None
    t_ns, frame, child, state = decoded
    return Incoming(step_of(t_ns, period), frame, child, state)


def decode_wheel_effort_input(data: bytes, period: int) -> Incoming | None:
    """Decode a JointState's wheel efforts for the input validator."""
    decoded = decode_or_none(decode_wheel_effort_frames, data)
    if decoded is None:
        return None
    t_ns, frame, effort = decoded
    return Incoming(step_of(t_ns, period), frame, '', effort, 0.0)
