"""Pure numpy/scipy control core: no rclpy import anywhere below this package.

Every law is written once, element-wise over leading array axes, so the same function
serves one robot (a ``Follower`` in a node) and N robots or M scenarios at once (the
in-process engine).
"""
