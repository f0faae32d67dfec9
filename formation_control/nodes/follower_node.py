"""Follower node: one robot's estimator, observer and controller (a core ``Follower``).

Node ``follower`` in the robot's namespace ``[FLEET]/robot_<id>``. Inputs, only along the
graph's edges: its pose, leader/state if a_i0 > 0, robot_<j>/leader_estimate and its
robot_<j>/leader_estimate_age of each graph neighbour j (in its fleet). Outputs, stamped
``t_k``: wheel_effort, leader_estimate_age then leader_estimate (paired again by the
receiver, :mod:`~formation_control.ros.age_pairing`), cmd_vel, state_estimate,
disturbance_estimate; /diagnostics (1 Hz).

The node only moves messages: each input is decoded and handed to the follower's inbox
(:class:`~formation_control.core.inbox.Inbox`: validation, holding, which message step k
uses, staleness, information age; the engine uses the same rules), each step's inputs go
to the core :class:`~formation_control.core.follower.Follower`, its outputs are encoded
and published. Left here: wall-clock time and the graph (cmd_vel advertised once matched,
the lockstep waiting of :class:`~formation_control.ros.lockstep.Waiter`, the stall exit);
in realtime a step that ends over a period after its pose arrived is an overrun.

With a fault file (parameter ``faults``, :mod:`formation_control.core.faults`) the inputs
go through the fault model first. The gains (``gains.<section>.<name>``) may be set while it
runs: checked by validating the scenario they make, used from the next step, state kept.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, TimeReference

from formation_control.core import config, faults, inbox, model
from formation_control.core.follower import Follower, warm_up
from formation_control.core.inputs import Accepted, Dropped, Incoming
from formation_control.core.params import Scenario, with_overrides
from formation_control.core.plausible import Plausibility, team_reaches
from formation_control.ros import codec, health, lockstep, parameters, runtime
from formation_control.ros.age_pairing import AgePairs
from formation_control.ros.follower_params import (
    LEADER_LINK,
    NEIGHBOUR_IDS,
    ROBOT_ID,
    declare_robot,
)
from formation_control.ros.names import (
    FOLLOWER_NODE,
    FOLLOWER_SUMMARY_PREFIX,
    FRAME_ID,
    LEADER_CHILD_FRAME,
    LEADER_TOPIC,
    PLANT_NODE,
    body_frame,
    estimate_age_topic,
    estimate_topic,
    follower_fqn,
    input_publishers,
    period_ns,
    robot_frame,
    robot_topic,
)
from formation_control.ros.node import FormationNode
from formation_control.ros.parameters import ParamSpec
from formation_control.ros.qos import (
    estimate_input_qos,
    estimate_qos,
    input_qos,
    step_input_depth,
)

#: How often the lockstep timeouts are checked [s] (wall).
CHECK_PERIOD_S = 0.1

#: Positive numbers that may be changed while running (sim or wall seconds).
TUNABLE = {spec.name: spec for spec in (
    ParamSpec('neighbour_timeout', 1.0, 'lockstep: wall seconds after which a silent '
              'neighbour or leader is no longer waited for (keep it below the plant\'s '
              'follower_timeout)', config.positive),
    ParamSpec('stale_after', inbox.STALE_AFTER_S, 'sim seconds after which a leader state '
              'or neighbour estimate is too old to use', config.positive),
    ParamSpec('cutoff_after', inbox.CUTOFF_AFTER_S, 'sim seconds without information from '
              'the leader (directly or through neighbours) after which the follower reports '
              'itself cut off (WARN)', config.positive),
    ParamSpec('future_tolerance', 1.0, 'sim seconds a stamp may be ahead (later: future_stamp; '
              f'lockstep inputs: {inbox.LOCKSTEP_HOLD_STEPS} steps ahead)', config.positive),
    lockstep.stall_timeout('the follower ends (the plant or every input gone)'),
)}
FAULTS = ParamSpec('faults', '', 'fault injection: network fault file applied to what this '
                   'follower receives (formation_control.core.faults); empty: none',
                   config.string, read_only=True)
CRASH_AT_STEP = ParamSpec('crash_at_step', -1, 'test hook: raise an exception at this step, '
                          'as a crash would (-1: never)', config.integer, read_only=True)
RELIABILITY = parameters.estimate_reliability('QoS of the leader_estimate topics: '
                                              'reliable | best_effort')
#: Every parameter of the follower but the gains (``--help``).
PARAMETERS = (parameters.SCENARIO, parameters.MODE, ROBOT_ID, NEIGHBOUR_IDS, LEADER_LINK,
              *TUNABLE.values(), FAULTS, RELIABILITY, CRASH_AT_STEP)


class FollowerNode(FormationNode):
    """One follower: hands its inputs to its inbox, steps its core ``Follower``."""

    robot_namespace = True

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters; create the subscriptions (graph edges) and topics."""
        super().__init__(FOLLOWER_NODE, **kwargs)
        self.clock_from_steps()              # the time of its newest pose
        self.default_use_sim_time(True)
        scn, self.robot_id, self.neighbour_ids = declare_robot(self, self.declare_scenario())
        self.mode = self.declare(parameters.MODE)
        for name, spec in TUNABLE.items():
            setattr(self, name, self.declare(spec))
        fault_file = self.declare(FAULTS)
        reliability = self.declare(RELIABILITY)
        self.crash_at_step = self.declare(CRASH_AT_STEP)

        model = (faults.load_faults(fault_file, scn) if fault_file
                 else faults.FaultModel.none(scn.scenario.control_period, scn.scenario.seed))
        warm_up(scn, self.robot_id)
        self.follower = Follower(scn, self.robot_id)
        self.linked = self.follower.linked
        self.period = scn.scenario.control_period
        self.period_ns = period_ns(self.period)
        self.inbox = inbox.Inbox(model, self.robot_id, self.neighbour_ids, self.linked,
                                 self.period, self.mode == 'lockstep', FRAME_ID,
                                 LEADER_CHILD_FRAME, self.stale_after,
                                 Plausibility(team_reaches(scn), self.period))
        self.step_gaps = self.overruns = 0
        self._step_ms_max = self._step_ms_sum = 0.0
        self._steps_done = self.gain_updates = self._resets_logged = 0
        self._implausible_reported = 0       # refusals already in a WARN status
        self._degraded: tuple = ()
        self.ready = False                   # matched on every edge; cmd_vel advertised
        self._cmd_pub: Any = None
        self._summarised = False
        self.waiter = lockstep.Waiter(self, self.inbox, self._step,
                                      lambda s: self.resolved(self._topic(s)))
        self._inputs = lockstep.HeldInputs(self, {
            source: link.fates.faults.wall_delay_s for source, link in self.inbox.links()
            if link.fates.faults.wall_delay_s > 0}, self._offer)
        self._ages = AgePairs(self._inputs.receive, lambda: self.neighbour_timeout)
        rid = self.robot_id
        self._effort_encoder = codec.WheelEffortEncoder()
        self._estimate_encoder = codec.OdometryEncoder(LEADER_CHILD_FRAME)
        self._age_encoder = codec.AgeEncoder()
        self._state_encoder = codec.OdometryEncoder(robot_frame(rid))
        self._twist_encoder = codec.TwistEncoder(body_frame(rid))
        self._vector_encoder = codec.Vector3Encoder()
        depth = step_input_depth(self.mode)
        qos = estimate_input_qos(reliability, depth)
        own = partial(self.robot_topic, rid)
        self._effort_pub = self.stream_publisher(JointState, own('wheel_effort'))
        self._estimate_pub = self.stream_publisher(Odometry, own('leader_estimate'),
                                                   qos=estimate_qos(reliability))
        self._age_pub = self.stream_publisher(TimeReference, own('leader_estimate_age'),
                                              qos=estimate_qos(reliability))
        self._state_pub = self.stream_publisher(Odometry, own('state_estimate'))
        self._disturbance_pub = self.stream_publisher(Vector3Stamped, own('disturbance_estimate'))
        self.pose_topic = robot_topic(rid, 'pose')
        self.health = health.Health(self, robot_frame(rid), self._status)
        self.health.watch(self.pose_topic)
        self.stream_subscription(PoseStamped, own('pose'), self.on_pose, input_qos(depth))
        fleet, expected = self.fleet, input_publishers([rid, *self.neighbour_ids])
        for topic in [self.pose_topic, *map(estimate_topic, self.neighbour_ids),
                      *map(estimate_age_topic, self.neighbour_ids),
                      *([LEADER_TOPIC] if self.linked else [])]:
            self.health.expect(self.resolved(topic), fleet + expected[topic])
        readers = [fleet + follower_fqn(j) for j in scn.robot_ids if rid in scn.neighbours_of(j)]
        self._readers = [(self._effort_pub, [f'{fleet}/{PLANT_NODE}']),
                         (self._estimate_pub, readers), (self._age_pub, readers)]
        if self.linked:
            self.health.watch(LEADER_TOPIC)
            self.stream_subscription(Odometry, self.topic(LEADER_TOPIC), self.on_leader,
                                     input_qos(depth))
        for j in self.neighbour_ids:
            self.health.watch(estimate_topic(j))
            self.stream_subscription(Odometry, self.topic(estimate_topic(j)),
                                     lambda msg, j=j: self.on_neighbour(j, msg), qos=qos)
            self.stream_subscription(TimeReference, self.topic(estimate_age_topic(j)),
                                     lambda msg, j=j: self.on_neighbour_age(j, msg), qos=qos)
        self.when_matched(self._readers, self._start)
        self.steady_timer(CHECK_PERIOD_S, self._check_progress)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        active = ' with network faults' if model.active else ''
        self.get_logger().info(
            f'{self.mode} follower {rid}: leader link {self.follower.leader_link}, '
            f'neighbours {self.neighbour_ids}{active}')

    def _start(self) -> None:
        """Advertise cmd_vel, the plant's sign: every reader of this follower is matched."""
        self.ready = True
        self._cmd_pub = self.stream_publisher(TwistStamped,
                                              self.robot_topic(self.robot_id, 'cmd_vel'))
        self.get_logger().info('matched on every edge; cmd_vel advertised')

    @property
    def step_index(self) -> int:
        """Last step computed (-1 before step 0)."""
        return self.follower.step_index

    # -- inputs -------------------------------------------------------------------------------
    def _reference_step(self) -> int:
        """Return the node's current step: its newest pose (its sim clock), or its last step."""
        return max(self.inbox.newest_pose, self.step_index)

    def _future_steps(self) -> int:
        return int(round(self.future_tolerance / self.period))

    def _counted(self, topic: str, verdict: Accepted | Dropped) -> bool:
        """Count a dropped message (and log it, rate-limited); return whether it was kept."""
        if isinstance(verdict, Dropped):
            detail = (f'step {verdict.step} at step {self.step_index}'
                      if verdict.cause == 'stale' else '')
            self.health.drop(verdict.cause, topic, detail)
            return False
        return True

    def on_pose(self, data: bytes) -> None:
        """Take a serialised PoseStamped of this robot."""
        self.health.input(self.pose_topic)
        rebased = self.inbox.rebased
        verdict = self.inbox.offer_pose(codec.decode_pose_input(data, self.period_ns),
                                        self._reference_step(), self._future_steps())
        if not self._counted(self.pose_topic, verdict):
            return
        assert isinstance(verdict, Accepted)
        if self.inbox.rebased > rebased:
            self.get_logger().error(f'step {self.step_index}: the plant has gone on to step '
                                    f'{verdict.step} without this follower (frozen or cut '
                                    'off: poses in a row far ahead); taking its clock')
        self.advance_clock(verdict.step * self.period_ns)     # a newer pose than any before
        if self.mode == 'realtime':
            self._realtime_step(verdict.step, verdict.values)
            return
        self.waiter.pose(verdict.step)

    def _offer(self, source: int, topic: str, data: bytes, info: float = 0.0) -> None:
        """Hand a leader state or neighbour estimate (age ``info``) to the inbox; step."""
        self.health.input(topic)
        message: Incoming | None = codec.decode_odometry_input(data, self.period_ns)
        if message is not None:
            message = message._replace(info=info)
        verdict = self.inbox.offer(source, message, self._reference_step(),
                                   self._future_steps())
        if not self._counted(topic, verdict):
            return
        if self.waiter.heard_again(source):
            what = 'the leader' if source == faults.LEADER else f'neighbour {source}'
            self.get_logger().warn(f'{what} is back at step {verdict.step}')
        if self.mode == 'lockstep':
            self.waiter.run()

    def on_leader(self, data: bytes) -> None:
        """Take a serialised /leader/state (linked followers only)."""
        self._inputs.receive(faults.LEADER, LEADER_TOPIC, data)

    def on_neighbour(self, j: int, data: bytes) -> None:
        """Take a serialised /robot_j/leader_estimate of graph neighbour j (waits for its age)."""
        self._ages.estimate(j, estimate_topic(j), data)

    def on_neighbour_age(self, j: int, data: bytes) -> None:
        """Take a serialised /robot_j/leader_estimate_age of graph neighbour j."""
        if not self._ages.age(j, data):
            self.health.drop('malformed', estimate_age_topic(j))

    # -- lockstep -----------------------------------------------------------------------------
    def _check_progress(self) -> None:
        """Give up on awaited sources that are gone or silent; end a stalled run."""
        self._ages.release()
        if self.mode == 'lockstep' and self.waiter.check(self.neighbour_timeout):
            self._publish_if_changed()
        self.check_stall(self.stall_timeout, f'no step after step {self.step_index} (no '
                         'pose from the plant)')

    # -- realtime -----------------------------------------------------------------------------
    def _realtime_step(self, k: int, pose: np.ndarray) -> None:
        arrived = time.monotonic()
        self._step(k, self.inbox.realtime_inputs(k, pose))
        if time.monotonic() - arrived > self.period:
            self.overruns += 1         # finished after the plant's next tick: too late

    # -- outputs ------------------------------------------------------------------------------
    def _step(self, k: int, selection: inbox.Selection) -> None:
        if k == self.crash_at_step:
            raise RuntimeError(f'follower {self.robot_id}: crash_at_step={k} (an injected '
                               'crash, a test hook)')
        started = time.perf_counter()
        self.progressed()
        if k > self.step_index + 1 and self.step_index >= 0:
            self.step_gaps += k - self.step_index - 1   # poses lost: the core predicts
        ages = self.inbox.commit(k, selection)
        out = self.follower.step(k, selection.pose, selection.leader,
                                 {j: h.value for j, h in selection.heard.items()},
                                 neighbour_ages=ages)
        if self.follower.resets > self._resets_logged:
            self._resets_logged = self.follower.resets
            self.get_logger().error(f'step {k}: the state went non-finite; starting again from '
                                    f'the next pose ({self._resets_logged} time(s) so far)')
        t_ns = k * self.period_ns
        # the effort first: the plant advances on it while the rest goes out
        self._effort_pub.publish(self._effort_encoder.encode(t_ns, out.effort))
        # the age first: a neighbour holds the estimate until its age is there
        self._age_pub.publish(self._age_encoder.encode(t_ns, self.inbox.info_age))
        self._estimate_pub.publish(self._estimate_encoder.encode(t_ns, out.leader_estimate))
        # inspection topics: encoded only while read (and over the first steps)
        if self._cmd_pub is not None and self.read_at(self._cmd_pub, k):
            self._cmd_pub.publish(self._twist_encoder.encode(t_ns, out.cmd))
        if self.read_at(self._state_pub, k):
            self._state_pub.publish(self._state_encoder.encode(t_ns, out.state_estimate))
        if self.read_at(self._disturbance_pub, k):
            self._disturbance_pub.publish(self._vector_encoder.encode(
                t_ns, out.disturbance_estimate))
        elapsed = (time.perf_counter() - started) * 1e3
        self._steps_done += 1
        self._step_ms_sum += elapsed
        self._step_ms_max = max(self._step_ms_max, elapsed)
        self._publish_if_changed()

    def _publish_if_changed(self) -> None:
        """Publish the status at once when the follower becomes degraded or recovers."""
        silent, leader_silent = self.inbox.silence()
        degraded = (tuple(silent), leader_silent, self.inbox.info_age > self.cutoff_after)
        if degraded != self._degraded:
            self._degraded = degraded
            self.health.publish()

    # -- parameters ---------------------------------------------------------------------------
    def _changes(self, params: list[Parameter]) -> tuple[Scenario | None, dict[str, float]]:
        """Check parameters being set: (the scenario with new gains, or None; new tunables)."""
        gains = {p.name: p.value for p in params if p.name.startswith('gains.')}
        tunables = parameters.check_changes(TUNABLE, params)
        scn = with_overrides(self.follower.scenario, gains) if gains else None
        return scn, tunables

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """On-set: refuse gains the scenario's validation refuses, and bad tunables."""
        return parameters.verdict(lambda: self._changes(params))

    def _apply_parameters(self, params: list[Parameter]) -> None:
        """Post-set: the new gains from the next step on (the state is kept), tunables."""
        scn, tunables = self._changes(params)
        if scn is not None:
            # the core reads its gains from the scenario at every step
            self.follower.scenario = scn
            if self.inbox.plausibility is not None:
                # the neighbours' reach assumes they run our gains (one params file)
                self.inbox.plausibility.reaches = team_reaches(scn)
            self.gain_updates += 1
            self.get_logger().info(f'gains set at step {self.step_index}: ' + ', '.join(
                f'{p.name}={p.value}' for p in params if p.name.startswith('gains.')))
        for name, value in tunables.items():
            setattr(self, name, value)
        self.inbox.stale_after = self.stale_after

    # -- health -------------------------------------------------------------------------------
    def _topic(self, source: int) -> str:
        return LEADER_TOPIC if source == faults.LEADER else estimate_topic(source)

    def _status(self) -> tuple[bytes, str, list[tuple[str, Any]]]:
        """Level, message and values of this follower's /diagnostics status."""
        reasons = []
        silent, leader_silent = self.inbox.silence()
        if leader_silent:
            reasons.append('the leader is silent')
        if silent:
            gone = sorted(j for j in silent if j in self.waiter.gone)
            reasons.append(f'neighbour(s) {silent} silent: left out of the consensus'
                           + (f' ({gone} left the graph)' if gone else ''))
        implausible = self.health.drops.get('implausible', 0)
        if implausible > self._implausible_reported:
            reasons.append(f'{implausible - self._implausible_reported} implausible input(s) '
                           'refused (moved faster than the leader or an estimate can)')
            self._implausible_reported = implausible
        info_age = self.inbox.info_age
        cut_off = info_age > self.cutoff_after
        if cut_off:
            reasons.append(f'cut off from the leader: driving on its prediction '
                           f'({info_age:.2f} s since its estimate was tied to the leader)')
        level = health.WARN if reasons else health.OK
        if not self.ready:
            message = 'waiting for its readers to match'
        elif self.step_index < 0:
            message = 'waiting for step 0'
        else:
            message = '; '.join(reasons) if reasons else f'ok at step {self.step_index}'
        values: list[tuple[str, Any]] = [
            ('robot_id', self.robot_id), ('mode', self.mode), ('step', self.step_index),
            ('linked', self.linked), ('neighbours', self.neighbour_ids),
            ('silent_neighbours', silent), ('leader_silent', leader_silent),
            ('gone', sorted(map(lockstep.source_name, self.waiter.gone))),
            ('cut_off', cut_off), ('leader_info_age_s', info_age),
            ('overruns', self.overruns), ('skipped_steps', self.step_gaps),
            ('step_time_ms_max', self._step_ms_max),
            ('step_time_ms_mean', self._step_ms_sum / max(self._steps_done, 1)),
            ('gain_updates', self.gain_updates), ('state_resets', self.follower.resets),
        ]
        for source, link in self.inbox.links():
            topic = self._topic(source)
            age = self.inbox.source_age(link)
            values.append((f'age_s:{topic}', 'none' if age is None else age))
            wall = self.health.wall_age(topic)
            values.append((f'wall_age_s:{topic}', 'none' if wall is None else wall))
            values.append((f'left_out_steps:{topic}', self.inbox.left_out.get(source, 0)))
            values.append((f'injected_drops:{topic}', link.injected))
        return level, message, values

    def close(self) -> None:
        """Log what was dropped, left out or skipped; print the one-line JSON summary."""
        if not self._summarised:                     # close() may come twice
            self._summarised = True
            lockstep.print_summary(FOLLOWER_SUMMARY_PREFIX, {
                'robot_id': self.robot_id, 'step': self.step_index, 'gone': sorted(map(
                    lockstep.source_name, self.waiter.gone)), 'left_out': {
                    self._topic(source): n for source, n in self.inbox.left_out.items() if n}})
        counts: dict[str, Any] = {f'dropped ({cause})': n
                                  for cause, n in self.health.drops.items() if n}
        if self.step_gaps:
            counts['missing poses skipped'] = self.step_gaps
        if self.overruns:
            counts['overruns'] = self.overruns
        injected = {self._topic(source): link.injected
                    for source, link in self.inbox.links() if link.injected}
        if injected:
            counts['messages dropped by the fault model'] = injected
        if counts and self.context.ok():
            self.get_logger().warn(f'follower {self.robot_id}: {counts}')
            self.health.drops = dict.fromkeys(self.health.drops, 0)
            self.step_gaps = self.overruns = 0
            for _, link in self.inbox.links():
                link.injected = 0


def main(args: list[str] | None = None) -> int:
    """Run the follower node; return its exit status."""
    if runtime.printed_usage(args, lambda: parameters.usage(
            'follower_node', FOLLOWER_NODE, __doc__, PARAMETERS, parameters.gains_usage())):
        return 0
    # one robot's observer prediction per step: the interpreted RK4 loop (~0.1 ms) spares
    # the process numba and llvmlite (~100 MB and 0.2 s of imports)
    model.use_kernel('interpreted')
    return runtime.run_node(FollowerNode, args, FOLLOWER_NODE)


if __name__ == '__main__':
    raise SystemExit(main())
