"""Robot model: kinematics (eq 1), dynamics with disturbances (eq 2), integrator.

The dynamics are eq 2 with the two sign repairs recorded in docs/paper-notes.md: the
yaw damping is -b d1/(2 m2) omega (damping, not anti-damping) and the yaw Coriolis term
is -c v omega/(b m2) (as in eq 23; with it the Coriolis terms exchange energy between
the translational and rotational modes without creating any).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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


def damping_terms(robot: RobotParams, v: np.ndarray, omega: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Velocity-dependent accelerations of eq 2 (damping + Coriolis), without inputs."""
    m1, m2, d1, d2, b, c = robot.m1, robot.m2, robot.d1, robot.d2, robot.b, robot.c
    acc_v = -(d1 * v + b * d2 * omega) / (2.0 * m1) + b * c * omega ** 2 / m1
    acc_w = -(d2 * v / b + b * d1 * omega) / (2.0 * m2) - c * v * omega / (b * m2)
    return acc_v, acc_w


def input_gains(robot: RobotParams) -> tuple[float, float]:
    """Input gains r/(2 m1) and r/(2 m2) of eq 2 (tau_a -> dv/dt, tau_b -> domega/dt)."""
    return robot.r / (2.0 * robot.m1), robot.r / (2.0 * robot.m2)


def state_derivative(robot: RobotParams, state: np.ndarray, tau: np.ndarray,
                     delta: np.ndarray) -> np.ndarray:
    """Time derivative of [x, y, theta, v, omega] (eqs 1-2), arrays (..., 5)."""
    theta, v, omega = state[..., 2], state[..., 3], state[..., 4]
    acc_v, acc_w = damping_terms(robot, v, omega)
    g1, g2 = input_gains(robot)
    return np.stack([
        v * np.cos(theta),
        v * np.sin(theta),
        omega,
        acc_v + g1 * tau[..., 0] + delta[..., 0],
        acc_w + g2 * tau[..., 1] + delta[..., 1],
    ], axis=-1)


def wheel_to_body(tau_wheels: np.ndarray) -> np.ndarray:
    """Wheel torques [left, right] -> [tau_a, tau_b] = [L + R, R - L].

    tau_b = R - L so that a positive tau_b turns the robot counter-clockwise (positive
    omega) for a left wheel at +b; the paper writes L - R (see docs/paper-notes.md).
    """
    left, right = tau_wheels[..., 0], tau_wheels[..., 1]
    return np.stack([left + right, right - left], axis=-1)


def body_to_wheel(tau_body: np.ndarray) -> np.ndarray:
    """Inverse of ``wheel_to_body``: [tau_a, tau_b] -> [left, right]."""
    tau_a, tau_b = tau_body[..., 0], tau_body[..., 1]
    return np.stack([0.5 * (tau_a - tau_b), 0.5 * (tau_a + tau_b)], axis=-1)


def integrate(robot: RobotParams, state: np.ndarray, tau_body: np.ndarray,
              disturbance_coeffs: np.ndarray, t0: float, period: float,
              substeps: int) -> np.ndarray:
    """Advance the plant over one control period with RK4 sub-steps, torque held (ZOH).

    The disturbance is evaluated at every RK4 stage time, so it is a true function of
    time, not a held sample.
    """
    h = period / substeps
    x = state
    for j in range(substeps):
        t = t0 + j * h
        k1 = state_derivative(robot, x, tau_body, disturbance(disturbance_coeffs, t))
        d_mid = disturbance(disturbance_coeffs, t + 0.5 * h)
        k2 = state_derivative(robot, x + 0.5 * h * k1, tau_body, d_mid)
        k3 = state_derivative(robot, x + 0.5 * h * k2, tau_body, d_mid)
        k4 = state_derivative(robot, x + h * k3, tau_body,
                              disturbance(disturbance_coeffs, t + h))
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
