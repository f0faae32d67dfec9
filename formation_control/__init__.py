"""Distributed formation control of differential-drive robots on ROS 2 Jazzy.

Layers (docs/architecture.md): :mod:`formation_control.core` (the control law, the
scenario, the follower's inbox rules and the input validator, pure numpy),
:mod:`formation_control.ros` (names, codec, QoS, node base, runtime),
:mod:`formation_control.nodes` (the rclpy nodes), :mod:`formation_control.bag` and
:mod:`formation_control.analysis`, and :mod:`formation_control.tools` (the commands).
"""

__version__ = '0.1.0'
