"""Pure numpy control core: no rclpy, rosbags or matplotlib import anywhere below it.

Every law is written once, element-wise over leading array axes, so the same function
serves one robot (a ``Follower`` in a node) and N robots or M scenarios at once (the
in-process engine). The rules a node applies to what it receives are here too, so that the
engine applies them as well: :mod:`.inbox` (which message a step uses, information age),
:mod:`.inputs` (which messages are dropped) and :mod:`.config` (which values are refused).
"""
