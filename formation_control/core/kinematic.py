"""Kinematic controllers: the bioinspired shunting-model law (eqs 30-35) and baselines.

Tracking error (eq 30) from the leader estimate and the follower's own observer
estimate, rotated into the follower's frame by its estimated heading (eq 31; the paper
writes the true heading, which a follower does not have):

    e_D, e_L = R(theta_hat) [x0_hat - x_hat - dx, y0_hat - y_hat - dy],
    e_theta = wrap(theta0_hat - theta_hat).

Proposed (eqs 34-35), with the leader speed *estimate* in every term:

    v_cmd = v0_hat cos(e_theta) + k1 V_s,
    omega_cmd = omega0_hat + k2 v0_hat e_L + k3 v0_hat sin(e_theta),
    dV_s/dt = -(A + |e_D|) V_s + B e_D     (|V_s| <= B for ever once |V_s(0)| <= B).

Backstepping replaces k1 V_s by k1 e_D; SMC adds eta sign(.) switching terms to the
backstepping law. Every controller also returns the time derivative of its command,
computed from the rates of its inputs, which the torque controller feeds forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_control.core.angles import stack_last, wrap

CONTROLLERS = ('shunting', 'backstepping', 'smc')


@dataclass(frozen=True)
class KinematicGains:
    """Gains of eqs 34-35 and of the SMC switching terms."""

    k1: float = 2.0
    k2: float = 4.0
    k3: float = 4.0
    A: float = 2.0               # shunting decay rate  # noqa: N815 (the paper's name)
    B: float = 1.0               # shunting bound       # noqa: N815
    smc_eta_v: float = 0.5       # SMC switching gain on e_D [m/s]
    smc_eta_omega: float = 0.5   # SMC switching gain on e_theta [rad/s]


@dataclass
class KinematicOutput:
    """Command, its time derivative, the tracking errors and the shunting rate."""

    cmd: np.ndarray        # (..., 2) v_cmd, omega_cmd
    cmd_rate: np.ndarray   # (..., 2) d/dt of the command
    errors: np.ndarray     # (..., 3) e_D, e_L, e_theta
    shunting_rate: np.ndarray   # (...,) dV_s/dt (zero for the baselines)


def pose_rate(heading_and_velocity: np.ndarray) -> np.ndarray:
    """Kinematics (eq 1): [theta, v, omega] (..., 3) -> d/dt [x, y, theta] (..., 3)."""
    theta, v, omega = (heading_and_velocity[..., i] for i in range(3))
    return stack_last(v * np.cos(theta), v * np.sin(theta), omega)


def tracking_errors(leader_est: np.ndarray, own_pose: np.ndarray, offset: np.ndarray
                    ) -> np.ndarray:
    """Errors e_D, e_L, e_theta (eqs 30-31), arrays (..., 3)."""
    ex = leader_est[..., 0] - own_pose[..., 0] - offset[..., 0]
    ey = leader_est[..., 1] - own_pose[..., 1] - offset[..., 1]
    c, s = np.cos(own_pose[..., 2]), np.sin(own_pose[..., 2])
    return stack_last(c * ex + s * ey, -s * ex + c * ey,
                     wrap(leader_est[..., 2] - own_pose[..., 2]))


def tracking_error_rates(errors: np.ndarray, leader_rate: np.ndarray, own_pose: np.ndarray,
                         own_rate: np.ndarray) -> np.ndarray:
    """Time derivative of (e_D, e_L, e_theta) from the rates of both estimates."""
    dex = leader_rate[..., 0] - own_rate[..., 0]
    dey = leader_rate[..., 1] - own_rate[..., 1]
    c, s = np.cos(own_pose[..., 2]), np.sin(own_pose[..., 2])
    dth = own_rate[..., 2]
    return stack_last(dth * errors[..., 1] + c * dex + s * dey,
                     -dth * errors[..., 0] - s * dex + c * dey,
                     leader_rate[..., 2] - own_rate[..., 2])


def shunting_rate(vs: np.ndarray, e_d: np.ndarray, gains: KinematicGains) -> np.ndarray:
    """Right-hand side of the shunting model, eq 35."""
    return -(gains.A + np.abs(e_d)) * vs + gains.B * e_d


def shunting_step(vs: np.ndarray, e_d: np.ndarray, gains: KinematicGains,
                  period: float) -> np.ndarray:
    """Exact update of eq 35 over one period with e_D held.

    The result is a convex combination of V_s and the equilibrium B e/(A + |e|), both in
    [-B, B], so the bound holds at any step size and for any input.
    """
    rate = gains.A + np.abs(e_d)
    equilibrium = gains.B * e_d / rate
    return equilibrium + (vs - equilibrium) * np.exp(-rate * period)


def command(kind: str, leader_est: np.ndarray, leader_rate: np.ndarray,
            own_pose: np.ndarray, own_rate: np.ndarray, offset: np.ndarray,
            vs: np.ndarray, gains: KinematicGains) -> KinematicOutput:
    """Velocity command of the chosen kinematic controller and its time derivative.

    leader_est/leader_rate (..., 5): the leader estimate and its rate (estimator);
    own_pose/own_rate (..., 3): the observer's pose estimate and its model rate;
    offset (..., 2): the formation offset; vs (...,): the shunting state.
    """
    err = tracking_errors(leader_est, own_pose, offset)
    derr = tracking_error_rates(err, leader_rate, own_pose, own_rate)
    e_d, e_l, e_th = err[..., 0], err[..., 1], err[..., 2]
    v0, w0 = leader_est[..., 3], leader_est[..., 4]
    dv0, dw0 = leader_rate[..., 3], leader_rate[..., 4]
    cos_th, sin_th = np.cos(e_th), np.sin(e_th)

    v_ff = v0 * cos_th
    dv_ff = dv0 * cos_th - v0 * sin_th * derr[..., 2]
    omega = w0 + gains.k2 * v0 * e_l + gains.k3 * v0 * sin_th
    domega = (dw0 + gains.k2 * (dv0 * e_l + v0 * derr[..., 1])
              + gains.k3 * (dv0 * sin_th + v0 * cos_th * derr[..., 2]))
    dvs = np.zeros_like(e_d)
    if kind == 'shunting':
        dvs = shunting_rate(vs, e_d, gains)
        v = v_ff + gains.k1 * vs
        dv = dv_ff + gains.k1 * dvs
    elif kind in ('backstepping', 'smc'):
        v = v_ff + gains.k1 * e_d
        dv = dv_ff + gains.k1 * derr[..., 0]
        if kind == 'smc':
            # The switching terms' derivative is zero almost everywhere.
            v = v + gains.smc_eta_v * np.sign(e_d)
            omega = omega + gains.smc_eta_omega * np.sign(e_th)
    else:
        raise ValueError(f'unknown kinematic controller {kind!r}; choose one of {CONTROLLERS}')
    return KinematicOutput(cmd=stack_last(v, omega),
                           cmd_rate=stack_last(dv, domega),
                           errors=err, shunting_rate=dvs)
