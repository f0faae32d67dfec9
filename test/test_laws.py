"""The control laws against the paper's claims: bounds, convergence, cancellation."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_control.core import dynamic, kinematic, leader, model, observer
from formation_control.core.angles import quaternion_to_yaw, roundtrip_yaw, wrap, yaw_to_quaternion
from formation_control.core.params import load_scenario

PAPER = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'
SCN = load_scenario(PAPER)
GAINS = SCN.gains.kinematic
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(errors=st.lists(finite, min_size=1, max_size=50),
       period=st.floats(min_value=1e-4, max_value=10.0),
       a=st.floats(min_value=1e-3, max_value=100.0), b=st.floats(min_value=1e-3, max_value=100.0),
       start=st.floats(min_value=-1.0, max_value=1.0))
def test_shunting_state_stays_within_bound_for_any_input(errors, period, a, b, start):
    gains = dataclasses.replace(GAINS, A=a, B=b)
    vs = np.array(start * b)
    for e in errors:
        vs = kinematic.shunting_step(vs, np.array(e), gains, period)
        assert -b <= vs <= b


@settings(max_examples=300, deadline=None)
@given(est=st.lists(st.floats(-50, 50), min_size=5, max_size=5),
       rate=st.lists(st.floats(-50, 50), min_size=5, max_size=5),
       pose=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
       pose_rate=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
       vs_frac=st.floats(-1.0, 1.0))
def test_velocity_command_never_exceeds_leader_speed_plus_k1_b(est, rate, pose, pose_rate,
                                                                vs_frac):
    out = kinematic.command('shunting', np.array(est), np.array(rate), np.array(pose),
                            np.array(pose_rate), np.array([3.0, 0.0]),
                            np.array(vs_frac * GAINS.B), GAINS)
    assert abs(out.cmd[0]) <= abs(est[3]) + GAINS.k1 * GAINS.B + 1e-12


def test_commands_start_at_zero_when_the_leader_estimate_starts_at_rest():
    est = np.array([10.0, -3.0, 0.4, 0.0, 0.0])    # far away, but v_hat0 = omega_hat0 = 0
    out = kinematic.command('shunting', est, np.zeros(5), np.zeros(3), np.zeros(3),
                            np.zeros(2), np.array(0.0), GAINS)
    np.testing.assert_array_equal(out.cmd, [0.0, 0.0])
    surge = kinematic.command('backstepping', est, np.zeros(5), np.zeros(3), np.zeros(3),
                              np.zeros(2), np.array(0.0), GAINS)
    assert surge.cmd[0] > 10.0    # backstepping jumps to k1 e_D at once


def test_command_rate_matches_finite_difference():
    """The analytic derivative fed forward to the torque loop is the real derivative."""
    est0 = np.array([1.0, 2.0, 0.3, 1.1, 0.2])
    rate = np.array([1.0, 0.4, 0.2, 0.3, -0.1])
    pose0 = np.array([-1.0, 1.5, 0.1])
    pose_rate = np.array([0.8, 0.1, 0.05])
    for kind in ('shunting', 'backstepping'):
        vs0 = np.array(0.3)
        out = kinematic.command(kind, est0, rate, pose0, pose_rate, np.zeros(2), vs0, GAINS)
        h = 1e-6
        vs1 = vs0 + h * out.shunting_rate
        out1 = kinematic.command(kind, est0 + h * rate, rate, pose0 + h * pose_rate, pose_rate,
                                 np.zeros(2), vs1, GAINS)
        np.testing.assert_allclose((out1.cmd - out.cmd) / h, out.cmd_rate, rtol=1e-4, atol=1e-5)


def test_torque_controller_cancels_the_model_exactly():
    robot = SCN.robot
    gains = SCN.gains.dynamic
    state = np.array([0.0, 0.0, 0.3, 0.8, -0.4])
    delta = np.array([0.3, -0.2])
    cmd, cmd_rate = np.array([1.2, 0.1]), np.array([0.5, -0.3])
    tau = dynamic.torque(robot, gains, cmd, cmd_rate, state[3:5], delta)
    deriv = model.state_derivative(robot, state, tau, delta)
    np.testing.assert_allclose(deriv[3], cmd_rate[0] + gains.k4 * (cmd[0] - state[3]))
    np.testing.assert_allclose(deriv[4], cmd_rate[1] + gains.k5 * (cmd[1] - state[4]))


def test_wheel_torque_conversion_is_invertible():
    body = np.array([[3.0, -1.0], [0.0, 2.5]])
    np.testing.assert_allclose(model.wheel_to_body(model.body_to_wheel(body)), body)


def test_open_loop_yaw_is_damped_and_coriolis_conserves_energy():
    robot = SCN.robot
    x = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    x = model.integrate(robot, x, np.zeros(2), np.zeros((2, 4)), 0.0, 1.0, 1000)
    assert abs(x[4]) < 1e-3     # eq 2 as printed would diverge at about 9.6 1/s
    lossless = dataclasses.replace(robot, d1=0.0, d2=0.0)
    x0 = np.array([0.0, 0.0, 0.0, 1.0, 0.8])
    x1 = model.integrate(lossless, x0, np.zeros(2), np.zeros((2, 4)), 0.0, 2.0, 2000)

    def energy(s):
        return lossless.m1 * s[3] ** 2 + lossless.b ** 2 * lossless.m2 * s[4] ** 2
    assert energy(x1) == pytest.approx(energy(x0), rel=1e-9)


@pytest.mark.parametrize('trajectory', ['sinusoid', 'line', 'circle', 'figure_eight'])
@pytest.mark.parametrize('heading', [0.0, 2.0, np.pi, -2.5])
def test_leader_states_are_consistent(trajectory, heading):
    params = leader.LeaderParams(trajectory=trajectory, origin=(1.0, -2.0), heading=heading,
                                 speed=1.2, amplitude=2.0 if trajectory == 'figure_eight'
                                 else 0.5, frequency=0.4, radius=3.0)
    t = np.linspace(0.0, 20.0, 20001)
    s = leader.leader_state(params, t)
    dt = t[1] - t[0]
    dx, dy = np.gradient(s[:, 0], dt), np.gradient(s[:, 1], dt)
    np.testing.assert_allclose(dx[1:-1], (s[:, 3] * np.cos(s[:, 2]))[1:-1], atol=2e-4)
    np.testing.assert_allclose(dy[1:-1], (s[:, 3] * np.sin(s[:, 2]))[1:-1], atol=2e-4)
    dth = np.gradient(np.unwrap(s[:, 2]), dt)
    np.testing.assert_allclose(dth[1:-1], s[1:-1, 4], atol=2e-3)
    assert s[0, 3] == 0.0 and np.all(s[1:, 3] > 0)      # ramps up from rest, always forward
    if trajectory == 'line':     # westbound (heading pi) included: travel is along heading
        np.testing.assert_allclose(wrap(s[:, 2] - heading), 0.0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(heading=st.floats(-np.pi, np.pi), speed=st.floats(0.2, 2.0),
       d1=st.floats(-1.0, 1.0), d2=st.floats(-0.5, 0.5))
def test_observer_converges_at_any_heading(heading, speed, d1, d2):
    """Rotation invariance (the eq 26 repair): a robot driving at any heading is observed."""
    robot, gains, period = SCN.robot, SCN.gains.observer, SCN.scenario.control_period
    truth = np.array([2.0, -1.0, heading, speed, 0.0])
    coeffs = np.array([[d1, 0, 0, 0], [d2, 0, 0, 0]], dtype=float)
    # torques that hold the speed against damping and the disturbance
    acc_v, acc_w = model.damping_terms(robot, speed, 0.0)
    g1, g2 = model.input_gains(robot)
    tau = np.array([(-acc_v - d1) / g1, (-acc_w - d2) / g2])
    xhat = observer.initial_estimate(truth[:3] + np.array([0.3, -0.2, 0.1]))
    for k in range(int(6.0 / period)):
        pose = truth[:3].copy()
        if k:
            xhat = observer.predict(robot, xhat, tau, period)
        xhat = observer.correct(xhat, pose, gains, period)
        truth = model.integrate(robot, truth, tau, coeffs, k * period, period, 10)
    assert abs(xhat[3] - truth[3]) < 1e-3
    assert abs(xhat[5] - d1) < 1e-2 and abs(xhat[6] - d2) < 1e-2
    assert abs(wrap(xhat[2] - truth[2])) < 1e-3


def test_observer_error_dynamics_hurwitz_with_paper_and_chosen_gains():
    for gains in (observer.ObserverGains(), SCN.gains.observer):
        assert observer.continuous_poles(SCN.robot, gains).real.max() < 0
        assert observer.discrete_radius(SCN.robot, gains, 0.01) < 1
    # the paper's gains are valid but slow (ERRATA): slowest pole near -0.1 1/s
    assert observer.continuous_poles(SCN.robot, observer.ObserverGains()).real.max() > -0.2


@settings(max_examples=100, deadline=None)
@given(theta=st.floats(-1e3, 1e3))
def test_yaw_quaternion_round_trip(theta):
    z, w = yaw_to_quaternion(theta)
    assert abs(wrap(quaternion_to_yaw(z, w) - theta)) < 1e-9
    assert roundtrip_yaw(theta) == pytest.approx(float(quaternion_to_yaw(z, w)))


def test_yaw_quaternion_roundtrip_is_exact_on_the_whole_circle():
    """Yaw -> quaternion -> yaw is the identity on (-pi, pi] to 1e-15."""
    theta = np.concatenate([np.linspace(-np.pi, np.pi, 10001), [0.0, np.pi, -np.pi, 1e-300]])
    z, w = yaw_to_quaternion(theta)
    np.testing.assert_allclose(z * z + w * w, 1.0, rtol=0, atol=1e-15)
    back = quaternion_to_yaw(z, w, np.zeros_like(z), np.zeros_like(z))
    np.testing.assert_allclose(back, theta, rtol=0, atol=1e-15)
    assert quaternion_to_yaw(*yaw_to_quaternion(0.3), 0.0, 0.0) == pytest.approx(0.3, abs=1e-16)
    # out of range headings come back wrapped
    assert quaternion_to_yaw(*yaw_to_quaternion(2 * np.pi + 0.5), 0.0, 0.0) == pytest.approx(0.5)


def test_quaternion_to_yaw_matches_scipy_for_general_rotations():
    """The yaw of a general 3-D rotation agrees with scipy."""
    rot = pytest.importorskip('scipy.spatial.transform').Rotation
    rng = np.random.default_rng(3)
    quats = rot.random(200, random_state=rng).as_quat()  # x, y, z, w
    yaw = quaternion_to_yaw(quats[:, 2], quats[:, 3], quats[:, 0], quats[:, 1])
    expected = rot.from_quat(quats).as_euler('ZYX')[:, 0]
    np.testing.assert_allclose(yaw, expected, atol=1e-12)


def test_observer_prediction_over_a_gap_is_step_by_step():
    """A realtime follower that lost 300 poses predicts over 3 s in 300 RK4 steps.

    One RK4 step over the whole gap overflowed (NaN in a follower SIGSTOPped 3 s);
    stepping once per period is the same integration as 300 single predictions.
    """
    robot = load_scenario(PAPER).robot
    period = 0.01
    xhat = np.array([0.0, 0.0, 0.3, 1.2, 0.5, 0.4, -0.3])
    tau = np.array([8.0, -3.0])
    one_by_one = xhat
    for _ in range(300):
        one_by_one = observer.predict(robot, one_by_one, tau, period)
    gap = observer.predict(robot, xhat, tau, period, 300)
    assert np.isfinite(gap).all()
    assert np.allclose(gap[:5], one_by_one[:5], atol=1e-6)
    assert np.array_equal(gap[5:], xhat[5:])          # the disturbance estimate is held


def test_a_follower_whose_state_went_non_finite_starts_again_from_the_pose():
    from formation_control.core.follower import Follower

    follower = Follower(SCN, 2)
    pose = np.array(SCN.follower(2).initial_pose, dtype=float)
    follower.step(0, pose, None, {})
    follower._state.xhat[:] = np.nan              # what an overflow leaves behind
    follower.step(1, pose, None, {})
    assert follower.resets == 1
    out = follower.step(2, pose, None, {})
    assert np.isfinite(out.effort).all() and np.isfinite(out.leader_estimate).all()
    assert follower.resets == 1
