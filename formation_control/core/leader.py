"""Reference trajectories of the (virtual) leader.

A trajectory is a geometric path p(s) with analytic p'(s), p''(s), travelled with a
time warp s(t) whose speed ramps up smoothly: s'(t) = 1 - exp(-lam t) (section 4's
"v0(t) = v0 (1 - e^{-2t})", applied to the path parameter so that position, heading
and velocities stay mutually consistent). ``lam = 0`` disables the ramp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_control.core.angles import stack_last


@dataclass(frozen=True)
class LeaderParams:
    """Leader trajectory; which fields matter depends on ``trajectory``."""

    trajectory: str = 'sinusoid'      # sinusoid | line | circle | figure_eight
    origin: tuple[float, float] = (0.0, 0.0)   # start point; the centre for a circle
    heading: float = 0.0              # direction of travel of the path's axis [rad]
    speed: float = 1.0                # along-axis speed (sinusoid, line), path speed (circle)
    amplitude: float = 0.0            # sinusoid lateral amplitude; figure_eight half width [m]
    frequency: float = 1.0            # sinusoid / figure_eight angular frequency [rad/s]
    phase: float = 0.0                # sinusoid phase [rad]
    radius: float = 1.0               # circle radius [m]
    clockwise: bool = False           # circle direction
    speed_ramp: float = 2.0           # lam of s'(t) = 1 - exp(-lam t) [1/s]; 0 = no ramp


TRAJECTORIES = ('sinusoid', 'line', 'circle', 'figure_eight')


def _rotate(psi: float, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(psi), np.sin(psi)
    return c * u - s * w, s * u + c * w


def path(p: LeaderParams, s: np.ndarray) -> tuple[np.ndarray, ...]:
    """Return (x, y, dx, dy, ddx, ddy) of the path at parameter ``s`` (derivatives in s)."""
    s = np.asarray(s, dtype=float)
    zero = np.zeros_like(s)
    if p.trajectory in ('sinusoid', 'line'):
        a = p.amplitude if p.trajectory == 'sinusoid' else 0.0
        arg = p.frequency * s + p.phase
        u, w = p.speed * s, a * np.cos(arg)
        du, dw = p.speed + zero, -a * p.frequency * np.sin(arg)
        ddu, ddw = zero, -a * p.frequency ** 2 * np.cos(arg)
    elif p.trajectory == 'circle':
        sign = -1.0 if p.clockwise else 1.0
        rate = sign * p.speed / p.radius
        ang = p.heading - sign * np.pi / 2 + rate * s    # start so that travel is along heading
        x = p.origin[0] + p.radius * np.cos(ang)
        y = p.origin[1] + p.radius * np.sin(ang)
        dx, dy = -p.radius * rate * np.sin(ang), p.radius * rate * np.cos(ang)
        ddx, ddy = -p.radius * rate ** 2 * np.cos(ang), -p.radius * rate ** 2 * np.sin(ang)
        return x, y, dx, dy, ddx, ddy
    elif p.trajectory == 'figure_eight':
        arg = p.frequency * s
        a, f = p.amplitude, p.frequency
        u, w = a * np.sin(arg), 0.5 * a * np.sin(2 * arg)
        du, dw = a * f * np.cos(arg), a * f * np.cos(2 * arg)
        ddu, ddw = -a * f ** 2 * np.sin(arg), -2 * a * f ** 2 * np.sin(2 * arg)
    else:
        raise ValueError(f'unknown trajectory {p.trajectory!r}; choose one of {TRAJECTORIES}')
    x, y = _rotate(p.heading, u, w)
    dx, dy = _rotate(p.heading, du, dw)
    ddx, ddy = _rotate(p.heading, ddu, ddw)
    return p.origin[0] + x, p.origin[1] + y, dx, dy, ddx, ddy


def time_warp(p: LeaderParams, t: np.ndarray | float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Path parameter s(t) and its first two time derivatives."""
    t = np.asarray(t, dtype=float)
    lam = p.speed_ramp
    if lam <= 0.0:
        return t.copy(), np.ones_like(t), np.zeros_like(t)
    decay = np.exp(-lam * t)
    return t - (1.0 - decay) / lam, 1.0 - decay, lam * decay


def leader_state(p: LeaderParams, t: np.ndarray | float) -> np.ndarray:
    """Leader state [x, y, theta, v, omega] at time(s) t, shape (..., 5)."""
    s, ds, _ = time_warp(p, t)
    x, y, dx, dy, ddx, ddy = path(p, s)
    speed_s = np.hypot(dx, dy)
    theta = np.arctan2(dy, dx)
    curvature_rate = (dx * ddy - dy * ddx) / speed_s ** 2     # d theta / d s
    return stack_last(x, y, theta, speed_s * ds, curvature_rate * ds)


def acceleration_bounds(p: LeaderParams, duration: float, dt: float = 1e-3) -> tuple[float, float]:
    """Sup over [0, duration] of |dv0/dt| and |domega0/dt| (sampled at ``dt``).

    Theorem 1 requires k_b1 and k_b2 to be at least these.
    """
    t = np.arange(0.0, duration + dt, dt)
    st = leader_state(p, t)
    dv = np.abs(np.diff(st[:, 3])) / dt
    dw = np.abs(np.diff(st[:, 4])) / dt
    return float(dv.max(initial=0.0)), float(dw.max(initial=0.0))


def peak_speed(p: LeaderParams, duration: float, dt: float = 1e-2) -> float:
    """Largest leader speed v0 over [0, duration] [m/s] (sampled at ``dt``)."""
    t = np.arange(0.0, duration + dt, dt)
    return float(leader_state(p, t)[:, 3].max(initial=0.0))


def speed_bound(p: LeaderParams) -> float:
    """Return an upper bound of the leader's speed v0 over any run [m/s], in closed form.

    v0 = s'(t) |p'(s)| with 0 <= s' <= 1, so the path's largest |p'(s)| bounds it.
    """
    if p.trajectory == 'sinusoid':
        return float(np.hypot(p.speed, p.amplitude * p.frequency))
    if p.trajectory == 'figure_eight':
        return float(abs(p.amplitude * p.frequency) * np.sqrt(2.0))
    return float(abs(p.speed))                           # line, circle


def curvature_range(p: LeaderParams, duration: float, dt: float = 1e-2) -> tuple[float, float]:
    """Smallest and largest signed curvature omega0/v0 of the path [1/m] over the run.

    Sampled where the leader moves (v0 above 1 % of its peak); (0, 0) for a leader at rest.
    """
    t = np.arange(0.0, duration + dt, dt)
    st = leader_state(p, t)
    moving = st[:, 3] > 0.01 * max(float(st[:, 3].max(initial=0.0)), 1e-12)
    if not np.any(moving):
        return 0.0, 0.0
    kappa = st[moving, 4] / st[moving, 3]
    return float(kappa.min()), float(kappa.max())


def slot_positions(leader: np.ndarray, offsets: np.ndarray, leader_frame: np.ndarray
                   ) -> np.ndarray:
    """Return formation slots (..., N, 2) from leader states (..., 5) and offsets (N, 2).

    slot = p0 - offset (world frame, the paper) or p0 - R(theta0) offset (leader frame).
    """
    leader = np.asarray(leader, dtype=float)
    offsets = np.asarray(offsets, dtype=float)
    theta = np.where(np.asarray(leader_frame, bool), leader[..., None, 2], 0.0)
    c, s = np.cos(theta), np.sin(theta)
    dx, dy = offsets[..., 0], offsets[..., 1]
    return np.stack([leader[..., None, 0] - (c * dx - s * dy),
                     leader[..., None, 1] - (s * dx + c * dy)], axis=-1)
