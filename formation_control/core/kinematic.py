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

Two additions of ours (docs/paper-notes.md, "Eqs 30-35"):

- omega_cmd is bounded: the law's value passes through ``bounded_turn``, the identity up
  to omega_max/2 and a tanh knee above it, so |omega_cmd| <= omega_max for any input
  (eq 34's k2 v0 e_L grows without bound with the lateral error).
- offsets in the leader's frame (``leader_frame``): the slot p0 - R(theta0) offset turns
  with the leader. It is tracked as a virtual robot at the slot, heading along the slot's
  velocity (``slot_reference``), with the paper's law at zero offset.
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
    omega_max: float = 4.0       # bound of |omega_cmd| [rad/s] (r w_max / b, section 4 robot)

#: Speed below which the leader-frame slot's heading follows the leader's [m/s]: the
#: curvature omega0 / v0 is regularised as omega0 v0 / (v0^2 + eps^2).
CURVATURE_SPEED = 0.05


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


def bounded_turn(omega: np.ndarray, omega_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Soft bound of a turn-rate command and its slope d(out)/d(omega).

    The identity for |omega| <= omega_max/2; above it knee + span tanh((|omega| - knee)/
    span), with knee = span = omega_max/2: continuous with its slope, strictly increasing,
    and |out| <= omega_max for any input.
    """
    knee = 0.5 * omega_max
    magnitude = np.abs(omega)
    if np.max(magnitude, initial=0.0) <= knee:      # the usual case: nothing to bound
        return omega, np.ones_like(magnitude)
    excess = magnitude - knee
    above = excess > 0
    squashed = np.tanh(np.where(above, excess, 0.0) / knee)
    out = np.where(above, np.sign(omega) * (knee + knee * squashed), omega)
    return out, np.where(above, 1.0 - squashed * squashed, 1.0)


def slot_reference(leader_est: np.ndarray, leader_rate: np.ndarray, offset: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Return the leader-frame slot as a virtual robot: state (..., 5) and its rate (..., 5).

    Slot p_s = p0 - R(theta0) offset. Its velocity in the leader's frame is (v0 + omega0
    dy, -omega0 dx): it heads at theta0 + phi, phi = atan2(-kappa dx, 1 + kappa dy) with
    the curvature kappa = omega0/v0 (regularised at low speed), and moves at the speed v_s
    along that heading. omega_s = omega0 + dphi/dt. The rates use the estimator's rates of
    v0 and omega0; their own derivatives (not available) are taken as zero in d/dt omega_s.
    """
    x0, y0, th0, v0, w0 = (leader_est[..., i] for i in range(5))
    dth0, dv0, dw0 = leader_rate[..., 2], leader_rate[..., 3], leader_rate[..., 4]
    dx, dy = offset[..., 0], offset[..., 1]
    c, s = np.cos(th0), np.sin(th0)
    rx, ry = c * dx - s * dy, s * dx + c * dy          # R(theta0) offset
    q = v0 * v0 + CURVATURE_SPEED ** 2
    kappa = w0 * v0 / q
    dkappa = (dw0 * v0 + w0 * dv0) / q - 2.0 * w0 * v0 * v0 * dv0 / (q * q)
    ddkappa = (2.0 * dw0 * dv0 / q - (4.0 * dw0 * v0 * v0 * dv0 + 6.0 * w0 * v0 * dv0 * dv0)
               / (q * q) + 8.0 * w0 * v0 ** 3 * dv0 * dv0 / q ** 3)
    num, den = -kappa * dx, 1.0 + kappa * dy
    phi = np.arctan2(num, den)
    size = num * num + den * den
    dphi_dkappa = -dx / size
    d2phi_dkappa2 = dx * (2.0 * kappa * dx * dx + 2.0 * dy * den) / (size * size)
    dphi = dphi_dkappa * dkappa
    ddphi = d2phi_dkappa2 * dkappa * dkappa + dphi_dkappa * ddkappa
    cp, sp = np.cos(phi), np.sin(phi)
    forward, lateral = v0 + w0 * dy, -w0 * dx
    v_s = forward * cp + lateral * sp
    dv_s = ((dv0 + dw0 * dy) * cp - dw0 * dx * sp
            + dphi * (-forward * sp + lateral * cp))
    state = stack_last(x0 - rx, y0 - ry, wrap(th0 + phi), v_s, w0 + dphi)
    rate = stack_last(leader_rate[..., 0] + dth0 * ry, leader_rate[..., 1] - dth0 * rx,
                      dth0 + dphi, dv_s, dw0 + ddphi)
    return state, rate


def command(kind: str, leader_est: np.ndarray, leader_rate: np.ndarray,
            own_pose: np.ndarray, own_rate: np.ndarray, offset: np.ndarray,
            vs: np.ndarray, gains: KinematicGains, leader_frame: np.ndarray | None = None
            ) -> KinematicOutput:
    """Velocity command of the chosen kinematic controller and its time derivative.

    leader_est/leader_rate (..., 5): the leader estimate and its rate (estimator);
    own_pose/own_rate (..., 3): the observer's pose estimate and its model rate;
    offset (..., 2): the formation offset; vs (...,): the shunting state;
    leader_frame (...,) bool: offsets in the leader's frame (default: all in the world frame).
    """
    if leader_frame is not None and np.any(leader_frame):
        ref, ref_rate = slot_reference(leader_est, leader_rate, offset)
        moving = np.asarray(leader_frame)[..., None]
        world = leader_est.copy()
        world[..., 0] -= offset[..., 0]
        world[..., 1] -= offset[..., 1]
        leader_est = np.where(moving, ref, world)
        leader_rate = np.where(moving, ref_rate, leader_rate)
        offset = np.zeros_like(offset)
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
    omega, slope = bounded_turn(omega, gains.omega_max)
    domega = slope * domega
    return KinematicOutput(cmd=stack_last(v, omega),
                           cmd_rate=stack_last(dv, domega),
                           errors=err, shunting_rate=dvs)
