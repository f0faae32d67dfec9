"""Nonlinear extended state observer (eqs 21-27) and the pose-difference baseline.

State X = [x, y, theta, v, omega, delta1, delta2]; the measurement is the pose
[x, y, theta]. Two repairs of eq 26, recorded in docs/paper-notes.md: the velocity and
delta1 rows are driven by the along-track innovation cos(th) ex + sin(th) ey (rotation
invariant) instead of ex + ey, and x and y are both corrected with c1.

Discretisation (sampled measurements, torque held): a prediction through the model of
eq 2 with the disturbance estimate as input (one RK4 step of the plant's integrator),
then a correction with the newest measurement, X+ = X- - T K (C X- - y). The error then evolves as
(I - T K C) expm(A T); ``params`` checks that both the continuous error dynamics are
Hurwitz and this discrete map is a contraction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_control.core.angles import wrap
from formation_control.core.model import RobotParams, integrate

OBSERVERS = ('eso', 'none')


@dataclass(frozen=True)
class ObserverGains:
    """Gains c1..c5 of the gain matrix K (eq 26)."""

    c1: float = 2.0
    c2: float = 5.0
    c3: float = 5.0
    c4: float = 5.0
    c5: float = 5.0


def initial_estimate(pose: np.ndarray) -> np.ndarray:
    """Observer state from a first pose: at rest, no disturbance. pose (..., 3)."""
    shape = pose.shape[:-1] + (7,)
    xhat = np.zeros(shape)
    xhat[..., :3] = pose
    return xhat


#: Most RK4 steps of one prediction (a gap of lost poses is integrated in steps of one period).
MAX_PREDICT_SUBSTEPS = 1000


def predict(robot: RobotParams, xhat: np.ndarray, tau_body: np.ndarray,
            period: float, steps: int = 1) -> np.ndarray:
    """Propagate the estimate over ``steps`` periods with the model (one RK4 step each).

    The disturbance estimate is held; the step is the plant's own integrator
    (``model.integrate``) with that constant disturbance. A gap of several periods (poses
    lost in a realtime run) is integrated in as many RK4 steps (at most
    :data:`MAX_PREDICT_SUBSTEPS`): one RK4 step over seconds is unstable and overflows.
    """
    coeffs = np.zeros(xhat.shape[:-1] + (2, 4))
    coeffs[..., 0] = xhat[..., 5:7]
    new = xhat.copy()
    substeps = min(max(int(steps), 1), MAX_PREDICT_SUBSTEPS)
    new[..., :5] = integrate(robot, xhat[..., :5], tau_body, coeffs, 0.0, steps * period,
                             substeps)
    new[..., 2] = wrap(new[..., 2])
    return new


def correct(xhat: np.ndarray, pose: np.ndarray, gains: ObserverGains,
            period: float) -> np.ndarray:
    """Correct the estimate with a measured pose (..., 3): X - T K (C X - y)."""
    ex = xhat[..., 0] - pose[..., 0]
    ey = xhat[..., 1] - pose[..., 1]
    eth = wrap(xhat[..., 2] - pose[..., 2])
    theta = xhat[..., 2]
    along = np.cos(theta) * ex + np.sin(theta) * ey
    new = xhat.copy()
    new[..., 0] -= period * gains.c1 * ex
    new[..., 1] -= period * gains.c1 * ey
    new[..., 2] = wrap(xhat[..., 2] - period * gains.c3 * eth)
    new[..., 3] -= period * gains.c2 * along
    new[..., 4] -= period * gains.c3 * eth
    new[..., 5] -= period * gains.c4 * along
    new[..., 6] -= period * gains.c5 * eth
    return new


def pose_difference(previous_pose: np.ndarray | None, pose: np.ndarray,
                    period: float) -> np.ndarray:
    """Baseline without observer: pose as measured, velocities from pose differences.

    No disturbance estimate (zeros), so the torque controller cannot compensate it.
    """
    xhat = initial_estimate(pose)
    if previous_pose is not None:
        dx = pose[..., 0] - previous_pose[..., 0]
        dy = pose[..., 1] - previous_pose[..., 1]
        xhat[..., 3] = (np.cos(pose[..., 2]) * dx + np.sin(pose[..., 2]) * dy) / period
        xhat[..., 4] = wrap(pose[..., 2] - previous_pose[..., 2]) / period
    return xhat


def error_matrices(robot: RobotParams, gains: ObserverGains) -> tuple[np.ndarray, np.ndarray]:
    """Linearised error dynamics at rest: open-loop A and the injection K C.

    Error z = [e_along, e_theta, v~, omega~, delta1~, delta2~] (the lateral position error
    decays on its own as exp(-c1 t)).
    """
    m1, m2, d1, d2, b = robot.m1, robot.m2, robot.d1, robot.d2, robot.b
    a_open = np.zeros((6, 6))
    a_open[0, 2] = a_open[1, 3] = 1.0
    a_open[2, 2], a_open[2, 3] = -d1 / (2 * m1), -b * d2 / (2 * m1)
    a_open[3, 2], a_open[3, 3] = -d2 / (2 * b * m2), -b * d1 / (2 * m2)
    a_open[2, 4] = a_open[3, 5] = 1.0
    kc = np.zeros((6, 6))
    kc[0, 0], kc[2, 0], kc[4, 0] = gains.c1, gains.c2, gains.c4
    kc[1, 1], kc[3, 1], kc[5, 1] = gains.c3, gains.c3, gains.c5
    return a_open, kc


def continuous_poles(robot: RobotParams, gains: ObserverGains) -> np.ndarray:
    """Eigenvalues of the continuous error dynamics A - K C (plus -c1, lateral)."""
    a_open, kc = error_matrices(robot, gains)
    return np.append(np.linalg.eigvals(a_open - kc), -gains.c1)


def expm(matrix: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of its Taylor series.

    Scaled to a 1-norm <= 1/2, 18 terms leave a truncation error below 1e-22 of the scaled
    exponential; enough for the stability checks here, and no scipy import (~30 MB and
    0.15 s in every node) for one 6x6 exponential at load.
    """
    norm = float(np.abs(matrix).sum(axis=0).max()) if matrix.size else 0.0
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    scaled = matrix / 2.0 ** squarings
    result = term = np.eye(matrix.shape[0])
    for k in range(1, 19):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def discrete_radius(robot: RobotParams, gains: ObserverGains, period: float) -> float:
    """Spectral radius of the sampled error map (I - T K C) expm(A T)."""
    a_open, kc = error_matrices(robot, gains)
    step = (np.eye(6) - period * kc) @ expm(a_open * period)
    lateral = abs(1.0 - period * gains.c1)
    return float(max(np.abs(np.linalg.eigvals(step)).max(), lateral))
