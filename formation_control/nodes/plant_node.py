"""Plant node: owns sim time and integrates every robot (eqs 1-2) like the engine does.

Per step k it publishes /clock, and per robot the measured pose, the ground truth and the
true disturbance, all stamped ``t_k``. Pacing:

- lockstep: publish step k, wait until every live follower's wheel effort stamped ``t_k``
  has arrived, integrate to k+1 (``core.model.integrate`` with ``wheel_to_body`` of the
  efforts, exactly as ``core.engine.run``), repeat. A follower silent for
  ``follower_timeout`` wall s, or whose effort publisher left the graph, is no longer
  waited for (its last effort held); none left, or no step for ``stall_timeout``: EXIT_STALLED.
- realtime: a wall-clock timer at the control period; each tick integrates with the
  latest effort of each follower (zero-order hold); an effort of step k-1 that has not
  arrived by tick k is a deadline miss.

Before step 0 it waits on the ROS graph until every expected endpoint is there and its
step publishers have matched every reader (:meth:`PlantNode.missing_endpoints`; the
inputs are volatile: matching, not history, keeps step 0), then runs the scenario's
steps (or ``duration``) and exits 0, printing a one-line JSON summary on stdout.

Efforts are validated by the input validator (:mod:`formation_control.core.inputs`:
malformed, non-finite, implausible, out of order, far future, stale: dropped and counted by
cause). Health on /diagnostics (1 Hz wall): the effort rates per follower, deadline misses,
the followers no longer waited for (WARN).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import sys
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from formation_control.bag import scenario_to_yaml
from formation_control.core import config, engine, model
from formation_control.core.angles import wrap, yaw_to_quaternion
from formation_control.core.inputs import Dropped, check_input
from formation_control.core.params import Scenario
from formation_control.ros import (
    codec,
    domain,
    health,
    lockstep,
    parameters,
    plant_graph,
    runtime,
    shm_ports,
)
from formation_control.ros.names import (
    CLOCK_TOPIC,
    EXIT_DOMAIN_BUSY,
    EXIT_GRAPH_TIMEOUT,
    EXIT_OK,
    EXIT_STALLED,
    PLANT_NODE,
    SCENARIO_TOPIC,
    SUMMARY_PREFIX,
    input_publishers,
    period_ns,
    robot_frame,
    robot_topic,
)
from formation_control.ros.node import FormationNode
from formation_control.ros.parameters import ParamSpec
from formation_control.ros.qos import clock_qos, input_qos, scenario_qos, step_input_depth

#: How often the graph (before step 0) and the follower timeouts are checked [s].
CHECK_PERIOD_S = 0.02

DURATION = ParamSpec('duration', 0.0, 'simulated time to run [s]; 0: the scenario\'s duration',
                     config.non_negative, read_only=True)
WAIT_FOR_RECORDER = ParamSpec('wait_for_recorder', False, 'wait for the recorder\'s '
                              'subscriptions before step 0', config.boolean, read_only=True)
WAIT_FOR_CLOCK_SUBSCRIBERS = ParamSpec(
    'wait_for_clock_subscribers', [''], 'more nodes (fully qualified names: a monitor, a '
    'test probe) whose /clock subscription is waited for before step 0', config.string_list,
    read_only=True)
GRAPH_TIMEOUT = ParamSpec('graph_timeout', 60.0, 'wall seconds to wait for the ROS graph '
                          'before step 0 (may be set while waiting)', config.positive)
FOLLOWER_TIMEOUT = ParamSpec('follower_timeout', 2.0, 'lockstep: wall seconds after which a '
                             'silent follower is no longer waited for (its last effort is '
                             'held; may be set while running)', config.positive)
#: Parameters that may be set while the plant runs (attributes of the node of that name).
SETTABLE = {spec.name: spec for spec in (GRAPH_TIMEOUT, FOLLOWER_TIMEOUT)}
#: Every parameter of the plant (``--help``).
PARAMETERS = (parameters.SCENARIO, parameters.MODE, DURATION, WAIT_FOR_RECORDER,
              WAIT_FOR_CLOCK_SUBSCRIBERS, GRAPH_TIMEOUT, FOLLOWER_TIMEOUT)


class PlantNode(FormationNode):
    """Simulated robots of a scenario, stepped in lockstep with the followers or in real time."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the parameters, create the topics and start waiting for the graph."""
        super().__init__(PLANT_NODE, **kwargs)
        scn = self.declare_scenario()
        self.mode = self.declare(parameters.MODE)
        duration = self.declare(DURATION)
        if duration > 0:
            scn = scn.replace(scenario=dataclasses.replace(scn.scenario, duration=duration))
        self.wait_for_recorder = self.declare(WAIT_FOR_RECORDER)
        self.clock_subscribers = [n for n in self.declare(WAIT_FOR_CLOCK_SUBSCRIBERS) if n]
        self.graph_timeout = self.declare(GRAPH_TIMEOUT)
        self.follower_timeout = self.declare(FOLLOWER_TIMEOUT)
        self.stall_timeout = self.declare(lockstep.stall_timeout('the plant ends the run', True))
        self.wait_for_leader_match = self.declare(lockstep.WAIT_FOR_LEADER_MATCH)
        self.allowed_nodes = [n for n in self.declare(domain.ALLOWED_NODES) if n]

        self.scn: Scenario = scn
        self.ids = scn.robot_ids
        self.period = scn.scenario.control_period
        self.period_ns = period_ns(self.period)
        self.steps = scn.steps
        n = len(self.ids)
        self.truth = engine.initial_truth(
            np.array([f.initial_pose for f in scn.followers], dtype=float))
        self.coeffs = engine.disturbance_coefficients(scn)
        self.effort = np.zeros((n, 2))          # held wheel efforts, one row per follower
        self.effort_step = np.full(n, -1)       # step of the effort last received
        self.k = -1                             # step last published
        self.live = [True] * n
        self._awaited: set[int] = set()         # lockstep: live followers without effort k
        self.deadline_misses = [0] * n
        self.dropped = [0] * n
        self.saturated = [0] * n                # efforts above wheel_torque_max (clipped)
        self.timed_out: dict[int, float] = {}    # robot id -> sim time it was given up on
        self._started_wait = time.monotonic()
        self._step_published_at = 0.0
        # pose k published -> effort k received, of the last 10^4 steps (bounded memory)
        self._latencies_ms: collections.deque[float] = collections.deque(maxlen=10_000)
        self._run_started = 0.0
        self._tick_timer = None
        self.summary: dict | None = None

        self._pose_encoder = codec.PoseEncoder()
        self._truth_encoders = [codec.OdometryEncoder(robot_frame(rid)) for rid in self.ids]
        self._vector_encoder = codec.Vector3Encoder()
        # the core compiles its integrator on first use: before the graph, not in step 0
        self._integrate()
        self._clock_pub = self.stream_publisher(ClockMsg, self.topic(CLOCK_TOPIC),
                                                qos=clock_qos())
        self._scenario_pub = self.create_publisher(String, self.topic(SCENARIO_TOPIC),
                                                   scenario_qos())
        self._flush_publishers.append(self._scenario_pub)
        self._pose_pubs = [self.stream_publisher(PoseStamped, self.topic(robot_topic(i, 'pose')))
                           for i in self.ids]
        self._truth_pubs = [self.stream_publisher(Odometry,
                                                  self.topic(robot_topic(i, 'ground_truth')))
                            for i in self.ids]
        self._disturbance_pubs = [self.stream_publisher(Vector3Stamped,
                                                        self.topic(robot_topic(i, 'disturbance')))
                                  for i in self.ids]
        self.health = health.Health(self, 'plant', self._status,
                                    sim_time=lambda: max(self.k, 0) * self.period)
        self._effort_topics = [robot_topic(rid, 'wheel_effort') for rid in self.ids]
        expected = input_publishers(self.ids)     # another publisher of these: ERROR
        for topic in (*self._effort_topics, SCENARIO_TOPIC):
            self.health.expect(self.resolved(topic), self.fleet + expected[topic])
        for index, topic in enumerate(self._effort_topics):
            self.health.watch(topic)
            self.stream_subscription(JointState, self.topic(topic),
                                     lambda data, index=index: self._on_effort(index, data),
                                     input_qos(step_input_depth(self.mode)))
        # latched: a recorder or a late `ros2 topic echo` still gets the scenario
        self._scenario_pub.publish(String(data=scenario_to_yaml(scn.to_dict())))
        self._check_timer = self.steady_timer(CHECK_PERIOD_S, self._check)
        self.add_on_set_parameters_callback(
            lambda params: parameters.verdict(lambda: parameters.check_changes(SETTABLE,
                                                                               params)))
        self.add_post_set_parameters_callback(self._apply_parameters)
        shown = self.ids if n <= 10 else '[' + ', '.join(map(str, self.ids[:10])) + ', ...]'
        self.get_logger().info(
            f'{self.mode} plant for {n} followers {shown}, {self.steps} steps of '
            f'{self.period} s; waiting for the graph')

    def _apply_parameters(self, params: list[Parameter]) -> None:
        """Post-set: the new timeouts from the next check on."""
        for name, value in parameters.check_changes(SETTABLE, params).items():
            setattr(self, name, value)

    # -- graph -----------------------------------------------------------------------------
    def expected_endpoints(self) -> list[tuple[str, str, str]]:
        """Return the endpoints the run needs (:func:`.plant_graph.expected_endpoints`)."""
        return plant_graph.expected_endpoints(self)

    def missing_endpoints(self) -> list[str]:
        """Describe what keeps step 0 back (:func:`.plant_graph.missing_endpoints`)."""
        return plant_graph.missing_endpoints(self)

    def _check(self) -> None:
        now = time.monotonic()
        if self.k < 0 and self._tick_timer is None:
            missing = self.missing_endpoints()
            self.watch_names(missing, now)
            if self.exit_code is not None:
                return
            foreign = (domain.foreign_nodes(self, plant_graph.run_nodes(self), self.allowed_nodes,
                                            self.fleet)
                       if '*' not in self.allowed_nodes and not missing else [])
            if foreign:
                self.get_logger().error(domain.busy_message(self.context.get_domain_id(), foreign))
                self.exit_code = EXIT_DOMAIN_BUSY
            elif not missing:
                self._start(now)
            elif now - self._started_wait > self.graph_timeout:
                self.get_logger().error(
                    f'the ROS graph is incomplete after {self.graph_timeout} s; missing: '
                    + '; '.join(missing) + shm_ports.lost_ports_note())
                self.exit_code = EXIT_GRAPH_TIMEOUT
            return
        if self.mode == 'lockstep' and self.exit_code is None:
            self._check_silent(now)
            if self.exit_code is None and now - self._step_published_at > self.stall_timeout:
                self._stop(f'no progress: no step for {self.stall_timeout} s after step '
                           f'{self.k}')

    def _stop(self, reason: str) -> None:
        """End the run with an error (summary printed): it cannot go on."""
        self.get_logger().error(f'{reason}; ending the run at step {self.k} of {self.steps}')
        self._finish(EXIT_STALLED, reason)

    def _start(self, now: float) -> None:
        self.get_logger().info(f'graph complete after {now - self._started_wait:.2f} s; '
                               'starting')
        self._run_started = time.monotonic()
        if self.mode == 'lockstep':
            self._publish_step(0)
        else:
            self._check_timer.cancel()    # no follower timeouts: the clock does not wait
            self._tick_timer = self.steady_timer(self.period, self._tick)
            self._tick()

    # -- stepping --------------------------------------------------------------------------
    def _publish_step(self, k: int) -> None:
        self.k = k
        t_ns = k * self.period_ns
        truth = self.truth
        # the pose a follower decodes equals engine.measure(truth): wrap, then quaternion
        qz, qw = yaw_to_quaternion(wrap(truth[:, 2]))
        disturbance = model.disturbance(self.coeffs, k * self.period)
        self._clock_pub.publish(codec.encode_clock(t_ns))
        for n in range(len(self.ids)):
            self._pose_pubs[n].publish(self._pose_encoder.encode(
                t_ns, truth[n, 0], truth[n, 1], qz[n], qw[n]))
            # evaluation topics: encoded only while read (and over the first steps)
            if self.read_at(self._truth_pubs[n], k):
                self._truth_pubs[n].publish(self._truth_encoders[n].encode(t_ns, truth[n]))
            if self.read_at(self._disturbance_pubs[n], k):
                self._disturbance_pubs[n].publish(self._vector_encoder.encode(
                    t_ns, disturbance[n]))
        self._awaited = {n for n, live in enumerate(self.live) if live}
        self._step_published_at = time.monotonic()

    def _integrate(self) -> np.ndarray:
        """Return the true states of step k+1: from step k with the held efforts (ZOH)."""
        return model.integrate(self.scn.robot, self.truth, model.wheel_to_body(self.effort),
                               self.coeffs, self.k * self.period, self.period,
                               self.scn.scenario.plant_substeps)

    def _on_effort(self, n: int, data: bytes) -> None:
        if self.exit_code is not None:
            return
        topic = self._effort_topics[n]
        self.health.input(topic)
        # no follower can be ahead of the plant's clock; in lockstep an effort older than
        # the current step is from a follower given up on, late for its step
        verdict = check_input(codec.decode_wheel_effort_input(data, self.period_ns),
                              newest=int(self.effort_step[n]), reference=self.k,
                              future_steps=1,
                              oldest=self.k if self.mode == 'lockstep' else None)
        if isinstance(verdict, Dropped):
            self.dropped[n] += 1
            self.health.drop(verdict.cause, topic)
            return
        k, effort = verdict.step, verdict.values
        if np.any(np.abs(effort) > self.scn.robot.wheel_torque_max):
            self.saturated[n] += 1   # the motors deliver at most that (model.integrate)
        if k == self.k:
            self._latencies_ms.append(1e3 * (time.monotonic() - self._step_published_at))
        if self.mode == 'realtime':
            self.effort[n] = effort
            self.effort_step[n] = k
            return
        # lockstep: only the effort of the current step counts
        if k != self.k:
            return
        self.effort[n] = effort
        self.effort_step[n] = k
        self._awaited.discard(n)
        if not self.live[n]:
            self.live[n] = True
            self.timed_out.pop(self.ids[n], None)
            self.get_logger().warn(f'follower {self.ids[n]} is back at step {k}')
        self._advance_if_complete()

    def _advance_if_complete(self) -> None:
        if self._awaited:
            return
        if not any(self.live):
            self._stop('no follower left (every one gone or silent)')
            return
        k = self.k
        if k + 1 >= self.steps:
            self._finish()
            return
        self.truth = self._integrate()
        self._publish_step(k + 1)

    def _check_silent(self, now: float) -> None:
        if self.k < 0 or not self._awaited:
            return
        # gone: its wheel_effort publisher has left the graph (the process exited)
        gone = sorted(n for n in self._awaited
                      if self.count_publishers(self.resolved(self._effort_topics[n])) == 0)
        silent = (sorted(self._awaited - set(gone))
                  if now - self._step_published_at >= self.follower_timeout else [])
        for n in gone + silent:
            self.live[n] = False
            self.timed_out[self.ids[n]] = self.k * self.period
            self._awaited.discard(n)
        if gone:
            self.get_logger().error(
                f'follower(s) {[self.ids[n] for n in gone]} left the graph (no wheel_effort '
                f'publisher) at step {self.k}; no longer waiting for them')
        if silent:
            self.get_logger().error(
                f'no wheel effort of step {self.k} from follower(s) '
                f'{[self.ids[n] for n in silent]} for {self.follower_timeout} s; no longer '
                'waiting for them (holding their last effort)')
        if gone or silent:
            self.health.publish()             # at once: it is news for a monitor
            self._advance_if_complete()

    def _tick(self) -> None:
        if self.exit_code is not None:
            return
        if self.k < 0:
            self._publish_step(0)
            return
        k = self.k
        for n in range(len(self.ids)):
            if self.effort_step[n] < k:
                self.deadline_misses[n] += 1
        if k + 1 >= self.steps:
            self._finish()
            return
        self.truth = self._integrate()
        self._publish_step(k + 1)

    def _finish(self, exit_code: int = EXIT_OK, failure: str | None = None) -> None:
        wall = time.monotonic() - self._run_started
        sim = (self.steps - 1 if failure is None else max(self.k, 0)) * self.period
        summary = {
            'mode': self.mode,
            'steps': self.steps,
            'sim_s': sim,
            'wall_s': wall,
            'real_time_factor': sim / wall if wall > 0 else None,
            'robot_ids': self.ids,
            'deadline_misses': dict(zip(map(str, self.ids), self.deadline_misses, strict=True)),
            # the step of each follower's newest accepted effort (-1: none): every tick
            # after it is a deadline miss, so a follower that died can be told apart
            'last_effort_steps': dict(zip(map(str, self.ids), map(int, self.effort_step),
                                          strict=True)),
            'dropped_efforts': dict(zip(map(str, self.ids), self.dropped, strict=True)),
            'saturated_efforts': dict(zip(map(str, self.ids), self.saturated, strict=True)),
            'not_waited_for': [rid for rid, live in zip(self.ids, self.live, strict=True)
                               if not live],
            'last_step': self.k,
        }
        if failure is not None:
            summary['failure'] = failure
        if self._latencies_ms:
            p50, p99 = np.percentile(self._latencies_ms, [50, 99])
            summary['latency_ms'] = {'p50': float(p50), 'p99': float(p99),
                                     'count': len(self._latencies_ms)}
        misses = ''
        if self.mode == 'realtime':
            misses = f', deadline misses {summary["deadline_misses"]}'
        if failure is None:
            self.get_logger().info(f'done: {self.steps} steps, {sim:.3f} s sim in {wall:.3f} s '
                                   f'wall (real-time factor {sim / max(wall, 1e-9):.3g}){misses}')
        sys.stdout.write(SUMMARY_PREFIX + json.dumps(summary, sort_keys=True) + '\n')
        sys.stdout.flush()
        if self._tick_timer is not None:
            self._tick_timer.cancel()
        self._check_timer.cancel()
        self.summary = summary
        self.exit_code = exit_code

    def _status(self) -> tuple[bytes, str, list[tuple[str, Any]]]:
        """Level, message and values of the plant's /diagnostics status."""
        if self.k < 0:
            missing = self.missing_endpoints() if self.exit_code is None else []
            return health.OK, f'waiting for the ROS graph ({len(missing)} endpoints missing)', [
                ('step', self.k), ('mode', self.mode), ('missing_endpoints', len(missing))]
        given_up = sorted(self.timed_out)
        level = health.WARN if given_up else health.OK
        state = 'done' if self.exit_code is not None else 'running'
        message = f'{state} at step {self.k} of {self.steps}'
        failure = (self.summary or {}).get('failure')
        if failure is not None:
            level, message = health.ERROR, f'failed at step {self.k}: {failure}'
        if given_up:
            message += f'; no longer waiting for follower(s) {given_up}'
        values: list[tuple[str, Any]] = [
            ('step', self.k), ('steps', self.steps), ('mode', self.mode), ('state', state),
            ('not_waited_for', given_up)]
        for rid, misses, clipped in zip(self.ids, self.deadline_misses, self.saturated,
                                        strict=True):
            values += [(f'deadline_misses:robot_{rid}', misses),
                       (f'saturated_efforts:robot_{rid}', clipped)]
        for rid, t in sorted(self.timed_out.items()):
            values.append((f'given_up_at_s:robot_{rid}', t))
        return level, message, values


def main(args: list[str] | None = None) -> int:
    """Run the plant node; return its exit status."""
    if runtime.printed_usage(args, lambda: parameters.usage('plant_node', PLANT_NODE, __doc__,
                                                            PARAMETERS)):
        return 0
    model.use_kernel('compiled')    # compiled (or loaded from cache) before the first step
    return runtime.run_node(PlantNode, args, PLANT_NODE)


if __name__ == '__main__':
    raise SystemExit(main())
