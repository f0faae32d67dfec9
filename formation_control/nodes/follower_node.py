"""Follower node: one robot's estimator, observer and controller (a core ``Follower``).

Node ``follower`` in the robot's namespace ``/robot_<id>``. Inputs, only along the
graph's edges: its own measured pose (/robot_<id>/pose), /leader/state if a_i0 > 0, and
/robot_<j>/leader_estimate of each graph neighbour j. Outputs, all stamped ``t_k``:
wheel_effort, leader_estimate, cmd_vel, state_estimate, disturbance_estimate.

- lockstep: messages are buffered by stamp; step k is computed exactly when the node holds
  pose k, leader state k (if linked) and every neighbour's estimate of step k-1 (none at
  k = 0), which is what ``core.engine.run`` feeds its followers. A neighbour (or the
  leader) silent for ``neighbour_timeout`` wall seconds is no longer waited for.
- realtime: step k is computed on the arrival of pose k with the newest leader state and
  neighbour estimates at hand; one older than ``stale_after`` seconds of sim time is left
  out of the consensus (and counted).

Non-finite messages are dropped and counted, never fed into the math.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry

from formation_control.core.follower import Follower, FollowerOutput
from formation_control.core.params import ConfigError, Scenario
from formation_control.nodes import common
from formation_control.nodes.common import (
    FOLLOWER_NODE,
    LEADER_CHILD_FRAME,
    LEADER_TOPIC,
    FormationNode,
    robot_topic,
    to_float,
    to_int,
    to_int_list,
)

#: How often the lockstep timeouts are checked [s] (wall).
CHECK_PERIOD_S = 0.1

#: Whether this core's ``Follower.step`` takes the ages of the neighbour estimates (a
#: proposed extension, for realtime; without it the estimator assumes one period).
_STEP_TAKES_AGES = 'neighbour_ages' in inspect.signature(Follower.step).parameters


def configure(node: FormationNode, scn: Scenario) -> tuple[Scenario, int, list[int]]:
    """Declare the follower's parameters; return (scenario with overrides, id, neighbours).

    ``leader_link`` and the gains ``gains.<section>.<name>`` default to the scenario's
    values; overrides build a modified scenario that is validated again (ConfigError).
    """
    namespace_id = _id_of_namespace(node.get_namespace())
    robot_id = to_int('robot_id', node.parameter(
        'robot_id', namespace_id if namespace_id is not None else 0,
        'id of this follower in the scenario (default: from the namespace /robot_<id>)'))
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
        'graph neighbours whose leader estimates this follower subscribes to'))
    for j in neighbour_ids:
        if j not in graph_neighbours:
            raise ConfigError('neighbour_ids', f'robot {j} is not a graph neighbour of robot '
                              f'{robot_id} (a_ij = 0); neighbours are {list(graph_neighbours)}')
    if len(set(neighbour_ids)) != len(neighbour_ids):
        raise ConfigError('neighbour_ids', f'duplicate ids in {neighbour_ids}')

    changed: list[str] = []
    link = to_float('leader_link', node.parameter(
        'leader_link', float(spec.leader_link), 'weight a_i0 of the link to the leader'))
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
            value = to_float(key, node.parameter(key, default, f'{section.name} gain {f.name}'))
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
    """One follower: buffers its inputs, steps its core ``Follower``, publishes outputs."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the parameters and create the subscriptions (graph edges) and topics."""
        super().__init__(FOLLOWER_NODE, **kwargs)
        self.default_use_sim_time(True)
        scn, self.robot_id, self.neighbour_ids = configure(self, self.scenario_parameter())
        self.mode = self.mode_parameter()
        self.neighbour_timeout = to_float('neighbour_timeout', self.parameter(
            'neighbour_timeout', 1.0, 'lockstep: wall seconds after which a silent neighbour '
            'or leader is no longer waited for (keep it below the plant\'s follower_timeout)'))
        self.stale_after = to_float('stale_after', self.parameter(
            'stale_after', 0.5, 'realtime: sim seconds after which a leader state or '
            'neighbour estimate is too old to use'))
        for name in ('neighbour_timeout', 'stale_after'):
            if getattr(self, name) <= 0:
                raise ConfigError(name, f'must be positive, got {getattr(self, name)}')

        warm_up(scn, self.robot_id)
        self.follower = Follower(scn, self.robot_id)
        self.linked = self.follower.linked
        self.period = scn.scenario.control_period
        self.period_ns = common.period_ns_of(scn)
        # lockstep buffers by step; realtime keeps only the newest (step, value)
        self._poses: dict[int, np.ndarray] = {}
        self._leader: dict[int, np.ndarray] = {}
        self._heard: dict[int, dict[int, np.ndarray]] = {j: {} for j in self.neighbour_ids}
        self._newest_leader: tuple[int, np.ndarray] | None = None
        self._newest_heard: dict[int, tuple[int, np.ndarray]] = {}
        self.silent: set[int] = set()       # neighbours no longer waited for
        self.leader_silent = False
        self._pose_arrived = time.monotonic()
        self.dropped_non_finite = 0
        self.dropped_stale = 0
        self.step_gaps = 0

        rid = self.robot_id
        self._effort_encoder = common.WheelEffortEncoder()
        self._estimate_encoder = common.OdometryEncoder(LEADER_CHILD_FRAME)
        self._state_encoder = common.OdometryEncoder(f'robot_{rid}')
        self._twist_encoder = common.TwistEncoder()
        self._vector_encoder = common.Vector3Encoder()
        self._effort_pub = self.stream_publisher(common.JointState,
                                                 robot_topic(rid, 'wheel_effort'))
        self._estimate_pub = self.stream_publisher(Odometry, robot_topic(rid, 'leader_estimate'))
        self._cmd_pub = self.stream_publisher(common.TwistStamped, robot_topic(rid, 'cmd_vel'))
        self._state_pub = self.stream_publisher(Odometry, robot_topic(rid, 'state_estimate'))
        self._disturbance_pub = self.stream_publisher(
            common.Vector3Stamped, robot_topic(rid, 'disturbance_estimate'))
        self.stream_subscription(PoseStamped, robot_topic(rid, 'pose'), self._on_pose)
        if self.linked:
            self.stream_subscription(Odometry, LEADER_TOPIC, self._on_leader)
        for j in self.neighbour_ids:
            self.stream_subscription(Odometry, robot_topic(j, 'leader_estimate'),
                                     lambda msg, j=j: self._on_neighbour(j, msg))
        if self.mode == 'lockstep':
            self.steady_timer(CHECK_PERIOD_S, self._check_silent)
        self.get_logger().info(
            f'{self.mode} follower {rid}: leader link {self.follower.leader_link}, '
            f'neighbours {self.neighbour_ids}')

    # -- inputs ----------------------------------------------------------------------------
    def _decoded(self, decode: Callable[[bytes], tuple[int, np.ndarray]], data: bytes
                 ) -> tuple[int | None, np.ndarray]:
        """Decode a message: (step, values), step None if it is dropped (malformed, NaN)."""
        try:
            t_ns, values = decode(data)
        except common.CDR_ERRORS:
            t_ns, values = 0, np.full(1, np.nan)
        if not common.all_finite(values):
            self.dropped_non_finite += 1
            return None, values
        return common.step_of(t_ns, self.period_ns), values

    def _on_pose(self, data: bytes) -> None:
        k, pose = self._decoded(common.decode_pose, data)
        if k is None or k <= self.follower.step_index:
            return
        if self.mode == 'realtime':
            self._realtime_step(k, pose)
            return
        if k == self.follower.step_index + 1:
            self._pose_arrived = time.monotonic()
        self._poses[k] = pose
        self._lockstep_steps()

    def _on_leader(self, data: bytes) -> None:
        k, state = self._decoded(common.decode_odometry, data)
        if k is None:
            return
        if self.mode == 'realtime':
            if self._newest_leader is None or k > self._newest_leader[0]:
                self._newest_leader = (k, state)
            return
        if k <= self.follower.step_index:
            return
        self._leader[k] = state
        if self.leader_silent:
            self.leader_silent = False
            self.get_logger().warn(f'the leader is back at step {k}')
        self._lockstep_steps()

    def _on_neighbour(self, j: int, data: bytes) -> None:
        k, estimate = self._decoded(common.decode_odometry, data)
        if k is None:
            return
        if self.mode == 'realtime':
            newest = self._newest_heard.get(j)
            if newest is None or k > newest[0]:
                self._newest_heard[j] = (k, estimate)
            return
        if k < self.follower.step_index:     # step k+1 needs the estimates of step k
            return
        self._heard[j][k] = estimate
        if j in self.silent:
            self.silent.discard(j)
            self.get_logger().warn(f'neighbour {j} is back at step {k}')
        self._lockstep_steps()

    # -- lockstep --------------------------------------------------------------------------
    def _lockstep_inputs(self, k: int) -> tuple[np.ndarray, np.ndarray | None,
                                                dict[int, np.ndarray], list[str]] | None:
        """Return the inputs of step k and what is still awaited; None without pose k."""
        pose = self._poses.get(k)
        if pose is None:
            return None
        awaited = []
        leader = None
        if self.linked:
            leader = self._leader.get(k)
            if leader is None and not self.leader_silent:
                awaited.append('leader')
        heard = {}
        if k > 0:
            for j in self.neighbour_ids:
                estimate = self._heard[j].get(k - 1)
                if estimate is not None:
                    heard[j] = estimate
                elif j not in self.silent:
                    awaited.append(str(j))
        return pose, leader, heard, awaited

    def _lockstep_steps(self) -> None:
        while True:
            k = self.follower.step_index + 1
            inputs = self._lockstep_inputs(k)
            if inputs is None or inputs[3]:
                return
            pose, leader, heard, _ = inputs
            self._step(k, pose, leader, heard)
            del self._poses[k]
            self._leader.pop(k, None)
            for buffer in self._heard.values():
                buffer.pop(k - 1, None)
            if k + 1 in self._poses:
                self._pose_arrived = time.monotonic()

    def _check_silent(self) -> None:
        if time.monotonic() - self._pose_arrived < self.neighbour_timeout:
            return
        k = self.follower.step_index + 1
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
        self._lockstep_steps()

    # -- realtime --------------------------------------------------------------------------
    def _realtime_step(self, k: int, pose: np.ndarray) -> None:
        if k > self.follower.step_index + 1:
            # a pose went missing (or this node started late): step on from this one; the
            # core's Follower then predicts over one period only
            if self.follower.step_index >= 0:
                self.step_gaps += 1
            self.follower.step_index = k - 1
        stale = self.stale_after * 1e9 / self.period_ns    # in steps
        leader = None
        if self.linked and self._newest_leader is not None:
            k_leader, state = self._newest_leader
            if k - k_leader <= stale:
                leader = state
            else:
                self.dropped_stale += 1
        heard: dict[int, np.ndarray] = {}
        ages: dict[int, float] = {}
        for j, (k_j, estimate) in self._newest_heard.items():
            if k - k_j <= stale:
                heard[j] = estimate
                ages[j] = max(k - k_j, 0) * self.period    # a neighbour may be ahead
            else:
                self.dropped_stale += 1
        self._step(k, pose, leader, heard, ages if _STEP_TAKES_AGES else None)

    # -- outputs ---------------------------------------------------------------------------
    def _step(self, k: int, pose: np.ndarray, leader: np.ndarray | None,
              heard: dict[int, np.ndarray], ages: dict[int, float] | None = None) -> None:
        if ages is None:
            out: FollowerOutput = self.follower.step(k, pose, leader, heard)
        else:
            out = self.follower.step(k, pose, leader, heard, neighbour_ages=ages)
        t_ns = k * self.period_ns
        # the effort first: the plant advances on it while the rest goes out
        self._effort_pub.publish(self._effort_encoder.encode(t_ns, out.effort))
        self._estimate_pub.publish(self._estimate_encoder.encode(t_ns, out.leader_estimate))
        self._cmd_pub.publish(self._twist_encoder.encode(t_ns, out.cmd))
        self._state_pub.publish(self._state_encoder.encode(t_ns, out.state_estimate))
        self._disturbance_pub.publish(self._vector_encoder.encode(t_ns,
                                                                  out.disturbance_estimate))

    def close(self) -> None:
        """Log what was dropped or skipped during the run, if anything."""
        counts = {'non-finite messages dropped': self.dropped_non_finite,
                  'stale inputs left out': self.dropped_stale,
                  'missing poses skipped': self.step_gaps}
        noted = {name: n for name, n in counts.items() if n}
        if noted and self.context.ok():
            self.get_logger().warn(f'follower {self.robot_id}: {noted}')
            self.dropped_non_finite = self.dropped_stale = self.step_gaps = 0


def main(args: list[str] | None = None) -> int:
    """Run the follower node; return its exit status."""
    return common.run_node(FollowerNode, args, FOLLOWER_NODE)


if __name__ == '__main__':
    raise SystemExit(main())
