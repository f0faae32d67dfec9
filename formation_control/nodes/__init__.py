"""The package's ROS 2 nodes: leader, follower, plant, recorder, markers.

One node class per file, with its parameters declared up front in its constructor, small
callbacks and a Jazzy-style ``main()``. A node only moves messages between DDS and
:mod:`formation_control.core` (the laws, the inbox rules, the input validator); what nodes
share (names, codec, QoS, parameters, base class, spin loop) is :mod:`formation_control.ros`.
"""
