"""Leader node: publishes the virtual leader's state for every sim-time tick on /clock.

On /clock stamped ``t_k`` it publishes /leader/state (nav_msgs/Odometry: x, y, yaw
quaternion, twist linear.x = v, angular.z = omega) of ``core.leader.leader_state`` at
``t = k * control_period``, the same value ``core.engine.leader_message`` feeds the
engine. Driven by a /clock subscription (not a timer), in both modes.
"""

from __future__ import annotations

from typing import Any

from rosgraph_msgs.msg import Clock as ClockMsg

from formation_control.core.leader import leader_state
from formation_control.nodes import common
from formation_control.nodes.common import (
    CLOCK_TOPIC,
    LEADER_CHILD_FRAME,
    LEADER_NODE,
    LEADER_TOPIC,
    FormationNode,
)


class LeaderNode(FormationNode):
    """The virtual leader of a scenario, paced by /clock."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the parameters and create the /clock subscription and the state topic."""
        super().__init__(LEADER_NODE, **kwargs)
        self.default_use_sim_time(True)
        scn = self.scenario_parameter()
        self.mode = self.mode_parameter()
        self.params = scn.leader
        self.period = scn.scenario.control_period
        self.period_ns = common.period_ns_of(scn)
        self.last_step = -1
        self._encoder = common.OdometryEncoder(LEADER_CHILD_FRAME)
        self._pub = self.stream_publisher(common.Odometry, LEADER_TOPIC)
        self.stream_subscription(ClockMsg, CLOCK_TOPIC, self._on_clock)

    def _on_clock(self, data: bytes) -> None:
        try:
            k = common.step_of(common.decode_clock(data), self.period_ns)
        except common.CDR_ERRORS:
            return
        if k <= self.last_step:
            return      # a repeat (transient-local history) or a clock that went back
        self.last_step = k
        state = leader_state(self.params, k * self.period)
        self._pub.publish(self._encoder.encode(k * self.period_ns, state))


def main(args: list[str] | None = None) -> int:
    """Run the leader node; return its exit status."""
    return common.run_node(LeaderNode, args, LEADER_NODE)


if __name__ == '__main__':
    raise SystemExit(main())
