"""Follower node: one robot's estimator, observer and controller (a core ``Follower``).

Node ``follower`` in the robot's namespace ``/robot_<id>``. Inputs, only along the
graph's edges: its own measured pose (/robot_<id>/pose), /leader/state if a_i0 > 0, and
/robot_<j>/leader_estimate of each graph neighbour j. Outputs, all stamped ``t_k``:
wheel_effort, leader_estimate, cmd_vel, state_estimate, disturbance_estimate; and its
health on /diagnostics (:mod:`formation_control.nodes.health`, 1 Hz wall).

- lockstep: messages are buffered by stamp; step k is computed exactly when the node holds
  pose k, leader state k (if linked) and every neighbour's estimate of step k-1 (none at
  k = 0), which is what ``core.engine.run`` feeds its followers. A neighbour (or the
  leader) silent for ``neighbour_timeout`` wall seconds is no longer waited for; it is
  left out of the consensus until it is heard again.
- realtime: step k is computed on the arrival of pose k with the newest leader state and
  neighbour estimates at hand (a step may skip ahead when poses were lost); one older than
  ``stale_after`` seconds of sim time is left out of the consensus (and counted).

With a fault file (parameter ``faults``, :mod:`formation_control.faults`) the inputs go
through the fault model first: a neighbour estimate the model drops or delays is not
waited for; the newest usable one is used with its age (the core carries it forward), or
the neighbour is left out of that step. Every input is validated before it is buffered
(``common.check_input``): malformed, non-finite, implausible, wrongly framed, out-of-order,
far-future and stale messages are dropped, counted by cause and logged with a rate limit;
they never reach the math.

The gains (``gains.<section>.<name>``) can be set while the node runs: a new value is
checked by validating the scenario it makes (refused with the ConfigError's reason) and
takes effect from the next step; the follower's state is kept.
"""

from __future__ import annotations

import dataclasses
import re
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter

from formation_control import faults
from formation_control.core.follower import Follower, FollowerOutput
from formation_control.core.params import ConfigError, Scenario
from formation_control.nodes import common, health
from formation_control.nodes.common import (
    FOLLOWER_NODE,
    LEADER_CHILD_FRAME,
    LEADER_TOPIC,
    FormationNode,
    robot_topic,
    to_float,
    to_int,
    to_int_list,
    to_str,
)

#: How often the lockstep timeouts are checked [s] (wall).
CHECK_PERIOD_S = 0.1

#: Parameters that are only read at start: setting one while the node runs is refused.
READ_ONLY = ('robot_id', 'neighbour_ids', 'leader_link', 'faults', 'estimate_reliability',
             'crash_at_step')
#: Positive numbers that may be changed while running (sim or wall seconds).
TUNABLE = ('neighbour_timeout', 'stale_after', 'cutoff_after', 'future_tolerance')


def configure(node: FormationNode, scn: Scenario) -> tuple[Scenario, int, list[int]]:
    """Declare the follower's parameters; return (scenario with overrides, id, neighbours).

    ``leader_link`` and the gains ``gains.<section>.<name>`` default to the scenario's
    values; overrides build a modified scenario that is validated again (ConfigError).
    """
    namespace_id = _id_of_namespace(node.get_namespace())
    robot_id = to_int('robot_id', node.parameter(
        'robot_id', namespace_id if namespace_id is not None else 0,
        'id of this follower in the scenario (default: from the namespace /robot_<id>)',
        read_only=True))
    if robot_id == 0:
        raise ConfigError('robot_id', 'required parameter missing: the follower id '
                          f'(one of {scn.robot_ids}); -p robot_id:=N or namespace /robot_N')
    spec = scn.follower(robot_id)
    if namespace_id is not None and namespace_id != robot_id:
        raise ConfigError('robot_id', f'{robot_id} but the node runs in namespace '
                          f'{node.get_namespace()}')
    if namespace_id is None:
        node.get_logger().warn(
            f'running outside the robot namespace: start with -r __ns:='
            f'{common.follower_namespace(robot_id)} so that the plant finds this follower')

    graph_neighbours = scn.neighbours_of(robot_id)
    neighbour_ids = to_int_list('neighbour_ids', node.parameter(
        'neighbour_ids', list(graph_neighbours),
        'graph neighbours whose leader estimates this follower subscribes to', read_only=True))
    for j in neighbour_ids:
        if j not in graph_neighbours:
            raise ConfigError('neighbour_ids', f'robot {j} is not a graph neighbour of robot '
                              f'{robot_id} (a_ij = 0); neighbours are {list(graph_neighbours)}')
    if len(set(neighbour_ids)) != len(neighbour_ids):
        raise ConfigError('neighbour_ids', f'duplicate ids in {neighbour_ids}')

    changed: list[str] = []
    link = to_float('leader_link', node.parameter(
        'leader_link', float(spec.leader_link), 'weight a_i0 of the link to the leader',
        read_only=True))
    sections: dict[str, Any] = {}
    if link != spec.leader_link:
        changed.append(f'leader_link={link}')
        sections['followers'] = tuple(dataclasses.replace(f, leader_link=link)
                                      if f.id == robot_id else f for f in scn.followers)
    groups = {}
    for section in dataclasses.fields(scn.gains):
        group = getattr(scn.gains, section.name)
        values = {}
        for f in dataclasses.fields(group):
            key = f'gains.{section.name}.{f.name}'
            default = float(getattr(group, f.name))
            value = to_float(key, node.parameter(
                key, default, f'{section.name} gain {f.name} (may be set while running)'))
            if value != default:
                values[f.name] = value
                changed.append(f'{key}={value}')
        if values:
            groups[section.name] = dataclasses.replace(group, **values)
    if groups:
        sections['gains'] = dataclasses.replace(scn.gains, **groups)
    if sections:
        try:
            scn = scn.replace(**sections)
        except ConfigError as exc:
            raise ConfigError(exc.key, f'{exc.reason} (with the parameter overrides '
                              f'{", ".join(changed)})') from None
        node.get_logger().info(f'parameter overrides: {", ".join(changed)}')
    return scn, robot_id, neighbour_ids


def with_gains(scn: Scenario, changes: dict[str, float]) -> Scenario:
    """Return ``scn`` with gains ``{'gains.<section>.<name>': value}`` replaced, validated.

    Raises ConfigError naming the key (an unknown gain, a wrong type, or a value the
    scenario's validation refuses, e.g. a negative gain or a non-Hurwitz observer).
    """
    groups: dict[str, dict[str, float]] = {}
    for key, value in changes.items():
        parts = key.split('.')
        if len(parts) != 3 or parts[0] != 'gains' or \
                not hasattr(scn.gains, parts[1]) or \
                not hasattr(getattr(scn.gains, parts[1]), parts[2]):
            raise ConfigError(key, 'no such gain')
        groups.setdefault(parts[1], {})[parts[2]] = to_float(key, value)
    replaced = {name: dataclasses.replace(getattr(scn.gains, name), **values)
                for name, values in groups.items()}
    try:
        return scn.replace(gains=dataclasses.replace(scn.gains, **replaced))
    except ConfigError as exc:
        if exc.key in changes:
            raise
        # a condition on several keys (e.g. the observer's poles): name what was set too
        raise ConfigError(exc.key, f'{exc.reason} (setting {", ".join(changes)})') from None


def warm_up(scn: Scenario, robot_id: int) -> None:
    """Run two steps of a throwaway ``Follower`` before joining the graph.

    The core compiles some loops (numba) on first use; compiling during step 1 of the run
    would look like a silent follower to its neighbours and to the plant.
    """
    follower = Follower(scn, robot_id)
    pose = np.array(scn.follower(robot_id).initial_pose, dtype=float)
    leader = np.zeros(5) if follower.linked else None
    for k in range(2):
        follower.step(k, pose, leader, {})


def _id_of_namespace(namespace: str) -> int | None:
    match = re.fullmatch(r'/robot_(\d+)', namespace)
    return int(match.group(1)) if match else None


class FollowerNode(FormationNode):
    """One follower: validates and buffers its inputs, steps its core ``Follower``."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the parameters and create the subscriptions (graph edges) and topics."""
        super().__init__(FOLLOWER_NODE, **kwargs)
        self.default_use_sim_time(True)
        scn, self.robot_id, self.neighbour_ids = configure(self, self.scenario_parameter())
        self.mode = self.mode_parameter()
        self.neighbour_timeout = self._positive('neighbour_timeout', 1.0, 'lockstep: wall '
                                                'seconds after which a silent neighbour or '
                                                'leader is no longer waited for (keep it '
                                                'below the plant\'s follower_timeout)')
        self.stale_after = self._positive('stale_after', 0.5, 'sim seconds after which a '
                                          'leader state or neighbour estimate is too old '
                                          'to use')
        self.cutoff_after = self._positive('cutoff_after', 0.5, 'sim seconds without '
                                           'information from the leader (directly or '
                                           'through neighbours) after which the follower '
                                           'reports itself cut off (WARN)')
        self.future_tolerance = self._positive('future_tolerance', 1.0, 'sim seconds a '
                                               'stamp may be ahead of the node\'s sim time '
                                               '(later: dropped as future_stamp)')
        fault_file = to_str('faults', self.parameter(
            'faults', '', 'fault injection: network fault file applied to what this '
            'follower receives (formation_control.faults); empty: none', read_only=True))
        reliability = self.estimate_reliability('QoS of the leader_estimate topics: '
                                                'reliable | best_effort')
        self.crash_at_step = to_int('crash_at_step', self.parameter(
            'crash_at_step', -1, 'test hook: raise an exception at this step, as a crash '
            'would (-1: never)', read_only=True))

        model = (faults.load_faults(fault_file, scn) if fault_file
                 else faults.FaultModel.none(scn.scenario.control_period, scn.scenario.seed))
        warm_up(scn, self.robot_id)
        self.follower = Follower(scn, self.robot_id)
        self.linked = self.follower.linked
        self.period = scn.scenario.control_period
        self.period_ns = common.period_ns_of(scn)
        rid = self.robot_id
        self.links = {j: model.link(j, rid, lag=1) for j in self.neighbour_ids}
        self.leader_in = model.link(faults.LEADER, rid, lag=0) if self.linked else None
        self._poses: dict[int, np.ndarray] = {}
        self.newest_pose = -1
        self.silent: set[int] = set()       # lockstep: neighbours no longer waited for
        self.leader_silent = False          # lockstep: the leader is no longer waited for
        self.left_out: dict[str, int] = {}  # source -> steps computed without it
        self._left_out_last: set[str] = set()
        self.info_age = 0.0                 # sim s since the estimate was tied to the leader
        self._pose_arrived = time.monotonic()
        self.step_gaps = 0
        self.overruns = 0
        self._schedule: float | None = None  # realtime: wall time of step 0, estimated
        self._step_ms_max = 0.0
        self._step_ms_sum = 0.0
        self._steps_done = 0
        self.gain_updates = 0
        self._degraded: tuple = ()

        self._effort_encoder = common.WheelEffortEncoder()
        self._estimate_encoder = common.OdometryEncoder(LEADER_CHILD_FRAME)
        self._state_encoder = common.OdometryEncoder(f'robot_{rid}')
        self._twist_encoder = common.TwistEncoder()
        self._vector_encoder = common.Vector3Encoder()
        estimate_qos = common.estimate_qos(reliability)
        self._effort_pub = self.stream_publisher(common.JointState,
                                                 robot_topic(rid, 'wheel_effort'))
        self._estimate_pub = self.stream_publisher(Odometry, robot_topic(rid, 'leader_estimate'),
                                                   qos=estimate_qos)
        self._cmd_pub = self.stream_publisher(common.TwistStamped, robot_topic(rid, 'cmd_vel'))
        self._state_pub = self.stream_publisher(Odometry, robot_topic(rid, 'state_estimate'))
        self._disturbance_pub = self.stream_publisher(
            common.Vector3Stamped, robot_topic(rid, 'disturbance_estimate'))
        self.pose_topic = robot_topic(rid, 'pose')
        self.health = health.Health(self, f'robot_{rid}', self._status)
        self.health.watch(self.pose_topic)
        self.stream_subscription(PoseStamped, self.pose_topic, self.on_pose)
        if self.linked:
            self.health.watch(LEADER_TOPIC)
            self.stream_subscription(Odometry, LEADER_TOPIC, self.on_leader)
        for j in self.neighbour_ids:
            self.health.watch(robot_topic(j, 'leader_estimate'))
            self.stream_subscription(Odometry, robot_topic(j, 'leader_estimate'),
                                     lambda msg, j=j: self.on_neighbour(j, msg),
                                     qos=estimate_qos)
        if self.mode == 'lockstep':
            self.steady_timer(CHECK_PERIOD_S, self._check_silent)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        active = ' with network faults' if model.active else ''
        self.get_logger().info(
            f'{self.mode} follower {rid}: leader link {self.follower.leader_link}, '
            f'neighbours {self.neighbour_ids}{active}')

    def _positive(self, name: str, default: float, description: str) -> float:
        value = to_float(name, self.parameter(name, default, description))
        if value <= 0:
            raise ConfigError(name, f'must be positive, got {value}')
        return value

    @property
    def max_age(self) -> int:
        """``stale_after`` in steps: the oldest estimate (and leader state) still used."""
        return max(1, int(round(self.stale_after / self.period)))

    @property
    def step_index(self) -> int:
        """Last step computed (-1 before step 0)."""
        return self.follower.step_index

    # -- inputs ----------------------------------------------------------------------------
    def _reference_step(self) -> int:
        """Return the node's current step: its sim clock, or its newest pose if later."""
        now = common.step_of(self.get_clock().now().nanoseconds, self.period_ns)
        return max(now, self.newest_pose, self.step_index)

    def _accept(self, source: str, decoded: Any, child: str | None, newest: int
                ) -> tuple[int, np.ndarray, float] | None:
        """Validate one input; count and log a drop; return (step, values, info) or None."""
        self.health.input(source)
        future = int(round(self.future_tolerance / self.period))
        result = common.check_input(decoded, self.period_ns, child, newest,
                                    self._reference_step(), future)
        if isinstance(result, str):
            self.health.drop(result, source)
            return None
        return result

    def on_pose(self, data: bytes) -> None:
        """Take a serialised PoseStamped of this robot."""
        accepted = self._accept(self.pose_topic, common.decode_pose_input(data), None,
                                max(self.newest_pose, self.step_index))
        if accepted is None:
            return
        k, pose, _ = accepted
        self.newest_pose = k
        if self.mode == 'realtime':
            self._realtime_step(k, pose)
            return
        if k == self.step_index + 1:
            self._pose_arrived = time.monotonic()
        self._poses[k] = pose
        self._lockstep_steps()

    def _accept_estimate(self, topic: str, link: faults.Link, data: bytes
                         ) -> tuple[int, np.ndarray, float] | None:
        """Decode and validate a leader state or estimate; None if it was dropped.

        Besides ``_accept``'s checks, a message older than ``max_age`` steps is stale.
        """
        accepted = self._accept(topic, common.decode_odometry_input(data),
                                LEADER_CHILD_FRAME, link.newest)
        if accepted is None:
            return None
        k = accepted[0]
        if k < self.step_index - self.max_age:
            link.newest = k
            self.health.drop('stale', topic, f'step {k} at step {self.step_index}')
            return None
        return accepted

    def on_leader(self, data: bytes) -> None:
        """Take a serialised /leader/state (linked followers only)."""
        link = self.leader_in
        accepted = self._accept_estimate(LEADER_TOPIC, link, data)
        if accepted is None:
            return
        k, state, _ = accepted
        link.receive(k, state, 0.0)
        if self.leader_silent:
            self.leader_silent = False
            self.get_logger().warn(f'the leader is back at step {k}')
        if self.mode == 'lockstep':
            self._lockstep_steps()

    def on_neighbour(self, j: int, data: bytes) -> None:
        """Take a serialised /robot_j/leader_estimate of graph neighbour j."""
        topic = robot_topic(j, 'leader_estimate')
        link = self.links[j]
        accepted = self._accept_estimate(topic, link, data)
        if accepted is None:
            return
        k, estimate, info = accepted
        link.receive(k, estimate, info)
        if j in self.silent:
            self.silent.discard(j)
            self.get_logger().warn(f'neighbour {j} is back at step {k}')
        if self.mode == 'lockstep':
            self._lockstep_steps()

    # -- lockstep --------------------------------------------------------------------------
    def _lockstep_inputs(self, k: int) -> tuple[np.ndarray, np.ndarray | None,
                                                dict[int, tuple[np.ndarray, int, float]],
                                                list[str]] | None:
        """Return the inputs of step k and what is still awaited; None without pose k.

        Neighbour inputs are ``j -> (estimate, its step, its information age)``.
        """
        pose = self._poses.get(k)
        if pose is None:
            return None
        awaited = []
        leader = None
        if self.leader_in is not None and self.leader_in.wanted(k, 0) == k:
            got = self.leader_in.get(k)
            if got is not None:
                leader = got[0]
            elif not self.leader_silent:
                awaited.append('leader')
        heard: dict[int, tuple[np.ndarray, int, float]] = {}
        for j, link in self.links.items():
            m = link.wanted(k, self.max_age)
            if m is None:
                continue                  # the model lets nothing through: left out
            got = link.get(m)
            if got is not None:
                heard[j] = (got[0], m, got[1])
            elif j in self.silent:
                newest = link.take(k, self.max_age)
                if newest is not None:
                    heard[j] = (newest[1], newest[0], newest[2])
            else:
                awaited.append(str(j))
        return pose, leader, heard, awaited

    def _lockstep_steps(self) -> None:
        while True:
            k = self.step_index + 1
            inputs = self._lockstep_inputs(k)
            if inputs is None or inputs[3]:
                return
            pose, leader, heard, _ = inputs
            self._step(k, pose, leader, heard)
            for step in [s for s in self._poses if s <= k]:
                del self._poses[step]
            if k + 1 in self._poses:
                self._pose_arrived = time.monotonic()

    def _check_silent(self) -> None:
        if time.monotonic() - self._pose_arrived < self.neighbour_timeout:
            return
        k = self.step_index + 1
        inputs = self._lockstep_inputs(k)
        if inputs is None or not inputs[3]:
            return
        awaited = inputs[3]
        if 'leader' in awaited:
            self.leader_silent = True
        self.silent.update(int(j) for j in awaited if j != 'leader')
        self.get_logger().error(
            f'step {k}: nothing from {", ".join(awaited)} for {self.neighbour_timeout} s; '
            'going on without (left out of the consensus until heard again)')
        self._publish_if_changed()
        self._lockstep_steps()

    # -- realtime --------------------------------------------------------------------------
    def _realtime_step(self, k: int, pose: np.ndarray) -> None:
        arrived = time.monotonic()
        offset = arrived - k * self.period
        self._schedule = offset if self._schedule is None else min(self._schedule, offset)
        if k > self.step_index + 1 and self.step_index >= 0:
            self.step_gaps += k - self.step_index - 1   # poses lost: the core predicts
        leader = None
        if self.leader_in is not None:
            newest = self.leader_in.take(k, self.max_age)
            if newest is not None:
                leader = newest[1]
        heard = {}
        for j, link in self.links.items():
            newest = link.take(k, self.max_age)
            if newest is not None:
                heard[j] = (newest[1], newest[0], newest[2])
        self._step(k, pose, leader, heard)
        if time.monotonic() > self._schedule + (k + 1) * self.period:
            self.overruns += 1         # finished after the plant's next tick: too late

    # -- outputs ---------------------------------------------------------------------------
    def _step(self, k: int, pose: np.ndarray, leader: np.ndarray | None,
              heard: dict[int, tuple[np.ndarray, int, float]]) -> None:
        if k == self.crash_at_step:
            raise RuntimeError(f'follower {self.robot_id}: crash_at_step={k} (an injected '
                               'crash, a test hook)')
        started = time.perf_counter()
        gap = k - self.step_index if self.step_index >= 0 else 1
        estimates = {j: value for j, (value, _, _) in heard.items()}
        ages = {j: (k - m) * self.period for j, (_, m, _) in heard.items()}
        out: FollowerOutput = self.follower.step(k, pose, leader, estimates,
                                                 neighbour_ages=ages)
        # bookkeeping of what this step had (health, not control)
        candidates = [info + ages[j] for j, (_, _, info) in heard.items()]
        if leader is not None:
            candidates.append(0.0)
        self.info_age = min(candidates) if candidates else self.info_age + gap * self.period
        missing = {robot_topic(j, 'leader_estimate') for j in self.links if j not in heard}
        if self.linked and leader is None:
            missing.add(LEADER_TOPIC)
        for source in missing:
            self.left_out[source] = self.left_out.get(source, 0) + 1
        self._left_out_last = missing
        for link in self.links.values():
            link.prune(k, self.max_age)
        if self.leader_in is not None:
            self.leader_in.prune(k, self.max_age)

        t_ns = k * self.period_ns
        # the effort first: the plant advances on it while the rest goes out
        self._effort_pub.publish(self._effort_encoder.encode(t_ns, out.effort))
        self._estimate_pub.publish(self._estimate_encoder.encode(t_ns, out.leader_estimate,
                                                                 self.info_age))
        self._cmd_pub.publish(self._twist_encoder.encode(t_ns, out.cmd))
        self._state_pub.publish(self._state_encoder.encode(t_ns, out.state_estimate))
        self._disturbance_pub.publish(self._vector_encoder.encode(t_ns,
                                                                  out.disturbance_estimate))
        elapsed = (time.perf_counter() - started) * 1e3
        self._steps_done += 1
        self._step_ms_sum += elapsed
        self._step_ms_max = max(self._step_ms_max, elapsed)
        self._publish_if_changed()

    def _publish_if_changed(self) -> None:
        """Publish the status at once when the follower becomes degraded or recovers."""
        silent, leader_silent = self._silence()
        degraded = (tuple(silent), leader_silent, self.info_age > self.cutoff_after)
        if degraded != self._degraded:
            self._degraded = degraded
            self.health.publish()

    # -- parameters ------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate and apply parameters set while the node runs (gains, timeouts)."""
        gains: dict[str, Any] = {}
        tunables: dict[str, float] = {}
        for p in params:
            if p.name.startswith('gains.'):
                gains[p.name] = p.value
            elif p.name in TUNABLE:
                try:
                    value = to_float(p.name, p.value)
                except ConfigError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
                if value <= 0:
                    return SetParametersResult(successful=False,
                                               reason=f'{p.name}: must be positive, got {value}')
                tunables[p.name] = value
            elif p.name in READ_ONLY:
                return SetParametersResult(successful=False, reason=f'{p.name}: read-only '
                                           'while the node runs; restart the node to change it')
        if gains:
            try:
                scn = with_gains(self.follower.scenario, gains)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            # the core reads its gains from the scenario at every step: from the next step
            # on it uses these; its state (estimate, observer, shunting) is kept
            self.follower.scenario = scn
            self.gain_updates += 1
            self.get_logger().info(f'gains set at step {self.step_index}: '
                                   + ', '.join(f'{k}={v}' for k, v in gains.items()))
        for name, value in tunables.items():
            setattr(self, name, value)
        return SetParametersResult(successful=True)

    # -- health ----------------------------------------------------------------------------
    def _sources(self) -> list[tuple[str, faults.Link]]:
        """Every input link with its topic: the leader's first, then the neighbours'."""
        sources: list[tuple[str, faults.Link]] = []
        if self.leader_in is not None:
            sources.append((LEADER_TOPIC, self.leader_in))
        sources += [(robot_topic(j, 'leader_estimate'), link) for j, link in self.links.items()]
        return sources

    def _silence(self) -> tuple[list[int], bool]:
        """Return the silent neighbours and whether the leader is silent (linked only)."""
        if self.mode == 'lockstep':
            return sorted(self.silent), self.linked and self.leader_silent
        # realtime: silent = nothing recent enough for the last step
        return (sorted(j for j in self.links if self._stale(self.links[j])),
                self.leader_in is not None and self._stale(self.leader_in))

    def _stale(self, link: faults.Link) -> bool:
        """Realtime: whether a source had nothing recent enough for the last step."""
        if self.step_index < self.max_age:
            return False                      # the run has only just started
        age = self._source_age(link.newest)
        return age is None or age > self.stale_after

    def _source_age(self, newest: int) -> float | None:
        if newest < 0:
            return None
        return max(self.step_index - newest, 0) * self.period

    def _status(self) -> tuple[bytes, str, list[tuple[str, Any]]]:
        """Level, message and values of this follower's /diagnostics status."""
        reasons = []
        silent, leader_silent = self._silence()
        if leader_silent:
            reasons.append('the leader is silent')
        if silent:
            reasons.append(f'neighbour(s) {silent} silent: left out of the consensus')
        cut_off = self.info_age > self.cutoff_after
        if cut_off:
            reasons.append(f'cut off from the leader: driving on its prediction '
                           f'({self.info_age:.2f} s since its estimate was tied to the leader)')
        level = health.WARN if reasons else health.OK
        if self.step_index < 0:
            message = 'waiting for step 0'
        else:
            message = '; '.join(reasons) if reasons else f'ok at step {self.step_index}'
        values: list[tuple[str, Any]] = [
            ('robot_id', self.robot_id), ('mode', self.mode), ('step', self.step_index),
            ('linked', self.linked), ('neighbours', self.neighbour_ids),
            ('silent_neighbours', silent), ('leader_silent', leader_silent),
            ('cut_off', cut_off), ('leader_info_age_s', self.info_age),
            ('overruns', self.overruns), ('skipped_steps', self.step_gaps),
            ('step_time_ms_max', self._step_ms_max),
            ('step_time_ms_mean', self._step_ms_sum / max(self._steps_done, 1)),
            ('gain_updates', self.gain_updates),
        ]
        for topic, link in self._sources():
            age = self._source_age(link.newest)
            values.append((f'age_s:{topic}', 'none' if age is None else age))
            wall = self.health.wall_age(topic)
            values.append((f'wall_age_s:{topic}', 'none' if wall is None else wall))
            values.append((f'left_out_steps:{topic}', self.left_out.get(topic, 0)))
            values.append((f'injected_drops:{topic}', link.injected))
        return level, message, values

    def close(self) -> None:
        """Log what was dropped, left out or skipped during the run, if anything."""
        counts = {f'dropped ({cause})': n for cause, n in self.health.drops.items() if n}
        if self.step_gaps:
            counts['missing poses skipped'] = self.step_gaps
        if self.overruns:
            counts['overruns'] = self.overruns
        injected = {source: link.injected for source, link in self._sources() if link.injected}
        if injected:
            counts['messages dropped by the fault model'] = injected
        if counts and self.context.ok():
            self.get_logger().warn(f'follower {self.robot_id}: {counts}')
            self.health.drops = dict.fromkeys(self.health.drops, 0)
            self.step_gaps = self.overruns = 0
            for _, link in self._sources():
                link.injected = 0


def main(args: list[str] | None = None) -> int:
    """Run the follower node; return its exit status."""
    return common.run_node(FollowerNode, args, FOLLOWER_NODE)


if __name__ == '__main__':
    raise SystemExit(main())

