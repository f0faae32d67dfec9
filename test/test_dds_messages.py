"""The nodes' CDR message codec against rclpy's own (de)serialisation (no DDS traffic)."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message as deserialize
from rclpy.serialization import serialize_message as serialize
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from formation_control.core.angles import roundtrip_yaw
from formation_control.nodes import common

T_NS = 1_234_567_890_123     # 1234 s + 567890123 ns


def _stamp_ns(msg: object) -> int:
    stamp = msg.header.stamp
    return stamp.sec * common.NS_PER_S + stamp.nanosec


@pytest.mark.parametrize('child', ['leader', 'robot_1', 'robot_12', 'r', ''])
def test_odometry_roundtrip_through_rclpy(child: str) -> None:
    state = np.array([1.25, -3.5, 2.9, 0.75, -0.125])
    data = common.OdometryEncoder(child).encode(T_NS, state)
    msg = deserialize(data, Odometry)
    assert (_stamp_ns(msg), msg.header.frame_id, msg.child_frame_id) == (T_NS, 'world', child)
    p, tw = msg.pose.pose, msg.twist.twist
    assert (p.position.x, p.position.y, tw.linear.x, tw.angular.z) == (1.25, -3.5, 0.75, -0.125)
    assert not np.any(msg.pose.covariance) and not np.any(msg.twist.covariance)
    stamp, decoded = common.decode_odometry(serialize(msg))
    assert stamp == T_NS
    expected = state.copy()
    expected[2] = roundtrip_yaw(state[2])       # exactly what the engine feeds its laws
    assert decoded.tolist() == expected.tolist()


def test_pose_roundtrip_through_rclpy() -> None:
    qz, qw = np.sin(0.3), np.cos(0.3)
    data = common.PoseEncoder().encode(T_NS, 2.0, -1.0, qz, qw)
    msg = deserialize(data, PoseStamped)
    assert (msg.pose.position.x, msg.pose.position.y) == (2.0, -1.0)
    assert (msg.pose.orientation.z, msg.pose.orientation.w) == (qz, qw)
    stamp, pose = common.decode_pose(serialize(msg))
    assert stamp == T_NS and pose.tolist() == [2.0, -1.0, roundtrip_yaw(0.6)]


def test_wheel_effort_roundtrip_and_names() -> None:
    data = common.WheelEffortEncoder().encode(T_NS, [1.5, -2.5])
    msg = deserialize(data, JointState)
    assert list(msg.name) == ['left_wheel', 'right_wheel'] and list(msg.effort) == [1.5, -2.5]
    assert common.decode_wheel_effort(serialize(msg))[1].tolist() == [1.5, -2.5]
    other = JointState(name=['right_wheel', 'left_wheel', 'caster'], position=[1.0, 2.0, 3.0],
                       velocity=[4.0], effort=[1.0, 2.0, 3.0])
    assert common.decode_wheel_effort(serialize(other))[1].tolist() == [2.0, 1.0]
    unnamed = JointState(effort=[3.0, 4.0])
    assert common.decode_wheel_effort(serialize(unnamed))[1].tolist() == [3.0, 4.0]
    wrong = JointState(name=['a', 'b'], effort=[3.0, 4.0])
    assert np.isnan(common.decode_wheel_effort(serialize(wrong))[1]).all()


def test_twist_vector_clock_roundtrip() -> None:
    msg = deserialize(common.TwistEncoder().encode(T_NS, [0.5, -0.25]), TwistStamped)
    assert (msg.twist.linear.x, msg.twist.angular.z) == (0.5, -0.25)
    assert common.decode_twist(serialize(msg))[1].tolist() == [0.5, -0.25]
    msg = deserialize(common.Vector3Encoder().encode(T_NS, [0.5, -0.25]), Vector3Stamped)
    assert (msg.vector.x, msg.vector.y, msg.vector.z) == (0.5, -0.25, 0.0)
    assert common.decode_vector3(serialize(msg)) == (T_NS, pytest.approx([0.5, -0.25]))
    msg = deserialize(common.encode_clock(T_NS), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (1234, 567890123)
    assert common.decode_clock(serialize(msg)) == T_NS


def test_other_frame_ids_and_big_endian_are_read() -> None:
    msg = Odometry()
    msg.header.frame_id = 'map_with_a_longer_name'
    msg.child_frame_id = 'base_link'
    msg.pose.pose.position.x = 4.0
    msg.twist.twist.angular.z = 0.5
    msg.pose.pose.orientation.w = 1.0
    assert common.decode_odometry(serialize(msg))[1].tolist() == [4.0, 0.0, 0.0, 0.0, 0.5]
    big = bytearray(b'\x00\x00\x00\x00') + (12).to_bytes(4, 'big') + (5).to_bytes(4, 'big')
    assert common.decode_clock(bytes(big)) == 12 * common.NS_PER_S + 5


def test_malformed_message_raises_a_cdr_error() -> None:
    data = common.OdometryEncoder('leader').encode(T_NS, [0.0] * 5)
    with pytest.raises(common.CDR_ERRORS):
        common.decode_odometry(data[:40])


def test_step_of_stamp() -> None:
    period_ns = 10_000_000
    assert [common.step_of(k * period_ns, period_ns) for k in (0, 1, 2999)] == [0, 1, 2999]
    assert common.step_of(3 * period_ns - 1, period_ns) == 3
