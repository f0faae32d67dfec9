"""One follower's estimator + observer + controller, and the same step for N at once.

``follower_step`` is the whole per-step algorithm (Algorithm 1) written once over leading
array axes: shape () for one robot, (N,) for a team, (M, N) for a batch of scenarios.
``Follower`` wraps it for exactly one robot with exactly what a follower node receives:
its own measured pose, the leader's state if it is linked, and the leader estimates its
graph neighbours published at the previous control step. The in-process engine calls
``follower_step`` on stacked arrays; the follower node holds a ``Follower``.

Step k, at t_k = k T:
  1. observer: predict with the torque of step k-1, correct with pose k (eqs 25-26);
  2. estimator: consensus errors of the own estimate E_i[k] against the leader state k
     (if linked) and the neighbours' E_j[k-1]; rate from eqs 4, 6; E_i[k+1] = E_i[k] + T rate;
  3. kinematic command from E_i[k] and the observer estimate (eqs 30-35), shunting update;
  4. torque (eq 36) -> wheel efforts; publish E_i[k] (+ channel noise, if configured).
At k = 0 no neighbour message exists yet: the consensus uses the leader only, and a
follower linked to the leader takes its pose as the initial estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_control.core import dynamic, estimator, kinematic, observer
from formation_control.core.angles import roundtrip_yaw, stack_last
from formation_control.core.model import body_to_wheel, clip_wheel_torques, wheel_to_body
from formation_control.core.params import Scenario


@dataclass
class FollowerState:
    """Everything a follower remembers between steps, arrays over leading axes S."""

    estimate: np.ndarray      # (S, 5) leader estimate E_i[k] held for step k
    xhat: np.ndarray          # (S, 7) observer state
    shunting: np.ndarray      # (S,) V_s
    tau_body: np.ndarray      # (S, 2) torque applied in the previous step
    last_pose: np.ndarray     # (S, 3) previous measured pose (pose-difference baseline)


@dataclass
class FollowerOutput:
    """What a follower publishes at step k."""

    leader_estimate: np.ndarray       # (S, 5) E_i[k] as sent to neighbours (with noise)
    state_estimate: np.ndarray        # (S, 5) observer x, y, theta, v, omega
    disturbance_estimate: np.ndarray  # (S, 2) observer delta1, delta2
    cmd: np.ndarray                   # (S, 2) v_cmd, omega_cmd
    cmd_rate: np.ndarray              # (S, 2) their time derivatives
    tracking_error: np.ndarray        # (S, 3) e_D, e_L, e_theta
    effort: np.ndarray                # (S, 2) wheel torques left, right


def initial_state(initial_pose: np.ndarray, offset: np.ndarray) -> FollowerState:
    """State before step 0, from the first pose (..., 3) and the formation offset (..., 2).

    The leader estimate starts at rest where the slot implies the leader is (zero
    perceived formation error), so that the command starts at zero (v_hat_0 = 0, V_s = 0).
    """
    shape = initial_pose.shape[:-1]
    estimate = np.zeros(shape + (5,))
    estimate[..., 0] = initial_pose[..., 0] + offset[..., 0]
    estimate[..., 1] = initial_pose[..., 1] + offset[..., 1]
    estimate[..., 2] = initial_pose[..., 2]
    return FollowerState(estimate=estimate, xhat=observer.initial_estimate(initial_pose),
                         shunting=np.zeros(shape), tau_body=np.zeros(shape + (2,)),
                         last_pose=initial_pose.copy())


def follower_step(scn: Scenario, state: FollowerState, k: int, pose: np.ndarray,
                  leader: np.ndarray, leader_gain: np.ndarray, neighbours: np.ndarray,
                  weights: np.ndarray, offset: np.ndarray,
                  noise: np.ndarray | None = None,
                  neighbour_age: np.ndarray | float | None = None, gap: int = 1,
                  leader_frame: np.ndarray | None = None, degree: np.ndarray | None = None,
                  leader_link: np.ndarray | None = None) -> FollowerOutput:
    """Advance follower(s) by control step k in place and return what they publish.

    pose (S, 3) measured; leader (S, 5) leader state k (ignored where leader_gain is 0);
    neighbours (S, D, 5) the neighbours' published E_j[k-1], weights (S, D) their a_ij
    (0 where absent); offset (S, 2); noise (S, 5) added to the published estimate;
    neighbour_age (S, D) how old each neighbour estimate is [s] (default: one period);
    gap: steps since this follower's previous step (more than 1 when inputs were lost in a
    realtime run: the observer predicts, and the own estimate is carried, over the gap);
    leader_frame (S,) bool: whose offset is in the leader's frame (default: none);
    degree, leader_link (S,): the configured sum_j a_ij and a_i0, the normalised
    consensus's weights (default: those heard at this step).
    """
    period = scn.scenario.control_period
    t = k * period
    g = scn.gains
    variant = scn.variant

    # 1. observer
    if variant.observer == 'eso':
        xhat = state.xhat
        if k > 0:
            xhat = observer.predict(scn.robot, xhat, state.tau_body, period, gap)
        xhat = observer.correct(xhat, pose, g.observer, period)
    else:
        xhat = observer.pose_difference(state.last_pose if k > 0 else None, pose, period)
    state.xhat = xhat
    state.last_pose = pose.copy()

    # 2. distributed estimator
    own = state.estimate
    if gap > 1:    # the estimate was advanced one period at the last step; carry the rest
        own = estimator.predict_estimate(own, (gap - 1) * period)
    if k == 0:
        weights = np.zeros_like(weights)
        if leader_frame is not None and np.any(leader_frame):
            # the slot implies the leader at pose + R(theta) offset for a leader-frame offset
            # (initial_state added the offset unrotated, as for the world frame)
            c, s = np.cos(own[..., 2]), np.sin(own[..., 2])
            turned = stack_last(pose[..., 0] + c * offset[..., 0] - s * offset[..., 1],
                                pose[..., 1] + s * offset[..., 0] + c * offset[..., 1])
            own[..., :2] = np.where(np.asarray(leader_frame)[..., None], turned, own[..., :2])
        # A follower that hears the leader starts from the leader's pose; the velocity
        # estimates start at rest either way, which is what makes the command start at 0.
        linked = (leader_gain > 0)[..., None]
        own[..., :3] = np.where(linked, leader[..., :3], own[..., :3])
    heard = estimator.predict_estimate(neighbours, period if neighbour_age is None
                                       else neighbour_age)
    error = estimator.consensus_error(own, heard, weights, leader, leader_gain,
                                      normalise=variant.consensus == 'normalised',
                                      leader_share=g.estimator.leader_share, degree=degree,
                                      leader_link=leader_link)
    leader_rate = estimator.estimator_rate(own, error, g.estimator, t, variant.estimator)

    # 3. kinematic controller
    own_pose = xhat[..., :3]
    own_rate = kinematic.pose_rate(xhat[..., 2:5])
    kin = kinematic.command(variant.controller, own, leader_rate, own_pose, own_rate,
                            offset, state.shunting, g.kinematic, leader_frame)
    if variant.controller == 'shunting':
        state.shunting = kinematic.shunting_step(state.shunting, kin.errors[..., 0],
                                                 g.kinematic, period)

    # 4. torque controller, clipped to the wheel torque limit (the observer then predicts
    #    with the torque the motors are asked for, which they deliver below top speed)
    tau = dynamic.torque(scn.robot, g.dynamic, kin.cmd, kin.cmd_rate, xhat[..., 3:5],
                         xhat[..., 5:7])
    effort = clip_wheel_torques(scn.robot, body_to_wheel(tau))
    tau = wheel_to_body(effort)
    state.tau_body = tau

    published = own.copy()
    if noise is not None:
        published = published + noise
    published[..., 2] = roundtrip_yaw(published[..., 2])
    state.estimate = estimator.estimator_step(own, leader_rate, period)
    return FollowerOutput(leader_estimate=published, state_estimate=xhat[..., :5].copy(),
                          disturbance_estimate=xhat[..., 5:7].copy(), cmd=kin.cmd,
                          cmd_rate=kin.cmd_rate, tracking_error=kin.errors,
                          effort=effort)


def noise_generator(scn: Scenario, robot_id: int) -> np.random.Generator:
    """Return the channel-noise generator of one follower (same seed in engine and node)."""
    return np.random.default_rng([scn.scenario.seed, robot_id])


class Follower:
    """One robot's estimator, observer and controller, fed with what its node receives."""

    def __init__(self, scn: Scenario, robot_id: int) -> None:
        """Set up follower ``robot_id`` of scenario ``scn``."""
        self.scenario = scn
        self.robot_id = robot_id
        spec = scn.follower(robot_id)
        self.neighbours = scn.neighbours_of(robot_id)    # id -> a_ij
        self.leader_link = float(spec.leader_link)
        self.offset = np.array(spec.offset, dtype=float)
        self.leader_frame = np.array(spec.offset_frame == 'leader')
        self.degree = np.array(sum(self.neighbours.values()), dtype=float)
        self._state: FollowerState | None = None
        self._noise = noise_generator(scn, robot_id)
        self.step_index = -1
        self.resets = 0            # states found non-finite and started again from the pose

    @property
    def linked(self) -> bool:
        """Whether this follower hears the leader (a_i0 > 0)."""
        return self.leader_link > 0

    def step(self, k: int, pose: np.ndarray, leader: np.ndarray | None,
             neighbour_estimates: dict[int, np.ndarray],
             neighbour_ages: dict[int, float] | None = None) -> FollowerOutput:
        """Compute step k from pose k, leader state k and the neighbours' estimates k-1.

        A neighbour missing from ``neighbour_estimates`` is left out of this step's
        consensus; so is the leader when ``leader`` is None (the follower then drives on
        its own prediction of the leader, from its last v_hat0 and omega_hat0).
        ``neighbour_ages`` [s] says how old each estimate is (default: one period). Steps
        must increase; a step may skip ahead (lost inputs in a realtime run).
        """
        if k <= self.step_index:
            raise ValueError(f'robot {self.robot_id}: step {k} after step {self.step_index}')
        gap = k - self.step_index if self.step_index >= 0 else 1
        pose = np.asarray(pose, dtype=float)
        if self._state is None:
            self._state = initial_state(pose, self.offset)
        ids = list(self.neighbours)
        values = np.zeros((len(ids), 5))
        weights = np.zeros(len(ids))
        ages = np.full(len(ids), self.scenario.scenario.control_period)
        for n, j in enumerate(ids):
            if j in neighbour_estimates:
                values[n] = neighbour_estimates[j]
                weights[n] = self.neighbours[j]
                if neighbour_ages is not None and j in neighbour_ages:
                    ages[n] = neighbour_ages[j]
        gain = np.array(self.leader_link if leader is not None else 0.0)
        leader_arr = np.zeros(5) if leader is None else np.asarray(leader, dtype=float)
        noise = None
        std = self.scenario.variant.comm_noise_std
        if std > 0:
            noise = self._noise.normal(0.0, std, size=5)
        out = follower_step(self.scenario, self._state, k, pose, leader_arr, gain, values,
                            weights, self.offset, noise, neighbour_age=ages, gap=gap,
                            leader_frame=self.leader_frame, degree=self.degree,
                            leader_link=np.array(self.leader_link))
        self.step_index = k
        if not (np.isfinite(self._state.xhat).all() and np.isfinite(self._state.estimate).all()):
            # a diverged state never recovers: start again from the next measured pose
            self._state = None
            self.resets += 1
        return out


def warm_up(scn: Scenario, robot_id: int) -> None:
    """Run two steps of a throwaway ``Follower`` (a node does, before joining the graph).

    The core compiles some loops (numba) on first use; compiling during step 1 of the run
    would look like a silent follower to its neighbours and to the plant.
    """
    follower = Follower(scn, robot_id)
    pose = np.array(scn.follower(robot_id).initial_pose, dtype=float)
    leader = np.zeros(5) if follower.linked else None
    for k in range(2):
        follower.step(k, pose, leader, {})
