"""Sampled stability of the kinematic tracking-error dynamics (eqs 30-35) at period T.

The kinematic command is computed once per control period from the errors of step k and
held until step k+1 (zero-order hold). Linearised about exact tracking of a leader moving
at speed v0 > 0 on a straight line (e = 0, V_s = 0; the velocity loop taken as tracking
its command, whose rate it feeds forward), the errors of eqs 30-31 split into two
channels (docs/paper-notes.md, "Sampled kinematic gains"):

- along track, de_D/dt = -(v_cmd - v0 cos e_theta) = -k1 V_s with the shunting state of
  eq 35 updated exactly over a period with e_D held (``kinematic.shunting_step``):

      e_D[k+1] = e_D[k] - T k1 V_s[k],
      V_s[k+1] = a V_s[k] + (1 - a) (B / A) e_D[k],     a = exp(-A T).

  Jury's conditions on [[1, -T k1], [(1 - a) B/A, a]] (trace 1 + a, determinant
  a + T k1 (1 - a) B/A) reduce to the determinant below 1: **k1 < A / (B T)**. The
  baselines (k1 e_D in place of k1 V_s) give e_D[k+1] = (1 - T k1) e_D[k]: **k1 < 2 / T**.
- lateral and heading, de_L/dt = v0 e_theta, de_theta/dt = -(omega_cmd - omega0) =
  -v0 (k2 e_L + k3 e_theta), sampled exactly with the command held: x[k+1] = (Phi - Gamma
  K) x[k] with Phi = [[1, v0 T], [0, 1]], Gamma = [v0 T^2 / 2, T], K = v0 [k2, k3]. Its
  spectral radius must be below 1 at every speed the leader reaches (checked at its peak
  speed and at fractions of it; at v0 -> 0 both eigenvalues tend to 1 from inside).

:func:`check_kinematic` refuses gains that fail either, naming the bound that would pass.
"""

from __future__ import annotations

import math

import numpy as np

from formation_control.core.design import Refusal
from formation_control.core.kinematic import KinematicGains
from formation_control.core.leader import LeaderParams, peak_speed

#: Fractions of the leader's peak speed at which the lateral channel is checked.
SPEED_FRACTIONS = (0.05, 0.1, 0.25, 0.5, 0.75, 1.0)


def along_track_limit(gains: KinematicGains, period: float, controller: str) -> float:
    """Largest k1 (exclusive) for which the sampled along-track error is stable."""
    if controller == 'shunting':
        return gains.A / (gains.B * period)
    return 2.0 / period


def along_track_matrix(gains: KinematicGains, period: float) -> np.ndarray:
    """Return the sampled along-track map of (e_D, V_s) with the shunting law (linearised)."""
    a = math.exp(-gains.A * period)
    return np.array([[1.0, -period * gains.k1],
                     [(1.0 - a) * gains.B / gains.A, a]])


def lateral_matrix(gains: KinematicGains, period: float, speed: float) -> np.ndarray:
    """Return the sampled lateral-heading map of (e_L, e_theta) at leader speed ``speed``."""
    phi = np.array([[1.0, speed * period], [0.0, 1.0]])
    gamma = np.array([[0.5 * speed * period ** 2], [period]])
    gain = speed * np.array([[gains.k2, gains.k3]])
    return phi - gamma @ gain


def radius(matrix: np.ndarray) -> float:
    """Spectral radius of a square matrix."""
    return float(np.abs(np.linalg.eigvals(matrix)).max())


def check_kinematic(gains: KinematicGains, period: float, controller: str,
                    leader: LeaderParams, duration: float) -> Refusal | None:
    """Refuse kinematic gains that are unstable when sampled (None: stable).

    The lateral channel is checked at the leader's speeds over [0, ``duration``].
    """
    limit = along_track_limit(gains, period, controller)
    if not gains.k1 < limit:
        law = 'A / (B T)' if controller == 'shunting' else '2 / T'
        return Refusal('gains.kinematic.k1',
                       f'along-track tracking error unstable when sampled at control_period '
                       f'{period} s ({controller} controller: k1 must be below {law} = '
                       f'{limit:.4g}, got {gains.k1}); lower k1 or the control period')
    peak = peak_speed(leader, duration)
    if peak <= 0 or not math.isfinite(peak):
        return None
    for fraction in SPEED_FRACTIONS:
        speed = fraction * peak
        rho = radius(lateral_matrix(gains, period, speed))
        if rho >= 1.0:
            return Refusal(
                'gains.kinematic.k3',
                f'lateral-heading tracking error unstable when sampled at control_period '
                f'{period} s at leader speed {speed:.3g} m/s (spectral radius {rho:.4g} >= 1 '
                f'with k2 = {gains.k2}, k3 = {gains.k3}); lower k2 and k3 (T v0 k3 well below '
                '2) or the control period')
    return None
