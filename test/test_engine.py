"""The paper's study in-process: section 4's claims, and one implementation of each law."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from formation_control import analysis
from formation_control.core import engine, model
from formation_control.core.follower import Follower
from formation_control.core.leader import LeaderParams
from formation_control.core.params import load_scenario

PAPER = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'
SCN = load_scenario(PAPER)


@pytest.fixture(scope='module')
def runs() -> dict:
    short = SCN.replace(scenario=dataclasses.replace(SCN.scenario, duration=25.0))
    return {
        'proposed': engine.run(short),
        'backstepping': engine.run(short.with_variant(controller='backstepping')),
        'cde': engine.run(short.with_variant(estimator='cde')),
        'no_observer': engine.run(short.with_variant(observer='none')),
    }


def errors_after(run, t0: float) -> np.ndarray:
    return analysis.position_errors(run)[run.t >= t0]


def test_paper_scenario_reaches_formation_within_5cm_after_20s(runs):
    run = runs['proposed']
    assert errors_after(run, 20.0).max() < 0.05
    assert errors_after(run, 0.0).max() > 1.0       # it did start far from the slots
    np.testing.assert_array_equal(run.cmd[0], 0.0)  # v_cmd = omega_cmd = 0 at the start


def test_velocity_command_within_shunting_bound_every_step(runs):
    run = runs['proposed']
    bound = np.abs(run.leader_estimate[..., 3]) + SCN.gains.kinematic.k1 * SCN.gains.kinematic.B
    assert np.all(np.abs(run.cmd[..., 0]) <= bound + 1e-12)


def test_backstepping_surges_above_the_proposed_controller(runs):
    proposed = np.abs(runs['proposed'].cmd[..., 0]).max()
    surge = np.abs(runs['backstepping'].cmd[..., 0]).max()
    assert surge > 1.5 * proposed
    # follower 1 hears the leader and starts 1 m behind its slot: backstepping jumps at once
    assert runs['backstepping'].cmd[0, 0, 0] == pytest.approx(2.0 * 1.0)
    assert runs['proposed'].cmd[0, 0, 0] == 0.0


def test_cde_commands_are_rougher_than_the_proposed_estimator(runs):
    def total_variation(run):
        return np.abs(np.diff(run.cmd, axis=0)).sum(axis=0)
    assert np.all(total_variation(runs['cde']) > 10 * total_variation(runs['proposed']))


def test_without_observer_the_steady_state_error_is_larger(runs):
    with_eso = errors_after(runs['proposed'], 20.0).max(axis=0)
    without = errors_after(runs['no_observer'], 20.0).max(axis=0)
    assert without.max() > 2 * with_eso.max()


def test_consensus_estimates_converge_to_the_leader(runs):
    run = runs['proposed']
    late = run.t >= 5.0
    err = np.linalg.norm(run.leader_estimate[late, :, :2] - run.leader[late, None, :2], axis=-1)
    assert err.max() < 0.02


def test_follower_objects_reproduce_the_vectorised_engine():
    """The per-robot ``Follower`` (what a node holds) and the engine run the same laws."""
    scn = SCN.with_variant(comm_noise_std=0.02)
    steps = 200
    reference = engine.run(scn, duration=(steps - 1) * scn.scenario.control_period)
    followers = {i: Follower(scn, i) for i in scn.robot_ids}
    truth = engine.initial_truth(np.array([f.initial_pose for f in scn.followers], float))
    coeffs = engine.disturbance_coefficients(scn)
    published: dict[int, np.ndarray] = {}
    period = scn.scenario.control_period
    for k in range(steps):
        np.testing.assert_allclose(truth, reference.truth[k], rtol=0, atol=1e-12)
        pose = engine.measure(truth)
        leader = engine.leader_message(scn, k)
        outs = {}
        for n, (i, f) in enumerate(followers.items()):
            heard = {j: published[j] for j in f.neighbours if j in published}
            outs[i] = f.step(k, pose[n], leader if f.linked else None, heard)
        published = {i: o.leader_estimate for i, o in outs.items()}
        effort = np.stack([outs[i].effort for i in scn.robot_ids])
        truth = model.integrate(scn.robot, truth, model.wheel_to_body(effort), coeffs,
                                k * period, period, scn.scenario.plant_substeps)


def test_batch_run_matches_single_runs():
    scn = SCN.replace(scenario=dataclasses.replace(SCN.scenario, duration=6.0))
    single = engine.run(scn)
    poses = np.array([f.initial_pose for f in scn.followers], float)
    coeffs = engine.disturbance_coefficients(scn)
    batch = engine.run_batch(scn, np.stack([poses, poses]), np.stack([coeffs, coeffs]))
    final = analysis.position_errors(single)[-1]
    np.testing.assert_allclose(batch.final_position_error, np.stack([final, final]),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize('trajectory', [
    LeaderParams('line', origin=(1.0, 4.0), heading=np.pi, speed=1.0),        # westbound
    LeaderParams('circle', origin=(0.0, 0.0), heading=0.5, speed=1.0, radius=12.0),
    LeaderParams('figure_eight', origin=(0.0, 0.0), heading=0.0, amplitude=15.0,
                 frequency=0.06),
])
def test_formation_holds_on_other_trajectories(trajectory):
    scn = SCN.replace(leader=trajectory,
                      scenario=dataclasses.replace(SCN.scenario, duration=30.0))
    # start behind the leader's direction of travel for the westbound line
    if trajectory.trajectory == 'line':
        followers = tuple(dataclasses.replace(f, offset=(-f.offset[0], f.offset[1]),
                                              initial_pose=(-f.initial_pose[0] + 2.0,
                                                            f.initial_pose[1], np.pi))
                          for f in scn.followers)
        scn = scn.replace(followers=followers)
    run = engine.run(scn)
    assert errors_after(run, 25.0).max() < 0.1


def test_follower_skipping_a_step_carries_its_estimates_over_the_gap():
    scn = SCN.replace(scenario=dataclasses.replace(SCN.scenario, duration=1.0))
    reference = engine.run(scn)
    f = Follower(scn, 1)
    pose = reference.pose[:, 0]
    for k in range(10):
        f.step(k, pose[k], engine.leader_message(scn, k), {})
    with pytest.raises(ValueError, match='step 9 after step 9'):
        f.step(9, pose[9], None, {})
    out = f.step(12, pose[12], None, {})         # steps 10 and 11 lost: leader unheard too
    assert np.all(np.isfinite(out.effort))
    # the leader estimate was carried forward along its own velocity, not frozen
    assert out.leader_estimate[0] > reference.leader_estimate[9, 0, 0]
