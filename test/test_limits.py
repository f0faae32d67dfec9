"""Actuator limits, the bounded turn command, leader-frame offsets, no start-up jump."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_control.core import engine, generators, kinematic, model
from formation_control.core.leader import LeaderParams, leader_state, slot_positions
from formation_control.core.params import ConfigError, load_scenario, scenario_from_dict

PAPER = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'
SCN = load_scenario(PAPER)
GAINS = SCN.gains.kinematic
ROBOT = SCN.robot
finite = st.floats(-50, 50)


# -- the turn-rate command ----------------------------------------------------------------

@settings(max_examples=400, deadline=None)
@given(est=st.lists(st.floats(-1e3, 1e3), min_size=5, max_size=5),
       rate=st.lists(st.floats(-1e3, 1e3), min_size=5, max_size=5),
       pose=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
       pose_rate=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
       offset=st.lists(st.floats(-50, 50), min_size=2, max_size=2),
       vs_frac=st.floats(-1.0, 1.0), kind=st.sampled_from(kinematic.CONTROLLERS),
       leader_frame=st.booleans(), omega_max=st.floats(0.1, 20.0))
def test_turn_command_never_exceeds_omega_max(est, rate, pose, pose_rate, offset, vs_frac,
                                              kind, leader_frame, omega_max):
    gains = dataclasses.replace(GAINS, omega_max=omega_max)
    out = kinematic.command(kind, np.array(est), np.array(rate), np.array(pose),
                            np.array(pose_rate), np.array(offset), np.array(vs_frac * GAINS.B),
                            gains, np.array(leader_frame))
    assert np.all(np.isfinite(out.cmd))
    assert abs(out.cmd[1]) <= omega_max


def test_bounded_turn_is_the_identity_below_the_knee_and_smooth_above():
    omega = np.linspace(-30.0, 30.0, 60001)
    out, slope = kinematic.bounded_turn(omega, 4.0)
    inside = np.abs(omega) <= 2.0
    np.testing.assert_array_equal(out[inside], omega[inside])
    assert np.all(np.abs(out) <= 4.0) and np.all(np.diff(out) > 0)
    np.testing.assert_allclose(np.gradient(out, omega)[1:-1], slope[1:-1], atol=1e-3)


@pytest.mark.parametrize('leader_frame', [False, True])
def test_command_rate_matches_finite_difference_with_the_bound_and_leader_frame(leader_frame):
    est0 = np.array([1.0, 2.0, 0.3, 1.1, 0.2])
    rate = np.array([1.0, 0.4, 0.25, 0.3, -0.1])
    pose0 = np.array([-1.0, 1.5, 0.1])
    pose_rate = np.array([0.8, 0.1, 0.05])
    offset = np.array([3.0, -2.0])
    gains = dataclasses.replace(GAINS, omega_max=1.0)    # the knee is active (omega ~ 0.9)
    for kind in ('shunting', 'backstepping'):
        vs0 = np.array(0.3)
        out = kinematic.command(kind, est0, rate, pose0, pose_rate, offset, vs0, gains,
                                np.array(leader_frame))
        assert abs(out.cmd[1]) > 0.5
        h = 1e-6
        out1 = kinematic.command(kind, est0 + h * rate, rate, pose0 + h * pose_rate, pose_rate,
                                 offset, vs0 + h * out.shunting_rate, gains,
                                 np.array(leader_frame))
        np.testing.assert_allclose((out1.cmd - out.cmd) / h, out.cmd_rate, rtol=1e-4, atol=1e-5)


# -- leader-frame offsets -----------------------------------------------------------------

def test_slot_reference_is_the_slot_and_moves_with_it():
    """On a circle the leader-frame slot is a rigid point: the reference matches it exactly."""
    p = LeaderParams('circle', origin=(0.0, 0.0), heading=0.4, speed=1.2, radius=10.0,
                     speed_ramp=0.0)
    offset = np.array([4.0, 3.0])
    t = np.linspace(0.0, 20.0, 2001)
    states = leader_state(p, t)
    rates = np.gradient(states, t, axis=0)
    rates[:, 2] = states[:, 4]
    ref, ref_rate = kinematic.slot_reference(states, rates, np.broadcast_to(offset, (t.size, 2)))
    slots = slot_positions(states, offset[None], np.array([True]))[:, 0]
    np.testing.assert_allclose(ref[:, :2], slots, atol=1e-12)
    # the reference heads along the slot's velocity, at the slot's speed and turn rate
    velocity = np.gradient(slots, t, axis=0)[1:-1]
    np.testing.assert_allclose(ref[1:-1, 3], np.linalg.norm(velocity, axis=1), rtol=1e-3)
    heading = np.arctan2(velocity[:, 1], velocity[:, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (ref[1:-1, 2] - heading))), 0.0, atol=1e-3)
    np.testing.assert_allclose(ref[:, 4], states[:, 4], atol=1e-9)     # rigid: omega_s = omega0


def test_a_leader_frame_formation_turns_with_the_leader_and_converges():
    data = generators.scenario_dict(6, 'ring', 'wedge', leader_links=1, seed=3,
                                    trajectory='circle', frame='leader', heading=1.0)
    scn = scenario_from_dict(data)
    run = engine.run(scn)
    offsets = np.array([f.offset for f in scn.followers])
    slots = slot_positions(run.leader, offsets, scn.leader_frame)
    err = np.linalg.norm(run.truth[..., :2] - slots, axis=-1)
    assert err[run.t >= 20.0].max() < 0.05
    # and it did turn: the world offset rotated with the leader's heading by over 60 degrees
    turned = np.unwrap(run.leader[:, 2])
    assert abs(turned[-1] - turned[0]) > np.pi / 3
    world = slot_positions(run.leader, offsets, np.zeros(6, bool))
    assert np.linalg.norm(world[-1] - slots[-1], axis=-1).max() > 3.0


def test_a_leader_frame_slot_inside_the_turn_is_refused():
    data = generators.scenario_dict(3, 'path', 'line', seed=1, trajectory='circle',
                                    frame='leader')
    data['leader']['radius'] = 4.0
    data['followers'][2]['offset'] = [3.0, -5.0]    # slot 5 m left (p0 - R offset) of a
    #                                                 4 m radius left turn: beyond its centre
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    assert info.value.key == 'followers[2].offset' and 'turn' in info.value.reason


def test_offset_frame_is_checked():
    data = yaml.safe_load(PAPER.read_text())
    data['followers'][0]['offset_frame'] = 'body'
    with pytest.raises(ConfigError, match=r"followers\[0\].offset_frame: must be one of"):
        scenario_from_dict(data)


# -- actuator limits ------------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(v=st.floats(-5, 5), w=st.floats(-8, 8), tau_a=st.floats(-1e4, 1e4),
       tau_b=st.floats(-1e4, 1e4))
def test_motors_deliver_at_most_the_torque_limit_and_nothing_beyond_top_speed(v, w, tau_a,
                                                                               tau_b):
    left, right = model.body_to_wheel(
        model.saturate(ROBOT, np.array([v, w]), np.array([tau_a, tau_b])))
    limit = ROBOT.wheel_torque_max
    assert abs(left) <= limit + 1e-9 and abs(right) <= limit + 1e-9
    speed_left, speed_right = (v - ROBOT.b * w) / ROBOT.r, (v + ROBOT.b * w) / ROBOT.r
    for torque, speed in ((left, speed_left), (right, speed_right)):
        if speed >= ROBOT.wheel_speed_max:
            assert torque <= 1e-9            # no drive torque forwards at top speed
        if speed <= -ROBOT.wheel_speed_max:
            assert torque >= -1e-9


@pytest.mark.parametrize('lossless', [False, True])
def test_full_torque_cannot_drive_the_wheels_beyond_top_speed(lossless):
    robot = dataclasses.replace(ROBOT, d1=0.0, d2=0.0) if lossless else ROBOT
    state = np.zeros((3, 5))
    tau = np.array([[1e4, 0.0], [1e4, 3e3], [-1e4, -2e3]])    # far beyond the limits
    for k in range(600):
        state = model.integrate(robot, state, tau, np.zeros((3, 2, 4)), k * 0.01, 0.01, 10)
        v, w = state[:, 3], state[:, 4]
        wheels = np.abs(np.stack([(v - robot.b * w), (v + robot.b * w)])) / robot.r
        assert wheels.max() <= robot.wheel_speed_max * (1.0 + 1e-6)
    # without damping the wheels reach the top speed; with d1 = 10 the torque limit holds
    # them at about 18 rad/s (2.7 m/s), where the fading drive torque balances the damping
    assert wheels.max() > (0.97 if lossless else 0.9) * robot.wheel_speed_max


@pytest.mark.parametrize('kernel', ['compiled', 'interpreted'])
def test_plant_integrator_kernels_agree_with_limits_active(kernel):
    """The scalar RK4 loop equals the vectorised numpy one with the actuator limits active.

    Compiled as the plant runs it, or interpreted as the follower node does.
    """
    if kernel == 'compiled':
        pytest.importorskip('numba')
    rng = np.random.default_rng(4)
    state = rng.uniform(-1, 1, (40, 5)) * np.array([10, 10, 3, 3, 3])
    tau = rng.uniform(-400, 400, (40, 2))            # many wheels beyond the torque limit
    coeffs = rng.uniform(-0.5, 0.5, (40, 2, 4))
    previous = model._kernel
    try:
        assert model.use_kernel(kernel) == kernel
        scalar = model.integrate(ROBOT, state, tau, coeffs, 1.3, 0.01, 10)
        assert model.use_kernel('vectorised') == 'vectorised'
        vectorised = model.integrate(ROBOT, state, tau, coeffs, 1.3, 0.01, 10)
    finally:
        model._kernel = previous
    np.testing.assert_allclose(scalar, vectorised, rtol=0, atol=1e-12)


def test_follower_efforts_stay_within_the_torque_limit():
    data = yaml.safe_load(PAPER.read_text())
    data['robot']['wheel_torque_max'] = 40.0        # below the paper run's 57-82 N m peaks
    scn = scenario_from_dict(data)
    run = engine.run(scn, duration=10.0)
    assert np.abs(run.effort).max() <= 40.0
    assert np.isclose(np.abs(run.effort).max(), 40.0)    # the limit was reached
    assert np.all(np.isfinite(run.truth))


def test_robot_limits_are_optional_and_checked():
    data = yaml.safe_load(PAPER.read_text())
    assert 'wheel_torque_max' not in data['robot']
    assert SCN.robot.wheel_torque_max == 100.0 and SCN.robot.wheel_speed_max == 20.0
    bad = copy.deepcopy(data)
    bad['robot']['wheel_speed_max'] = 0.0
    with pytest.raises(ConfigError, match='robot.wheel_speed_max: must be positive'):
        scenario_from_dict(bad)


# -- no start-up jump -------------------------------------------------------------------------

def estimate_steps_within_bound(scn, run) -> None:
    """|dp| <= T (|v_hat| + u_p), |dtheta| <= T (|omega_hat| + u_theta) at every step."""
    g, period = scn.gains.estimator, scn.scenario.control_period
    est = run.leader_estimate
    dp = np.linalg.norm(np.diff(est[:, :, :2], axis=0), axis=-1)
    dth = np.abs(np.angle(np.exp(1j * np.diff(est[:, :, 2], axis=0))))
    assert np.all(dp <= period * (np.abs(est[:-1, :, 3]) + g.max_position_correction) + 1e-9)
    assert np.all(dth <= period * (np.abs(est[:-1, :, 4]) + g.max_heading_correction) + 1e-9)


def test_no_start_up_jump_in_the_leader_estimate_of_the_paper_scenario():
    """F1's estimate jumped 1.4 m at k = 1 (k_x e with its neighbours' 7 m disagreement)."""
    run = engine.run(SCN, duration=3.0)
    estimate_steps_within_bound(SCN, run)
    assert np.linalg.norm(np.diff(run.leader_estimate[:3, 0, :2], axis=0), axis=-1).max() < 0.05


@pytest.mark.parametrize('seed', range(4))
def test_estimate_steps_are_bounded_from_t0_on_generated_teams(seed):
    data = generators.scenario_dict(12, 'random', 'grid', leader_links=2, seed=seed,
                                    position_spread=4.0, heading_spread=3.0, duration=4.0)
    scn = scenario_from_dict(data)
    run = engine.run(scn)
    estimate_steps_within_bound(scn, run)
    # velocity estimates stay within the leader's range (convex updates), from rest
    v0 = run.leader[:, 3]
    assert run.leader_estimate[..., 3].max() <= v0.max() + 1e-9
    assert run.leader_estimate[..., 3].min() >= min(0.0, v0.min()) - 1e-9
