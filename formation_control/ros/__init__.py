"""The ROS 2 layer: what the nodes and the tool commands share.

:mod:`.names` (topics, nodes, frames, choices, exit codes, time) and :mod:`.codec` (the CDR
messages) import without rclpy; the rest is rclpy: QoS profiles (:mod:`.qos`), node
parameters (:mod:`.parameters`), the node base (:mod:`.node`), executors and signals
(:mod:`.runtime`), /diagnostics (:mod:`.health`), the recording component
(:mod:`.recorder`) and the tool commands' rclpy session (:mod:`.session`).
"""
