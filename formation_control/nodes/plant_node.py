"""Plant node: owns sim time and integrates every robot (eqs 1-2) like the engine does.

Per step k it publishes /clock, and per robot the measured pose, the ground truth and the
true disturbance, all stamped ``t_k``. Pacing:

- lockstep: publish step k, wait until every live follower's wheel effort stamped ``t_k``
  has arrived, integrate to k+1 (``core.model.integrate`` with ``wheel_to_body`` of the
  efforts, exactly as ``core.engine.run``), repeat. A follower silent for
  ``follower_timeout`` wall seconds is no longer waited for (its last effort is held).
- realtime: a wall-clock timer at the control period; each tick integrates with the
  latest effort of each follower (zero-order hold); an effort of step k-1 that has not
  arrived by tick k is a deadline miss.

Before step 0 it waits on the ROS graph until every expected endpoint is there (see
:meth:`PlantNode.missing_endpoints`), then runs the scenario's steps (or ``duration``) and
exits 0, printing a one-line JSON summary on stdout.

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
from formation_control.ros import codec, health, parameters, runtime
from formation_control.ros.names import (
    CLOCK_TOPIC,
    EXIT_GRAPH_TIMEOUT,
    EXIT_OK,
    LEADER_NODE,
    LEADER_TOPIC,
    PLANT_NODE,
    RECORDER_NODE,
    SCENARIO_TOPIC,
    SUMMARY_PREFIX,
    follower_fqn,
    fqn,
    period_ns,
    robot_frame,
    robot_topic,
    run_topics,
)
from formation_control.ros.node import FormationNode
from formation_control.ros.parameters import ParamSpec
from formation_control.ros.qos import scenario_qos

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
        self._clock_pub = self.stream_publisher(ClockMsg, self.topic(CLOCK_TOPIC))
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
        for index, topic in enumerate(self._effort_topics):
            self.health.watch(topic)
            self.stream_subscription(JointState, self.topic(topic),
                                     lambda data, index=index: self._on_effort(index, data))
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
        """Return the endpoints the run needs: (``'publisher'``/``'subscription'``, topic, node).

        Nodes by fully qualified name (in this plant's fleet), topics as ``names`` has
        them (resolved in ``missing_endpoints``). The follower edges are the scenario's: follower i
        subscribes /robot_j/leader_estimate of each graph neighbour j, and /leader/state
        only if a_i0 > 0.
        """
        scn = self.scn
        fleet = self.fleet
        leader, recorder = f'{fleet}/{LEADER_NODE}', f'{fleet}/{RECORDER_NODE}'
        want: list[tuple[str, str, str]] = [
            ('subscription', CLOCK_TOPIC, leader),
            ('publisher', LEADER_TOPIC, leader),
        ]
        for rid in self.ids:
            me = fleet + follower_fqn(rid)
            want.append(('subscription', robot_topic(rid, 'pose'), me))
            want.append(('publisher', robot_topic(rid, 'wheel_effort'), me))
            want.append(('publisher', robot_topic(rid, 'leader_estimate'), me))
            for j in scn.neighbours_of(rid):
                want.append(('subscription', robot_topic(j, 'leader_estimate'), me))
            if scn.follower(rid).leader_link > 0:
                want.append(('subscription', LEADER_TOPIC, me))
        for node in self.clock_subscribers:
            want.append(('subscription', CLOCK_TOPIC, node))
        if self.wait_for_recorder:
            for topic in run_topics(scn):
                want.append(('subscription', topic, recorder))
        return want

    def missing_endpoints(self) -> list[str]:
        """Describe the expected endpoints not (yet) in the ROS graph."""
        seen: dict[tuple[str, str], set[str]] = {}
        missing = []
        for kind, topic, node in self.expected_endpoints():
            topic = self.resolved(topic)
            key = (kind, topic)
            if key not in seen:
                infos = (self.get_subscriptions_info_by_topic(topic) if kind == 'subscription'
                         else self.get_publishers_info_by_topic(topic))
                seen[key] = {fqn(info.node_name, info.node_namespace) for info in infos}
            if node not in seen[key]:
                missing.append(f'{kind} of node {node!r} on {topic}')
        return missing

    def _check(self) -> None:
        now = time.monotonic()
        if self.k < 0 and self._tick_timer is None:
            missing = self.missing_endpoints()
            if not missing:
                self._start(now)
            elif now - self._started_wait > self.graph_timeout:
                self.get_logger().error(
                    f'the ROS graph is incomplete after {self.graph_timeout} s; missing: '
                    + '; '.join(missing))
                self.exit_code = EXIT_GRAPH_TIMEOUT
            return
        if self.mode == 'lockstep' and self.exit_code is None:
            self._check_silent(now)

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
            self._truth_pubs[n].publish(self._truth_encoders[n].encode(t_ns, truth[n]))
            self._disturbance_pubs[n].publish(self._vector_encoder.encode(t_ns, disturbance[n]))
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
        k = self.k
        if k + 1 >= self.steps:
            self._finish()
            return
        self.truth = self._integrate()
        self._publish_step(k + 1)

    def _check_silent(self, now: float) -> None:
        if self.k < 0 or now - self._step_published_at < self.follower_timeout:
            return
        silent = sorted(self._awaited)
        if not silent:
            return
        for n in silent:
            self.live[n] = False
            self.timed_out[self.ids[n]] = self.k * self.period
        self._awaited.clear()
        self.get_logger().error(
            f'no wheel effort of step {self.k} from follower(s) '
            f'{[self.ids[n] for n in silent]} for {self.follower_timeout} s; no longer '
            'waiting for them (holding their last effort)')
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

    def _finish(self) -> None:
        wall = time.monotonic() - self._run_started
        sim = (self.steps - 1) * self.period
        summary = {
            'mode': self.mode,
            'steps': self.steps,
            'sim_s': sim,
            'wall_s': wall,
            'real_time_factor': sim / wall if wall > 0 else None,
            'robot_ids': self.ids,
            'deadline_misses': dict(zip(map(str, self.ids), self.deadline_misses, strict=True)),
            'dropped_efforts': dict(zip(map(str, self.ids), self.dropped, strict=True)),
            'not_waited_for': [rid for rid, live in zip(self.ids, self.live, strict=True)
                               if not live],
        }
        if self._latencies_ms:
            p50, p99 = np.percentile(self._latencies_ms, [50, 99])
            summary['latency_ms'] = {'p50': float(p50), 'p99': float(p99),
                                     'count': len(self._latencies_ms)}
        misses = ''
        if self.mode == 'realtime':
            misses = f', deadline misses {summary["deadline_misses"]}'
        self.get_logger().info(f'done: {self.steps} steps, {sim:.3f} s sim in {wall:.3f} s '
                               f'wall (real-time factor {sim / max(wall, 1e-9):.3g}){misses}')
        sys.stdout.write(SUMMARY_PREFIX + json.dumps(summary, sort_keys=True) + '\n')
        sys.stdout.flush()
        if self._tick_timer is not None:
            self._tick_timer.cancel()
        self._check_timer.cancel()
        self.summary = summary
        self.exit_code = EXIT_OK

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
        if given_up:
            message += f'; no longer waiting for follower(s) {given_up}'
        values: list[tuple[str, Any]] = [
            ('step', self.k), ('steps', self.steps), ('mode', self.mode), ('state', state),
            ('not_waited_for', given_up)]
        for rid, misses in zip(self.ids, self.deadline_misses, strict=True):
            values.append((f'deadline_misses:robot_{rid}', misses))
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
