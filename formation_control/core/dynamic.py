"""Torque controller (eq 36), made consistent with the model of eq 2.

tau_a and tau_b cancel the model's damping and Coriolis terms evaluated at the observer's
velocity estimates, cancel the estimated disturbance, feed forward the derivative of the
velocity command and add proportional velocity feedback:

    tau_a = 2 m1 / r (dv_cmd + (d1 v + b d2 w) / (2 m1) - b c w^2 / m1 - delta1 + k4 (v_cmd - v))
    tau_b = 2 m2 / r (dw_cmd + (d2 v / b + b d1 w) / (2 m2) + c v w / (b m2) - delta2
                      + k5 (w_cmd - w))

so that, with exact estimates, dv/dt = dv_cmd + k4 (v_cmd - v) (likewise omega), which is
the error dynamics of the stability argument (eq 40). See docs/paper-notes.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_control.core.angles import stack_last
from formation_control.core.model import RobotParams, damping_terms, input_gains


@dataclass(frozen=True)
class DynamicGains:
    """Velocity-loop gains k4, k5 of eq 36."""

    k4: float = 5.0
    k5: float = 5.0


def torque(robot: RobotParams, gains: DynamicGains, cmd: np.ndarray, cmd_rate: np.ndarray,
           velocity: np.ndarray, disturbance_est: np.ndarray) -> np.ndarray:
    """Body torques [tau_a, tau_b] (..., 2) from command, its rate, v/omega and delta estimates."""
    v, w = velocity[..., 0], velocity[..., 1]
    acc_v, acc_w = damping_terms(robot, v, w)
    g1, g2 = input_gains(robot)
    want_v = cmd_rate[..., 0] + gains.k4 * (cmd[..., 0] - v)
    want_w = cmd_rate[..., 1] + gains.k5 * (cmd[..., 1] - w)
    tau_a = (want_v - acc_v - disturbance_est[..., 0]) / g1
    tau_b = (want_w - acc_w - disturbance_est[..., 1]) / g2
    return stack_last(tau_a, tau_b)
