"""In-process closed loop: N followers, the plant and the leader in one numpy loop.

Communication semantics are those of the lockstep DDS run (DESIGN.md): which messages
step k of each follower uses, and the information age it publishes, come from
:class:`~formation_control.core.team_inbox.TeamInbox`, the follower node's inbox rules over the
whole team (pose k, leader state k, the neighbours' leader estimates of step k-1); every
communicated heading goes through a quaternion and back as in a message. The followers run
through ``follower_step`` (the same function a follower node's ``Follower`` calls),
stacked over the follower axis, or over (scenario, follower) axes in ``run_batch``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from formation_control.core import model
from formation_control.core.angles import roundtrip_yaw, wrap
from formation_control.core.follower import follower_step, initial_state, noise_generator
from formation_control.core.leader import leader_state, slot_positions
from formation_control.core.params import Scenario
from formation_control.core.recording import RunArrays
from formation_control.core.team_inbox import TeamInbox


def measure(truth: np.ndarray) -> np.ndarray:
    """Return the plant's pose measurement of a true state, as a follower decodes it."""
    pose = truth[..., :3].copy()
    pose[..., 2] = roundtrip_yaw(wrap(pose[..., 2]))
    return pose


def leader_message(scn: Scenario, k: int) -> np.ndarray:
    """Leader state of step k as a follower decodes it from /leader/state."""
    state = leader_state(scn.leader, k * scn.scenario.control_period)
    state[2] = roundtrip_yaw(state[2])
    return state


def initial_truth(initial_pose: np.ndarray) -> np.ndarray:
    """Plant state at t = 0: at the initial pose, at rest."""
    truth = np.zeros(initial_pose.shape[:-1] + (5,))
    truth[..., :3] = initial_pose
    return truth


def disturbance_coefficients(scn: Scenario) -> np.ndarray:
    """Disturbance sinusoids of every follower, (N, 2, 4)."""
    return np.stack([model.sinusoid_arrays([f.disturbance.delta1, f.disturbance.delta2])
                     for f in scn.followers])


def run(scn: Scenario, duration: float | None = None,
        progress: Callable[[int, int], None] | None = None) -> RunArrays:
    """Run the scenario in-process and record every topic's values step by step."""
    period = scn.scenario.control_period
    steps = scn.steps if duration is None else int(round(duration / period)) + 1
    ids = scn.robot_ids
    n = len(ids)
    rec = RunArrays.empty(steps, ids, scn.to_dict(), period)
    offsets = np.array([f.offset for f in scn.followers], dtype=float)
    frames = scn.leader_frame
    degree = scn.adjacency.sum(axis=1)
    truth = initial_truth(np.array([f.initial_pose for f in scn.followers], dtype=float))
    coeffs = disturbance_coefficients(scn)
    inbox = TeamInbox(scn)
    std = scn.variant.comm_noise_std
    rngs = [noise_generator(scn, i) for i in ids] if std > 0 else []
    state = initial_state(measure(truth), offsets)
    started = time.perf_counter()
    for k in range(steps):
        t = k * period
        pose = measure(truth)
        true_leader = leader_state(scn.leader, t)
        leader = true_leader.copy()
        leader[2] = roundtrip_yaw(leader[2])     # as decoded from /leader/state
        noise = np.stack([r.normal(0.0, std, size=5) for r in rngs]) if rngs else None
        heard = inbox.inputs(k)
        out = follower_step(scn, state, k, pose, np.broadcast_to(leader, (n, 5)),
                            heard.leader_gain, heard.neighbours, heard.weights, offsets, noise,
                            neighbour_age=heard.ages, leader_frame=frames, degree=degree,
                            leader_link=scn.leader_links)
        rec.info_age[k] = inbox.commit(k, heard, out.leader_estimate)
        rec.leader[k] = true_leader
        rec.truth[k] = truth
        rec.pose[k] = pose
        rec.leader_estimate[k] = out.leader_estimate
        rec.state_estimate[k] = out.state_estimate
        rec.disturbance_estimate[k] = out.disturbance_estimate
        rec.disturbance[k] = model.disturbance(coeffs, t)
        rec.cmd[k] = out.cmd
        rec.effort[k] = out.effort
        if k + 1 < steps:
            truth = model.integrate(scn.robot, truth, model.wheel_to_body(out.effort), coeffs,
                                    t, period, scn.scenario.plant_substeps)
        if progress is not None:
            progress(k + 1, steps)
    rec.wall_s = time.perf_counter() - started
    return rec


@dataclass
class BatchResult:
    """Summary of M scenarios run at once, arrays (M, N)."""

    final_position_error: np.ndarray
    rms_position_error_last5s: np.ndarray
    max_abs_v_cmd: np.ndarray
    wall_s: float


def run_batch(scn: Scenario, initial_poses: np.ndarray, disturbance_coeffs: np.ndarray,
              noise_seeds: np.ndarray | None = None, duration: float | None = None
              ) -> BatchResult:
    """Run M variations of one scenario in one vectorised loop.

    initial_poses (M, N, 3); disturbance_coeffs (M, N, 2, 4); noise_seeds (M,) seeds of the
    communication noise (used when the variant has comm_noise_std > 0). Only summary
    metrics are kept (a full record of M x N robots would not fit in memory).
    """
    period = scn.scenario.control_period
    steps = scn.steps if duration is None else int(round(duration / period)) + 1
    m, n = initial_poses.shape[:2]
    offsets = np.broadcast_to(np.array([f.offset for f in scn.followers], float), (m, n, 2))
    frames = np.broadcast_to(scn.leader_frame, (m, n))
    truth = initial_truth(initial_poses.astype(float))
    inbox = TeamInbox(scn)
    std = scn.variant.comm_noise_std
    rng = np.random.default_rng(noise_seeds) if std > 0 else None
    state = initial_state(measure(truth), offsets)
    last5 = max(1, int(round(5.0 / period)))
    sq_sum = np.zeros((m, n))
    vmax = np.zeros((m, n))
    err = np.zeros((m, n))
    started = time.perf_counter()
    for k in range(steps):
        t = k * period
        pose = measure(truth)
        leader = leader_message(scn, k)
        noise = rng.normal(0.0, std, size=(m, n, 5)) if rng is not None else None
        heard = inbox.inputs(k, (m,))
        out = follower_step(scn, state, k, pose, np.broadcast_to(leader, (m, n, 5)),
                            np.broadcast_to(heard.leader_gain, (m, n)), heard.neighbours,
                            np.broadcast_to(heard.weights, (m,) + heard.weights.shape),
                            offsets, noise, neighbour_age=heard.ages, leader_frame=frames,
                            degree=np.broadcast_to(scn.adjacency.sum(axis=1), (m, n)),
                            leader_link=np.broadcast_to(scn.leader_links, (m, n)))
        inbox.commit(k, heard, out.leader_estimate)
        slot = slot_positions(leader_state(scn.leader, t), offsets, frames)
        err = np.hypot(*(truth[..., :2] - slot).transpose(2, 0, 1))
        if k >= steps - last5:
            sq_sum += err ** 2
        vmax = np.maximum(vmax, np.abs(out.cmd[..., 0]))
        if k + 1 < steps:
            truth = model.integrate(scn.robot, truth, model.wheel_to_body(out.effort),
                                    disturbance_coeffs, t, period, scn.scenario.plant_substeps)
    return BatchResult(final_position_error=err,
                       rms_position_error_last5s=np.sqrt(sq_sum / min(last5, steps)),
                       max_abs_v_cmd=vmax, wall_s=time.perf_counter() - started)
