"""Leader node: publishes the virtual leader's state for every sim-time tick on /clock.

On /clock stamped ``t_k`` it publishes /leader/state (nav_msgs/Odometry: x, y, yaw
quaternion, twist linear.x = v, angular.z = omega) of ``core.leader.leader_state`` at
``t = k * control_period``, the same value ``core.engine.leader_message`` feeds the
engine (a tick more than ``clock_jump_max`` ahead of the last one is dropped as
``future_stamp`` and counted). Driven by /clock subscriptions (not a timer), in both
modes: a reliable one (the plant's ticks, none lost) and a best-effort one (a /clock as
rosbag2's player and rclcpp's ``ClockQoS`` publish it, or a replay); a tick seen twice is
used once. The
reliable one is created only once /leader/state has matched every linked follower's
subscription, and the plant waits for it before step 0, so no state of the run is lost to
a late match.
No tick for ``stall_timeout`` wall seconds after the first: one ERROR line, exit status
EXIT_STALLED.

Fault injection: with ``silent_from`` <= t < ``silent_until`` (sim seconds) it publishes
nothing, as a leader whose radio went down would; the linked followers then drive on their
prediction of the leader and report it. A negative end is open: ``silent_from`` < 0 is
silent from the start, ``silent_until`` < 0 for ever; both negative (the default): never.
Each end may be set alone while running (``ros2 param set /leader silent_from 5.0``).
Health on /diagnostics (1 Hz wall, and at once when a silence starts or ends): WARN
while silent.
"""

from __future__ import annotations

import math
from typing import Any

from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg

from formation_control.core import config
from formation_control.core.config import ConfigError
from formation_control.core.leader import leader_state
from formation_control.ros import codec, health, lockstep, parameters, runtime
from formation_control.ros.names import (
    CLOCK_TOPIC,
    LEADER_CHILD_FRAME,
    LEADER_NODE,
    LEADER_TOPIC,
    PLANT_NODE,
    follower_fqn,
    period_ns,
    step_of,
)
from formation_control.ros.node import FormationNode
from formation_control.ros.parameters import ParamSpec
from formation_control.ros.qos import (
    STREAM_DEPTH,
    clock_best_effort_qos,
    input_qos,
    step_input_depth,
)

#: How often the matching (before the first tick) and the stall are checked [s] (wall).
CHECK_PERIOD_S = 0.02

#: Default of ``silent_from`` / ``silent_until``: no silence.
NEVER = -1.0

SILENT_FROM = ParamSpec('silent_from', NEVER, 'fault injection: sim second from which the '
                        'leader publishes nothing (< 0: from the start; both < 0: never; '
                        'may be set while running)', config.number)
SILENT_UNTIL = ParamSpec('silent_until', NEVER, 'fault injection: sim second from which it '
                         'publishes again (< 0: never again; may be set while running)',
                         config.number)
STALL_TIMEOUT = lockstep.stall_timeout('the leader ends (no /clock tick)')
CLOCK_JUMP_MAX = ParamSpec('clock_jump_max', 1.0, 'sim seconds a /clock tick may be ahead '
                           'of the last one (further: dropped as future_stamp, counted)',
                           config.positive)
WINDOW = {spec.name: spec for spec in (SILENT_FROM, SILENT_UNTIL)}
SETTABLE = {spec.name: spec for spec in (SILENT_FROM, SILENT_UNTIL, STALL_TIMEOUT,
                                         CLOCK_JUMP_MAX)}
#: Every parameter of the leader (``--help``).
PARAMETERS = (parameters.SCENARIO, parameters.MODE, SILENT_FROM, SILENT_UNTIL, STALL_TIMEOUT,
              CLOCK_JUMP_MAX)


def silence_window(silent_from: float, silent_until: float) -> tuple[float, float] | None:
    """Return the silence window [start, end) in sim seconds, or None when there is none.

    A negative end is open (start 0, end infinity); both negative: no silence. Two given
    ends must be in order (ConfigError naming ``silent_until`` otherwise).
    """
    if silent_from < 0 and silent_until < 0:
        return None
    if silent_from >= 0 and silent_until >= 0 and not silent_until > silent_from:
        raise ConfigError('silent_until', f'must be after silent_from ({silent_from}) or '
                          f'negative (never again), got {silent_until}')
    return (max(silent_from, 0.0), silent_until if silent_until >= 0 else math.inf)


class LeaderNode(FormationNode):
    """The virtual leader of a scenario, paced by /clock."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, create the /clock subscription and the state topic."""
        super().__init__(LEADER_NODE, **kwargs)
        self.clock_from_steps()              # the time of its newest tick
        self.default_use_sim_time(True)
        scn = self.declare_scenario()
        # the run's mode, as every node of it gets (the leader acts the same in both)
        self.mode = self.declare(parameters.MODE)
        self.params = scn.leader
        self.period = scn.scenario.control_period
        self.period_ns = period_ns(self.period)
        self.window = (self.declare(SILENT_FROM), self.declare(SILENT_UNTIL))
        self.silence = silence_window(*self.window)
        self.stall_timeout = self.declare(STALL_TIMEOUT)
        self.clock_jump_max = self.declare(CLOCK_JUMP_MAX)
        self.last_step = -1
        self.published = 0
        self.withheld = 0
        self._silent_now = False            # whether the last step was withheld
        self._encoder = codec.OdometryEncoder(LEADER_CHILD_FRAME)
        self._pub = self.stream_publisher(Odometry, self.topic(LEADER_TOPIC))
        self.health = health.Health(self, 'leader', self._status)
        self.health.watch(CLOCK_TOPIC)
        fleet = self.fleet
        self.health.expect(self.resolved(CLOCK_TOPIC), f'{fleet}/{PLANT_NODE}')
        self._readers = [(self._pub, [fleet + follower_fqn(f.id) for f in scn.followers
                                      if f.leader_link > 0])]
        self.ready = False
        self.when_matched(self._readers, self._start)
        self.steady_timer(CHECK_PERIOD_S, lambda: self.check_stall(
            self.stall_timeout, f'no /clock tick after step {self.last_step}'))
        self.stream_subscription(ClockMsg, self.topic(CLOCK_TOPIC), self._on_clock,
                                 qos=clock_best_effort_qos(STREAM_DEPTH))
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        if self.silence is not None:
            self.get_logger().warn(f'fault injection: silent {self._describe_window()}')

    def _start(self) -> None:
        """Subscribe /clock reliably: every linked follower's state reader is matched."""
        self.ready = True
        self.stream_subscription(ClockMsg, self.topic(CLOCK_TOPIC), self._on_clock,
                                 input_qos(step_input_depth(self.mode)))
        self.get_logger().info('matched every linked follower; subscribed to /clock (reliable)')

    def silent_at(self, t: float) -> bool:
        """Whether the leader withholds its state at sim time ``t``."""
        return self.silence is not None and self.silence[0] <= t < self.silence[1]

    def _on_clock(self, data: bytes) -> None:
        self.health.input(CLOCK_TOPIC)
        t_ns = codec.decode_or_none(codec.decode_clock, data)
        if t_ns is None:
            self.health.drop('malformed', CLOCK_TOPIC)
            return
        k = step_of(t_ns, self.period_ns)
        if k <= self.last_step:
            return      # a repeat (its two /clock readers) or a clock that went back
        if self.last_step >= 0 and (k - self.last_step) * self.period > self.clock_jump_max:
            self.health.drop('future_stamp', CLOCK_TOPIC, f'a jump from step '
                             f'{self.last_step} to {k}')
            return
        self.last_step = k
        self.advance_clock(k * self.period_ns)
        self.progressed()
        silent = self.silent_at(k * self.period)
        if silent != self._silent_now:
            self._silent_now = silent
            self.health.publish()   # /diagnostics says so at once, not at the next 1 Hz tick
        if silent:
            self.withheld += 1
            return
        state = leader_state(self.params, k * self.period)
        self._pub.publish(self._encoder.encode(k * self.period_ns, state))
        self.published += 1

    # -- parameters ---------------------------------------------------------------------------
    def _window_after(self, params: list[Parameter]) -> tuple[float, float]:
        """Return (silent_from, silent_until) once ``params`` are set (ConfigError if bad)."""
        changes = parameters.check_changes(SETTABLE, params)
        window = (changes.get('silent_from', self.window[0]),
                  changes.get('silent_until', self.window[1]))
        silence_window(*window)
        return window

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        return parameters.verdict(lambda: self._window_after(params))

    def _apply_parameters(self, params: list[Parameter]) -> None:
        if any(p.name in WINDOW for p in params):
            self.window = self._window_after(params)
            self.silence = silence_window(*self.window)
            self.get_logger().info(f'silence window now {self._describe_window()}')
        changes = parameters.check_changes(SETTABLE, params)
        self.stall_timeout = changes.get(STALL_TIMEOUT.name, self.stall_timeout)
        self.clock_jump_max = changes.get(CLOCK_JUMP_MAX.name, self.clock_jump_max)

    def _describe_window(self) -> str:
        if self.silence is None:
            return 'none'
        end = 'for ever' if math.isinf(self.silence[1]) else f'until {self.silence[1]} s'
        return f'from {self.silence[0]} s {end} (sim time)'

    def _status(self) -> tuple[bytes, str, list[tuple[str, Any]]]:
        silent = self.last_step >= 0 and self.silent_at(self.last_step * self.period)
        level = health.WARN if silent else health.OK
        message = ('silent (fault injection): publishing nothing' if silent
                   else f'ok at step {self.last_step}')
        window = 'none' if self.silence is None else list(self.silence)
        return level, message, [('step', self.last_step), ('silent', silent),
                                ('silence_window_s', window), ('published', self.published),
                                ('withheld', self.withheld)]


def main(args: list[str] | None = None) -> int:
    """Run the leader node; return its exit status."""
    return runtime.run_node(LeaderNode, args, LEADER_NODE, usage=lambda: parameters.usage(
        'leader_node', LEADER_NODE, __doc__, PARAMETERS))


if __name__ == '__main__':
    raise SystemExit(main())
