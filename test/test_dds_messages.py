"""The nodes' CDR message codec against rclpy's and rosbags' (de)serialisation (no DDS)."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message as deserialize
from rclpy.serialization import serialize_message as serialize
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from formation_control.core.angles import roundtrip_yaw, yaw_to_quaternion
from formation_control.ros import codec
from formation_control.ros.names import NS_PER_S, step_of

T_NS = 1_234_567_890_123     # 1234 s + 567890123 ns


def _stamp_ns(msg: object) -> int:
    stamp = msg.header.stamp
    return stamp.sec * NS_PER_S + stamp.nanosec


@pytest.mark.parametrize('child', ['leader', 'robot_1', 'robot_12', 'r', ''])
def test_odometry_roundtrip_through_rclpy(child: str) -> None:
    state = np.array([1.25, -3.5, 2.9, 0.75, -0.125])
    data = codec.OdometryEncoder(child).encode(T_NS, state)
    msg = deserialize(data, Odometry)
    assert (_stamp_ns(msg), msg.header.frame_id, msg.child_frame_id) == (T_NS, 'world', child)
    p, tw = msg.pose.pose, msg.twist.twist
    assert (p.position.x, p.position.y, tw.linear.x, tw.angular.z) == (1.25, -3.5, 0.75, -0.125)
    assert not np.any(msg.pose.covariance) and not np.any(msg.twist.covariance)
    stamp, decoded = codec.decode_odometry(serialize(msg))
    assert stamp == T_NS
    expected = state.copy()
    expected[2] = roundtrip_yaw(state[2])       # exactly what the engine feeds its laws
    assert decoded.tolist() == expected.tolist()


def test_pose_roundtrip_through_rclpy() -> None:
    qz, qw = np.sin(0.3), np.cos(0.3)
    data = codec.PoseEncoder().encode(T_NS, 2.0, -1.0, qz, qw)
    msg = deserialize(data, PoseStamped)
    assert (msg.pose.position.x, msg.pose.position.y) == (2.0, -1.0)
    assert (msg.pose.orientation.z, msg.pose.orientation.w) == (qz, qw)
    stamp, pose = codec.decode_pose(serialize(msg))
    assert stamp == T_NS and pose.tolist() == [2.0, -1.0, roundtrip_yaw(0.6)]


def test_wheel_effort_roundtrip_and_names() -> None:
    data = codec.WheelEffortEncoder().encode(T_NS, [1.5, -2.5])
    msg = deserialize(data, JointState)
    assert list(msg.name) == ['left_wheel', 'right_wheel'] and list(msg.effort) == [1.5, -2.5]
    assert codec.decode_wheel_effort(serialize(msg))[1].tolist() == [1.5, -2.5]
    other = JointState(name=['right_wheel', 'left_wheel', 'caster'], position=[1.0, 2.0, 3.0],
                       velocity=[4.0], effort=[1.0, 2.0, 3.0])
    assert codec.decode_wheel_effort(serialize(other))[1].tolist() == [2.0, 1.0]
    unnamed = JointState(effort=[3.0, 4.0])
    assert codec.decode_wheel_effort(serialize(unnamed))[1].tolist() == [3.0, 4.0]
    wrong = JointState(name=['a', 'b'], effort=[3.0, 4.0])
    assert np.isnan(codec.decode_wheel_effort(serialize(wrong))[1]).all()


def test_twist_vector_clock_roundtrip() -> None:
    msg = deserialize(codec.TwistEncoder().encode(T_NS, [0.5, -0.25]), TwistStamped)
    assert (msg.twist.linear.x, msg.twist.angular.z) == (0.5, -0.25)
    assert codec.decode_twist(serialize(msg))[1].tolist() == [0.5, -0.25]
    msg = deserialize(codec.Vector3Encoder().encode(T_NS, [0.5, -0.25]), Vector3Stamped)
    assert (msg.vector.x, msg.vector.y, msg.vector.z) == (0.5, -0.25, 0.0)
    assert codec.decode_vector3(serialize(msg)) == (T_NS, pytest.approx([0.5, -0.25]))
    msg = deserialize(codec.encode_clock(T_NS), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (1234, 567890123)
    assert codec.decode_clock(serialize(msg)) == T_NS


def test_other_frame_ids_and_big_endian_are_read() -> None:
    msg = Odometry()
    msg.header.frame_id = 'map_with_a_longer_name'
    msg.child_frame_id = 'base_link'
    msg.pose.pose.position.x = 4.0
    msg.twist.twist.angular.z = 0.5
    msg.pose.pose.orientation.w = 1.0
    assert codec.decode_odometry(serialize(msg))[1].tolist() == [4.0, 0.0, 0.0, 0.0, 0.5]
    big = bytearray(b'\x00\x00\x00\x00') + (12).to_bytes(4, 'big') + (5).to_bytes(4, 'big')
    assert codec.decode_clock(bytes(big)) == 12 * NS_PER_S + 5


def test_malformed_message_raises_a_cdr_error() -> None:
    data = codec.OdometryEncoder('leader').encode(T_NS, [0.0] * 5)
    with pytest.raises(codec.CDR_ERRORS):
        codec.decode_odometry(data[:40])


def test_step_of_stamp() -> None:
    period_ns = 10_000_000
    assert [step_of(k * period_ns, period_ns) for k in (0, 1, 2999)] == [0, 1, 2999]
    assert step_of(3 * period_ns - 1, period_ns) == 3


def test_codec_bytes_are_rosbags_serialisation() -> None:
    """A bag written from the codec holds what rosbags would serialise, byte for byte."""
    from formation_control.bag import TYPESTORE

    types = TYPESTORE.types
    stamp = types['builtin_interfaces/msg/Time'](*divmod(T_NS, NS_PER_S))
    header = types['std_msgs/msg/Header'](stamp, 'world')
    vector, point = types['geometry_msgs/msg/Vector3'], types['geometry_msgs/msg/Point']
    quaternion, pose_t = types['geometry_msgs/msg/Quaternion'], types['geometry_msgs/msg/Pose']
    twist_t = types['geometry_msgs/msg/Twist']
    state = [1.25, -3.5, 2.9, 0.75, -0.125]
    qz, qw = (float(q) for q in yaw_to_quaternion(state[2]))
    covariance = np.zeros(36)
    odometry = types['nav_msgs/msg/Odometry'](
        header, 'leader',
        types['geometry_msgs/msg/PoseWithCovariance'](
            pose_t(point(1.25, -3.5, 0.0), quaternion(0.0, 0.0, qz, qw)), covariance),
        types['geometry_msgs/msg/TwistWithCovariance'](
            twist_t(vector(0.75, 0.0, 0.0), vector(0.0, 0.0, -0.125)), np.zeros(36)))
    empty = np.zeros(0)
    cases = [
        (codec.OdometryEncoder('leader').encode(T_NS, state), odometry),
        (codec.AgeEncoder().encode(T_NS, 0.25),
         types['sensor_msgs/msg/TimeReference'](
             header, types['builtin_interfaces/msg/Time'](*divmod(T_NS - 250_000_000, NS_PER_S)),
             'leader')),
        (codec.PoseEncoder().encode(T_NS, 2.0, -1.0, qz, qw),
         types['geometry_msgs/msg/PoseStamped'](
             header, pose_t(point(2.0, -1.0, 0.0), quaternion(0.0, 0.0, qz, qw)))),
        (codec.WheelEffortEncoder().encode(T_NS, [1.5, -2.5]),
         types['sensor_msgs/msg/JointState'](header, ['left_wheel', 'right_wheel'], empty,
                                             empty, np.array([1.5, -2.5]))),
        (codec.TwistEncoder().encode(T_NS, [0.5, -0.25]),
         types['geometry_msgs/msg/TwistStamped'](
             header, twist_t(vector(0.5, 0.0, 0.0), vector(0.0, 0.0, -0.25)))),
        (codec.Vector3Encoder().encode(T_NS, [0.5, -0.25]),
         types['geometry_msgs/msg/Vector3Stamped'](header, vector(0.5, -0.25, 0.0))),
        (codec.encode_clock(T_NS), types['rosgraph_msgs/msg/Clock'](stamp)),
    ]
    for data, message in cases:
        assert data == bytes(TYPESTORE.serialize_cdr(message, message.__msgtype__)), \
            message.__msgtype__


def test_decoded_inputs_carry_the_step_and_frames() -> None:
    period = 10_000_000
    data = codec.OdometryEncoder('leader').encode(7 * period, [0.0] * 5)
    message = codec.decode_odometry_input(data, period)
    assert (message.step, message.frame, message.child, message.info) == (7, 'world',
                                                                          'leader', 0.0)
    assert codec.decode_age(codec.AgeEncoder().encode(7 * period, 0.5)) == (7 * period, 0.5)
    effort = codec.decode_wheel_effort_input(codec.WheelEffortEncoder('map').encode(
        3 * period, [1.0, 2.0]), period)
    assert (effort.step, effort.frame, effort.values.tolist()) == (3, 'map', [1.0, 2.0])
    assert codec.decode_pose_input(b'\x00\x01\x00\x00', period) is None
