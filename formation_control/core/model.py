"""Robot model: kinematics (eq 1), dynamics with disturbances (eq 2), integrator.

The dynamics are eq 2 with the two sign repairs recorded in docs/paper-notes.md: the
yaw damping is -b d1/(2 m2) omega (damping, not anti-damping) and the yaw Coriolis term
is -c v omega/(b m2) (as in eq 23; with it the Coriolis terms exchange energy between
the translational and rotational modes without creating any).

Actuator limits (ours; the paper has none): each wheel's motor delivers at most
``wheel_torque_max`` in either direction, and its drive torque fades linearly to zero over
the last ``SPEED_BAND`` of ``wheel_speed_max`` (a motor at its top speed cannot push
harder; braking is always available). The plant integrator applies them at every RK4
stage from the wheel speeds (v -+ b omega)/r, so the robot cannot be driven beyond its
top wheel speed, whatever the controller asks (an external disturbance can still push it,
as it can a real robot).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_control.core.angles import stack_last


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of one robot (eq 2)."""

    m1: float = 0.36       # effective mass [kg]
    m2: float = 0.3892     # effective rotational inertia [kg m^2]
    d1: float = 10.0       # viscous damping, translation [N s/m]
    d2: float = 0.0        # viscous damping, cross term [N m s]
    b: float = 0.75        # half wheelbase [m]
    c: float = 0.135       # Coriolis / centripetal coefficient [-]
    r: float = 0.15        # wheel radius [m]
    # Actuator limits (optional keys). Torques use eq 2's convention (input gain r/(2 m),
    # about 1/r^2 = 44 times a physical wheel model's: 100 here is about 2.3 N m at a real
    # wheel). The section 4 scenario peaks at 82 N m and 15.4 rad/s (2.3 m/s at the rim).
    # Against d1 = 10 the torque limit holds the robot at about 18 rad/s (2.7 m/s).
    wheel_torque_max: float = 100.0   # per wheel [N m]
    wheel_speed_max: float = 20.0     # per wheel [rad/s]: 3 m/s rim speed at r = 0.15 m

#: Fraction of the top wheel speed over which the drive torque fades to zero.
SPEED_BAND = 0.1


@dataclass(frozen=True)
class Sinusoid:
    """A scalar signal bias + amplitude sin(frequency t + phase)."""

    bias: float = 0.0
    amplitude: float = 0.0
    frequency: float = 0.0
    phase: float = 0.0


@dataclass(frozen=True)
class DisturbanceParams:
    """Disturbances delta1 [m/s^2] and delta2 [rad/s^2] of eq 2."""

    delta1: Sinusoid = Sinusoid()
    delta2: Sinusoid = Sinusoid()


def sinusoid_arrays(signals: list[Sinusoid]) -> np.ndarray:
    """Stack sinusoid parameters to an array (..., 4) of bias, amplitude, frequency, phase."""
    return np.array([[s.bias, s.amplitude, s.frequency, s.phase] for s in signals], dtype=float)


def disturbance(coeffs: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """Evaluate disturbances; ``coeffs`` (..., 2, 4) -> (..., 2) at time t."""
    return coeffs[..., 0] + coeffs[..., 1] * np.sin(coeffs[..., 2] * t + coeffs[..., 3])


def _accelerations(m1: float, m2: float, d1: float, d2: float, b: float, c: float, r: float,
                   v: Any, omega: Any, tau_a: Any, tau_b: Any, delta1: Any, delta2: Any
                   ) -> tuple[Any, Any]:
    """Eq 2 (with the repairs above): dv/dt and domega/dt.

    Plain arithmetic, so the same source serves numpy arrays (the observer, the torque
    controller's model) and scalars inside the compiled plant integrator.
    """
    acc_v = -(d1 * v + b * d2 * omega) / (2.0 * m1) + b * c * omega * omega / m1
    acc_w = -(d2 * v / b + b * d1 * omega) / (2.0 * m2) - c * v * omega / (b * m2)
    return (acc_v + r / (2.0 * m1) * tau_a + delta1,
            acc_w + r / (2.0 * m2) * tau_b + delta2)


def _constants(robot: RobotParams
               ) -> tuple[float, float, float, float, float, float, float]:
    return (robot.m1, robot.m2, robot.d1, robot.d2, robot.b, robot.c, robot.r)


def _limits(robot: RobotParams) -> tuple[float, float]:
    return (robot.wheel_torque_max, robot.wheel_speed_max)


def _saturate(b: float, r: float, torque_max: float, speed_max: float, v: Any, omega: Any,
              tau_a: Any, tau_b: Any) -> tuple[Any, Any]:
    """Body torques [tau_a, tau_b] the motors deliver at body velocity (v, omega).

    Plain arithmetic and ufuncs, so that the same source serves numpy arrays and the
    compiled plant integrator's scalars.
    """
    band = SPEED_BAND * speed_max
    speed_left, speed_right = (v - b * omega) / r, (v + b * omega) / r
    left = np.minimum(np.maximum(
        0.5 * (tau_a - tau_b),
        -torque_max * np.minimum(1.0, np.maximum(0.0, (speed_max + speed_left) / band))),
        torque_max * np.minimum(1.0, np.maximum(0.0, (speed_max - speed_left) / band)))
    right = np.minimum(np.maximum(
        0.5 * (tau_a + tau_b),
        -torque_max * np.minimum(1.0, np.maximum(0.0, (speed_max + speed_right) / band))),
        torque_max * np.minimum(1.0, np.maximum(0.0, (speed_max - speed_right) / band)))
    return left + right, right - left


def saturate(robot: RobotParams, velocity: np.ndarray, tau_body: np.ndarray) -> np.ndarray:
    """Body torques (..., 2) the motors deliver at velocities [v, omega] (..., 2)."""
    tau_a, tau_b = _saturate(robot.b, robot.r, *_limits(robot), velocity[..., 0],
                             velocity[..., 1], tau_body[..., 0], tau_body[..., 1])
    return stack_last(tau_a, tau_b)


def clip_wheel_torques(robot: RobotParams, tau_wheels: np.ndarray) -> np.ndarray:
    """Wheel torques [left, right] (..., 2) clipped to +-wheel_torque_max."""
    return np.clip(tau_wheels, -robot.wheel_torque_max, robot.wheel_torque_max)


def damping_terms(robot: RobotParams, v: np.ndarray, omega: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Velocity-dependent accelerations of eq 2 (damping + Coriolis), without inputs."""
    return _accelerations(*_constants(robot), v, omega, 0.0, 0.0, 0.0, 0.0)


def input_gains(robot: RobotParams) -> tuple[float, float]:
    """Input gains r/(2 m1) and r/(2 m2) of eq 2 (tau_a -> dv/dt, tau_b -> domega/dt)."""
    return robot.r / (2.0 * robot.m1), robot.r / (2.0 * robot.m2)


def state_derivative(robot: RobotParams, state: np.ndarray, tau: np.ndarray,
                     delta: np.ndarray) -> np.ndarray:
    """Time derivative of [x, y, theta, v, omega] (eqs 1-2), arrays (..., 5)."""
    theta, v, omega = state[..., 2], state[..., 3], state[..., 4]
    acc_v, acc_w = _accelerations(*_constants(robot), v, omega, tau[..., 0], tau[..., 1],
                                  delta[..., 0], delta[..., 1])
    return stack_last(v * np.cos(theta), v * np.sin(theta), omega, acc_v, acc_w)


def wheel_to_body(tau_wheels: np.ndarray) -> np.ndarray:
    """Wheel torques [left, right] -> [tau_a, tau_b] = [L + R, R - L].

    tau_b = R - L so that a positive tau_b turns the robot counter-clockwise (positive
    omega) for a left wheel at +b; the paper writes L - R (see docs/paper-notes.md).
    """
    left, right = tau_wheels[..., 0], tau_wheels[..., 1]
    return stack_last(left + right, right - left)


def body_to_wheel(tau_body: np.ndarray) -> np.ndarray:
    """Inverse of ``wheel_to_body``: [tau_a, tau_b] -> [left, right]."""
    tau_a, tau_b = tau_body[..., 0], tau_body[..., 1]
    return stack_last(0.5 * (tau_a - tau_b), 0.5 * (tau_a + tau_b))


def _integrate_rk4(consts: tuple[float, float, float, float, float, float, float],
                   limits: tuple[float, float], state: np.ndarray, tau: np.ndarray,
                   coeffs: np.ndarray, t0: float, period: float, substeps: int,
                   out: np.ndarray) -> None:
    """RK4 over one control period for each robot, scalar loops (compiled when possible).

    state (n, 5), tau (n, 2) held (the commanded torque; the actuator limits are applied
    at every stage), coeffs (n, 2, 4) disturbance sinusoids; writes ``out``.
    """
    m1, m2, d1, d2, b, c, r = consts
    tmax, smax = limits
    h = period / substeps
    for i in range(state.shape[0]):
        x, y, th, v, w = state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4]
        ta, tb = tau[i, 0], tau[i, 1]
        for j in range(substeps):
            t = t0 + j * h
            dist = np.empty(6)
            for q, tq in enumerate((t, t + 0.5 * h, t + h)):
                for ch in range(2):
                    dist[2 * q + ch] = (coeffs[i, ch, 0] + coeffs[i, ch, 1]
                                        * math.sin(coeffs[i, ch, 2] * tq + coeffs[i, ch, 3]))
            sa, sb = _sat(b, r, tmax, smax, v, w, ta, tb)
            a1v, a1w = _accel(m1, m2, d1, d2, b, c, r, v, w, sa, sb, dist[0], dist[1])
            k1 = (v * math.cos(th), v * math.sin(th), w, a1v, a1w)
            th2, v2, w2 = th + 0.5 * h * k1[2], v + 0.5 * h * a1v, w + 0.5 * h * a1w
            sa, sb = _sat(b, r, tmax, smax, v2, w2, ta, tb)
            a2v, a2w = _accel(m1, m2, d1, d2, b, c, r, v2, w2, sa, sb, dist[2], dist[3])
            k2 = (v2 * math.cos(th2), v2 * math.sin(th2), w2, a2v, a2w)
            th3, v3, w3 = th + 0.5 * h * k2[2], v + 0.5 * h * a2v, w + 0.5 * h * a2w
            sa, sb = _sat(b, r, tmax, smax, v3, w3, ta, tb)
            a3v, a3w = _accel(m1, m2, d1, d2, b, c, r, v3, w3, sa, sb, dist[2], dist[3])
            k3 = (v3 * math.cos(th3), v3 * math.sin(th3), w3, a3v, a3w)
            th4, v4, w4 = th + h * k3[2], v + h * a3v, w + h * a3w
            sa, sb = _sat(b, r, tmax, smax, v4, w4, ta, tb)
            a4v, a4w = _accel(m1, m2, d1, d2, b, c, r, v4, w4, sa, sb, dist[4], dist[5])
            k4 = (v4 * math.cos(th4), v4 * math.sin(th4), w4, a4v, a4w)
            x += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            y += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            th += h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            v += h / 6.0 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
            w += h / 6.0 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4] = x, y, th, v, w


# The plant's inner loop is compiled with numba when it is there (a 30-100x faster engine),
# on first use: importing the core never imports numba, so a process that does not
# integrate many robots (a follower node: one robot's observer prediction per step) can
# keep the interpreted loop and stay small (numba and llvmlite are ~100 MB of RSS).
_accel: Callable[..., tuple[Any, Any]] = _accelerations
_sat: Callable[..., tuple[Any, Any]] = _saturate
_integrate_compiled: Callable[..., None] | None = None
_kernel: str | None = None       # 'compiled', 'interpreted' or 'vectorised', once chosen


def use_kernel(kind: str) -> str:
    """Choose how ``integrate`` runs; return the kind in use.

    ``compiled``: numba (``vectorised`` without it); ``interpreted``: the same scalar loop in
    Python (no numba import; the fastest for one robot without numba); ``vectorised``: numpy
    over all robots at once. All three compute the same RK4 scheme (to round-off).
    """
    global _accel, _sat, _integrate_compiled, _kernel
    if kind not in ('compiled', 'interpreted', 'vectorised'):
        raise ValueError(f'unknown integration kernel {kind!r}')
    if kind == 'compiled' and _integrate_compiled is None:
        try:
            import numba
        except ImportError:     # pragma: no cover - the numpy loop instead
            kind = 'vectorised'
        else:
            _accel = numba.njit(cache=True)(_accelerations)
            _sat = numba.njit(cache=True)(_saturate)
            _integrate_compiled = numba.njit(cache=True)(_integrate_rk4)
            # compile (or load from numba's cache) now, not inside the first control step
            one = np.zeros((1, 5))
            _integrate_compiled((1.0,) * 7, (1.0, 1.0), one, np.zeros((1, 2)),
                                np.zeros((1, 2, 4)), 0.0, 0.01, 1, np.empty_like(one))
    _kernel = kind
    return kind


def integrate(robot: RobotParams, state: np.ndarray, tau_body: np.ndarray,
              disturbance_coeffs: np.ndarray, t0: float, period: float,
              substeps: int) -> np.ndarray:
    """Advance the plant over one control period with RK4 sub-steps, torque held (ZOH).

    The disturbance is evaluated at every RK4 stage time, so it is a true function of
    time, not a held sample. Arrays (..., 5), (..., 2), (..., 2, 4).
    """
    shape = state.shape
    flat = np.ascontiguousarray(state, dtype=float).reshape(-1, 5)
    if tau_body.shape != shape[:-1] + (2,):
        tau_body = np.broadcast_to(tau_body, shape[:-1] + (2,))
    if disturbance_coeffs.shape != shape[:-1] + (2, 4):
        disturbance_coeffs = np.broadcast_to(disturbance_coeffs, shape[:-1] + (2, 4))
    tau = np.ascontiguousarray(tau_body, dtype=float).reshape(-1, 2)
    coeffs = np.ascontiguousarray(disturbance_coeffs, dtype=float).reshape(-1, 2, 4)
    out = np.empty_like(flat)
    kernel = _kernel or use_kernel('compiled')
    if kernel == 'vectorised':
        _integrate_vectorised(robot, flat, tau, coeffs, t0, period, substeps, out)
    else:
        run = _integrate_compiled if kernel == 'compiled' else _integrate_rk4
        assert run is not None
        run(_constants(robot), _limits(robot), flat, tau, coeffs, float(t0), float(period),
            int(substeps), out)
    return out.reshape(shape)


def _integrate_vectorised(robot: RobotParams, state: np.ndarray, tau: np.ndarray,
                          coeffs: np.ndarray, t0: float, period: float, substeps: int,
                          out: np.ndarray) -> None:
    """Numpy version of ``_integrate_rk4`` (same scheme) for machines without numba."""
    h = period / substeps
    x = state

    def rate(s: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return state_derivative(robot, s, saturate(robot, s[..., 3:5], tau), delta)

    for j in range(substeps):
        t = t0 + j * h
        k1 = rate(x, disturbance(coeffs, t))
        d_mid = disturbance(coeffs, t + 0.5 * h)
        k2 = rate(x + 0.5 * h * k1, d_mid)
        k3 = rate(x + 0.5 * h * k2, d_mid)
        k4 = rate(x + h * k3, disturbance(coeffs, t + h))
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[...] = x
