"""Benchmark of the nodes' raw CDR codec against rclpy's serialisation (a script, not a test).

Per message type of the topic table, in one run (the ratios compare on a shared machine):
the package's codec (:mod:`formation_control.ros.codec`: a byte template filled with
``struct``, values read at offsets) and rclpy's way (build the typed message and
``serialize_message``; ``deserialize_message`` and read the fields), each from and to the
numpy values a node has. Writes bench/results_codec.json and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import timeit
from collections.abc import Callable
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from formation_control.core.angles import quaternion_to_yaw, yaw_to_quaternion
from formation_control.ros import codec
from formation_control.ros.names import NS_PER_S, WHEEL_NAMES

ROOT = Path(__file__).resolve().parent.parent
T_NS = 12_340_000_000
STATE = np.array([1.25, -3.5, 2.9, 0.75, -0.125])


def _stamp(msg: object) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T_NS, NS_PER_S)
    msg.header.frame_id = 'world'


def odometry_typed(state: np.ndarray) -> bytes:
    msg = Odometry()
    _stamp(msg)
    msg.child_frame_id = 'leader'
    qz, qw = yaw_to_quaternion(state[2])
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(state[0]), float(state[1])
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = float(qz), float(qw)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = float(state[3]), float(state[4])
    return serialize_message(msg)


def odometry_typed_read(data: bytes) -> tuple[int, np.ndarray]:
    msg = deserialize_message(data, Odometry)
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return (msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec,
            np.array([p.x, p.y, quaternion_to_yaw(q.z, q.w, q.x, q.y), tw.linear.x,
                      tw.angular.z]))


def pose_typed(x: float, y: float, qz: float, qw: float) -> bytes:
    msg = PoseStamped()
    _stamp(msg)
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.z, msg.pose.orientation.w = qz, qw
    return serialize_message(msg)


def pose_typed_read(data: bytes) -> tuple[int, np.ndarray]:
    msg = deserialize_message(data, PoseStamped)
    p, q = msg.pose.position, msg.pose.orientation
    return (msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec,
            np.array([p.x, p.y, quaternion_to_yaw(q.z, q.w, q.x, q.y)]))


def effort_typed(effort: np.ndarray) -> bytes:
    msg = JointState()
    _stamp(msg)
    msg.name = list(WHEEL_NAMES)
    msg.effort = [float(effort[0]), float(effort[1])]
    return serialize_message(msg)


def effort_typed_read(data: bytes) -> tuple[int, np.ndarray]:
    msg = deserialize_message(data, JointState)
    names = list(msg.name)
    return (msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec,
            np.array([msg.effort[names.index(w)] for w in WHEEL_NAMES]))


def twist_typed(cmd: np.ndarray) -> bytes:
    msg = TwistStamped()
    _stamp(msg)
    msg.twist.linear.x, msg.twist.angular.z = float(cmd[0]), float(cmd[1])
    return serialize_message(msg)


def twist_typed_read(data: bytes) -> tuple[int, np.ndarray]:
    msg = deserialize_message(data, TwistStamped)
    return (msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec,
            np.array([msg.twist.linear.x, msg.twist.angular.z]))


def vector_typed(xy: np.ndarray) -> bytes:
    msg = Vector3Stamped()
    _stamp(msg)
    msg.vector.x, msg.vector.y = float(xy[0]), float(xy[1])
    return serialize_message(msg)


def vector_typed_read(data: bytes) -> tuple[int, np.ndarray]:
    msg = deserialize_message(data, Vector3Stamped)
    return (msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec,
            np.array([msg.vector.x, msg.vector.y]))


def clock_typed(t_ns: int) -> bytes:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(t_ns, NS_PER_S)
    return serialize_message(msg)


def clock_typed_read(data: bytes) -> int:
    msg = deserialize_message(data, Clock)
    return msg.clock.sec * NS_PER_S + msg.clock.nanosec


def cases() -> dict[str, dict[str, Callable[[], object]]]:
    """Message type -> the four operations, each a call without arguments."""
    odometry = codec.OdometryEncoder('leader')
    pose = codec.PoseEncoder()
    effort = codec.WheelEffortEncoder()
    twist = codec.TwistEncoder()
    vector = codec.Vector3Encoder()
    qz, qw = (float(q) for q in yaw_to_quaternion(0.3))
    wheels, cmd, xy = np.array([1.5, -2.5]), np.array([0.5, -0.25]), np.array([0.1, 0.2])
    odo_bytes = odometry.encode(T_NS, STATE, 0.02)
    pose_bytes = pose.encode(T_NS, 2.0, -1.0, qz, qw)
    effort_bytes = effort.encode(T_NS, wheels)
    twist_bytes = twist.encode(T_NS, cmd)
    vector_bytes = vector.encode(T_NS, xy)
    clock_bytes = codec.encode_clock(T_NS)
    return {
        'nav_msgs/Odometry': {
            'encode_codec': lambda: odometry.encode(T_NS, STATE, 0.02),
            'encode_rclpy': lambda: odometry_typed(STATE),
            'decode_codec': lambda: codec.decode_odometry_frames(odo_bytes),
            'decode_rclpy': lambda: odometry_typed_read(odo_bytes)},
        'geometry_msgs/PoseStamped': {
            'encode_codec': lambda: pose.encode(T_NS, 2.0, -1.0, qz, qw),
            'encode_rclpy': lambda: pose_typed(2.0, -1.0, qz, qw),
            'decode_codec': lambda: codec.decode_pose_frames(pose_bytes),
            'decode_rclpy': lambda: pose_typed_read(pose_bytes)},
        'sensor_msgs/JointState': {
            'encode_codec': lambda: effort.encode(T_NS, wheels),
            'encode_rclpy': lambda: effort_typed(wheels),
            'decode_codec': lambda: codec.decode_wheel_effort(effort_bytes),
            'decode_rclpy': lambda: effort_typed_read(effort_bytes)},
        'geometry_msgs/TwistStamped': {
            'encode_codec': lambda: twist.encode(T_NS, cmd),
            'encode_rclpy': lambda: twist_typed(cmd),
            'decode_codec': lambda: codec.decode_twist(twist_bytes),
            'decode_rclpy': lambda: twist_typed_read(twist_bytes)},
        'geometry_msgs/Vector3Stamped': {
            'encode_codec': lambda: vector.encode(T_NS, xy),
            'encode_rclpy': lambda: vector_typed(xy),
            'decode_codec': lambda: codec.decode_vector3(vector_bytes),
            'decode_rclpy': lambda: vector_typed_read(vector_bytes)},
        'rosgraph_msgs/Clock': {
            'encode_codec': lambda: codec.encode_clock(T_NS),
            'encode_rclpy': lambda: clock_typed(T_NS),
            'decode_codec': lambda: codec.decode_clock(clock_bytes),
            'decode_rclpy': lambda: clock_typed_read(clock_bytes)},
    }


def microseconds(call: Callable[[], object], repeat: int, number: int) -> float:
    """Best of ``repeat`` runs of ``number`` calls, in microseconds per call."""
    return min(timeit.repeat(call, repeat=repeat, number=number)) / number * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--number', type=int, default=5000, help='calls per timing')
    parser.add_argument('--repeat', type=int, default=5, help='timings, best one kept')
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results_codec.json')
    args = parser.parse_args()
    results = {}
    for msgtype, ops in cases().items():
        row = {op: microseconds(call, args.repeat, args.number) for op, call in ops.items()}
        row['encode_speedup'] = row['encode_rclpy'] / row['encode_codec']
        row['decode_speedup'] = row['decode_rclpy'] / row['decode_codec']
        results[msgtype] = row
    report = {
        'what': 'microseconds per message, best of --repeat timings of --number calls; '
                'rclpy: build the typed message + serialize_message / deserialize_message + '
                'read the fields',
        'date': time.strftime('%Y-%m-%d'), 'machine': platform.machine(),
        'python': platform.python_version(), 'number': args.number, 'repeat': args.repeat,
        'results': results,
    }
    args.out.write_text(json.dumps(report, indent=2) + '\n')
    print(f'{"message":<30} {"enc codec":>10} {"enc rclpy":>10} {"x":>5} '
          f'{"dec codec":>10} {"dec rclpy":>10} {"x":>5}')
    for msgtype, row in results.items():
        print(f'{msgtype:<30} {row["encode_codec"]:>10.2f} {row["encode_rclpy"]:>10.2f} '
              f'{row["encode_speedup"]:>5.1f} {row["decode_codec"]:>10.2f} '
              f'{row["decode_rclpy"]:>10.2f} {row["decode_speedup"]:>5.1f}')
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
