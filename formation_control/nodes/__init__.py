"""Thin rclpy wrappers around the control core: leader, follower, plant and recorder.

Every node only converts messages to numpy arrays and back and calls into
:mod:`formation_control.core`; the control math lives there. Shared pieces (topic names,
QoS, message conversion, parameters, the Jazzy-style ``main``) are in :mod:`.common`.
"""
