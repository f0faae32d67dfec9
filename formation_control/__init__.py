"""Distributed formation control of differential-drive robots on ROS 2 Jazzy.

``formation_control.core`` holds the control law in pure numpy/scipy (no rclpy);
``formation_control.nodes`` wraps it in rclpy nodes that talk over DDS.
"""

__version__ = '0.1.0'
