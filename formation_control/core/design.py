"""Gain design: default gains for a scenario's graph and period, and checks of given gains.

The default gains make the sampled distributed estimator stable *by construction* on any
connected graph with a leader link (docs/paper-notes.md, "Gain design"). Each follower
normalises its consensus error by the total weight w_i = sum_j a_ij + a_i0 it hears
(``variant.consensus: normalised``; a follower that hears the leader first raises a_i0 to
at least 9 d_i, ``leader_share`` 0.9), so that eq 4 becomes, per follower i,

    v_i[k+1] = v_i[k] - T (k_a + k_b tanh(e/alpha)/e) e,   e = v_i[k] - avg_i[k],

with avg_i the a-weighted average of the neighbours' v_j[k-1] and the leader's v_0[k]. The
factor g = k_a + k_b tanh(e/alpha)/e lies in (0, k_a + k_b/alpha_min], so with

    beta = T (k_a + k_b / alpha_min) <= 1

every update is a convex combination of v_i[k], the v_j[k-1] and v_0[k]: no estimate
leaves the range of the values it averages, for any error, any alpha(t) >= alpha_min, any
degree and any number of leader links. The linearised map then has spectral radius < 1
(a non-negative, irreducible matrix with row sums <= 1, one of them < 1 at a linked
follower). The same holds for eq 6 with T k_x <= 1 (and k_y, k_theta). In the paper's
gains, follower i's are k_a/w_i, k_b and alpha w_i: designed from its degree, its leader
weight and the control period only. Theorem 1 (k_b >= sup |dv0/dt|) is unchanged.

Explicit gains (a ``gains.estimator`` section) are checked on the scenario's graph: the
linearised sampled consensus at the tanh's steepest slope must have spectral radius < 1;
a refusal names the values that would pass (computed, not guessed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation_control.core import observer as observer_mod
from formation_control.core.dynamic import DynamicGains
from formation_control.core.estimator import EstimatorGains
from formation_control.core.kinematic import KinematicGains
from formation_control.core.leader import LeaderParams, acceleration_bounds, curvature_range
from formation_control.core.model import RobotParams
from formation_control.core.observer import ObserverGains


@dataclass(frozen=True)
class Rules:
    """The constants of the default design (docs/paper-notes.md has the numbers behind them)."""

    velocity_step: float = 0.9      # beta_v = T (k_a + k_b/alpha_min), at most 1
    position_step: float = 0.9      # beta_p = T k_x, at most 1
    ka: float = 15.0                # k_a: the paper's, while T k_a <= beta_v / 4
    kx: float = 90.0                # k_x, k_y, k_theta: at most beta_p / T
    kb_margin: float = 2.0          # k_b = max(kb_min, margin sup |dv0/dt|, margin sup |dw0/dt|)
    kb_min: float = 1.0
    c: float = 1.0                  # alpha(t) = max(exp(-c t), alpha_min)
    correction_speed: float = 4.0   # bound of eq 6's correction [m/s]
    correction_turn: float = 2.0    # bound of eq 6's heading correction [rad/s]
    leader_share: float = 0.9       # a linked follower's least weight on the leader
    observer_bandwidth: float = 12.0   # along-track observer poles at -w (at most 0.12 / T)


RULES = Rules()

#: The paper's printed estimator gains (section 4: k_a = 15, k_b = 5), for its summed
#: consensus (eq 3); k_x, c and alpha_min are not printed: these are config/paper.yaml's
#: before the design (k_x = 20, c = 1, alpha_min = 0.2, the smallest floor the paper's
#: triangle takes at 100 Hz), without the bound on eq 6's correction.
PRINTED_ESTIMATOR = EstimatorGains(ka1=15.0, ka2=15.0, kb1=5.0, kb2=5.0, kx=20.0, ky=20.0,
                                   ktheta=20.0, c=1.0, alpha_min=0.2,
                                   max_position_correction=1e6, max_heading_correction=1e6)
#: The paper's printed observer gains (section 4: c1 = 2, c2 = c3 = c4 = c5 = 5).
PRINTED_OBSERVER = ObserverGains(c1=2.0, c2=5.0, c3=5.0, c4=5.0, c5=5.0)


def design_estimator(period: float, dv_max: float, dw_max: float, rules: Rules = RULES,
                     weight: float = 1.0) -> EstimatorGains:
    """Estimator gains (normalised consensus) for control period T and leader bounds.

    ``dv_max``, ``dw_max``: sup |dv0/dt|, sup |domega0/dt| over the run (Theorem 1).
    alpha_min is the smallest floor for which the steepest update does not overshoot,
    T (k_a + k_b/alpha_min) = beta_v: the estimator is as close to the sign law (exact
    tracking) as the sampling allows, and never chatters. For the paper's (un-normalised)
    consensus pass ``weight`` = the largest w_i of the graph: k_a and k_x are divided by
    it and alpha_min multiplied, so the same bounds hold at every follower.
    """
    # one k_b for both channels: they share alpha_min, and the steady consensus error
    # alpha atanh(|dv0/dt| / k_b) grows quickly when k_b is close to the bound
    kb = max(rules.kb_min, rules.kb_margin * dv_max, rules.kb_margin * dw_max)
    kb1 = kb2 = kb
    ka = min(rules.ka, rules.velocity_step / (4.0 * period))
    alpha_min = period * kb / (rules.velocity_step - period * ka)
    kx = min(rules.kx, rules.position_step / period)
    ka, kx, alpha_min = ka / weight, kx / weight, alpha_min * weight
    return EstimatorGains(ka1=ka, ka2=ka, kb1=kb1, kb2=kb2, kx=kx, ky=kx, ktheta=kx,
                          c=rules.c, alpha_min=alpha_min,
                          max_position_correction=rules.correction_speed,
                          max_heading_correction=rules.correction_turn,
                          leader_share=rules.leader_share)


def design_observer(robot: RobotParams, period: float, rules: Rules = RULES) -> ObserverGains:
    """ESO gains by bandwidth: along-track triple pole at -w, rotational block scaled with w.

    c1 = 3w - d1/(2 m1), c2 = 3w^2 - c1 d1/(2 m1), c4 = w^3; c3 = 25 w/12, c5 = 1000 (w/12)^3
    (poles near -4.4 +- 4.4j at w = 12: the shared c3 allows no faster placement). w =
    min(12, 0.12 / T) 1/s, which gives config/paper.yaml's gains at 100 Hz, lowered further
    if need be until sampling keeps at least half of the slowest continuous decay rate.
    """
    damping = robot.d1 / (2.0 * robot.m1)
    w = min(rules.observer_bandwidth, 0.12 / period)
    while True:
        c1 = max(3.0 * w - damping, 0.5 * w)
        gains = ObserverGains(c1=c1, c2=max(3.0 * w * w - c1 * damping, 0.5 * w * w),
                              c3=25.0 * w / 12.0, c4=w ** 3, c5=1000.0 * (w / 12.0) ** 3)
        slowest = -float(observer_mod.continuous_poles(robot, gains).real.max())
        if slowest > 0 and observer_mod.discrete_radius(robot, gains, period) \
                <= 1.0 - 0.5 * period * slowest:
            return gains
        w *= 0.8
        if w < 1e-3:    # pragma: no cover - no robot of positive mass gets here
            return gains


def design_kinematic(robot: RobotParams) -> KinematicGains:
    """Kinematic gains: the paper's k1..k3, A = 2, B = 1, and |omega_cmd| <= r w_max / b."""
    return KinematicGains(omega_max=robot.r * robot.wheel_speed_max / robot.b)


def design_dynamic() -> DynamicGains:
    """Velocity-loop gains: the paper's k4 = k5 = 5."""
    return DynamicGains()


@dataclass(frozen=True)
class DesignedGains:
    """Every gain group designed for a scenario (the fields of ``params.Gains``)."""

    estimator: EstimatorGains
    observer: ObserverGains
    kinematic: KinematicGains
    dynamic: DynamicGains


def default_gains(period: float, duration: float, leader: LeaderParams, robot: RobotParams,
                  weight: float = 1.0, rules: Rules = RULES) -> DesignedGains:
    """Return every gain group designed for a scenario: estimator, observer, kinematic, dynamic.

    With normalised consensus (``weight`` = 1) nothing here depends on the graph: each
    follower's own gains follow from these and its weights at run time, which is what
    makes them valid on any graph. ``weight``: see ``design_estimator``. A scenario with
    no usable period, duration or robot gets the dataclasses' defaults (its validation
    names the bad value).
    """
    usable = [period, duration, robot.m1, robot.b, robot.r]
    if not all(math.isfinite(x) and x > 0 for x in usable):
        return DesignedGains(EstimatorGains(), ObserverGains(), KinematicGains(),
                             DynamicGains())
    dv_max, dw_max = acceleration_bounds(leader, duration)
    return DesignedGains(estimator=design_estimator(period, dv_max, dw_max, rules, weight),
                         observer=design_observer(robot, period, rules),
                         kinematic=design_kinematic(robot), dynamic=design_dynamic())


def follower_gains(estimator: EstimatorGains, adjacency: np.ndarray,
                   leader_links: np.ndarray, normalised: bool = True) -> list[dict[str, float]]:
    """Each follower's gains in the paper's un-normalised form (eq 4: k_a1i, k_b1i, alpha_i).

    With normalised consensus follower i's are k_a/w_i, k_b and w_i alpha_min (and k_x/w_i),
    w_i = d_i + max(a_i0, 9 d_i) if it hears the leader (leader_share 0.9), else d_i: what
    its degree and leader weight make of the scenario's gains; ``leader`` is that a_i0.
    """
    links = effective_leader_links(adjacency, leader_links, estimator.leader_share) \
        if normalised else np.asarray(leader_links, dtype=float)
    total = adjacency.sum(axis=1) + links
    out = []
    for w, a0 in zip(total, links, strict=True):
        scale = float(w) if normalised else 1.0
        out.append({'weight': float(w), 'leader': float(a0),
                    'ka1': estimator.ka1 / scale, 'ka2': estimator.ka2 / scale,
                    'kb1': estimator.kb1, 'kb2': estimator.kb2,
                    'alpha_min': estimator.alpha_min * scale, 'kx': estimator.kx / scale,
                    'ky': estimator.ky / scale, 'ktheta': estimator.ktheta / scale})
    return out


# -- the sampled consensus ------------------------------------------------------------------


def consensus_matrix(adjacency: np.ndarray, leader_links: np.ndarray, step: np.ndarray
                     ) -> np.ndarray:
    """Linearised sampled consensus with neighbours one step old, state [x[k], x[k-1]].

    x_i[k+1] = x_i[k] - s_i ((d_i + a_i0) x_i[k] - sum_j a_ij x_j[k-1]) with per-follower
    s_i = T g_i (g_i the gain on the consensus error, i.e. the error's weight sum absorbed).
    """
    n = adjacency.shape[0]
    step = np.broadcast_to(np.asarray(step, dtype=float), (n,))
    total = adjacency.sum(axis=1) + leader_links
    own = np.diag(1.0 - step * total)
    return np.block([[own, step[:, None] * adjacency], [np.eye(n), np.zeros((n, n))]])


def consensus_radius(adjacency: np.ndarray, leader_links: np.ndarray, step: np.ndarray
                     ) -> float:
    """Spectral radius of ``consensus_matrix``; < 1 is stable."""
    return float(np.abs(np.linalg.eigvals(consensus_matrix(adjacency, leader_links, step)))
                 .max())


def effective_leader_links(adjacency: np.ndarray, leader_links: np.ndarray,
                           leader_share: float) -> np.ndarray:
    """a_i0 as the normalised consensus weighs it: max(a_i0, d_i share / (1 - share))."""
    if leader_share <= 0:
        return np.asarray(leader_links, dtype=float)
    boost = leader_share / (1.0 - leader_share) * adjacency.sum(axis=1)
    return np.where(leader_links > 0, np.maximum(leader_links, boost), 0.0)


def step_per_follower(adjacency: np.ndarray, leader_links: np.ndarray, period: float,
                      gain: float, normalised: bool) -> np.ndarray:
    """s_i = T g / w_i (normalised consensus) or T g (the paper's), per follower."""
    total = adjacency.sum(axis=1) + leader_links
    scale = 1.0 / total if normalised else np.ones_like(total)
    return period * gain * scale


def is_convex(adjacency: np.ndarray, leader_links: np.ndarray, step: np.ndarray) -> bool:
    """Whether every sampled update is a convex combination: s_i w_i <= 1 for every i."""
    total = adjacency.sum(axis=1) + leader_links
    return bool(np.all(np.asarray(step) * total <= 1.0 + 1e-12))


def sampled_stable(adjacency: np.ndarray, leader_links: np.ndarray, step: np.ndarray) -> bool:
    """Convex (stable by construction) or, failing that, spectral radius < 1."""
    return is_convex(adjacency, leader_links, step) or \
        consensus_radius(adjacency, leader_links, step) < 1.0


def largest_stable_scale(adjacency: np.ndarray, leader_links: np.ndarray, step: np.ndarray,
                         iterations: int = 40) -> float:
    """Largest factor f such that f * step is stable (bisection; f * step convex is stable)."""
    total = adjacency.sum(axis=1) + leader_links
    low = 1.0 / float(np.max(np.asarray(step) * total))     # convex: stable by construction
    high = low
    while consensus_radius(adjacency, leader_links, high * step) < 1.0:
        low, high = high, 2.0 * high
        if high > 1e6 * low:    # pragma: no cover - stable for any gain: no limit
            return math.inf
    for _ in range(iterations):
        mid = 0.5 * (low + high)
        if consensus_radius(adjacency, leader_links, mid * step) < 1.0:
            low = mid
        else:
            high = mid
    return low


@dataclass(frozen=True)
class Refusal:
    """Why gains are refused: the key to name and the reason (with the remedies)."""

    key: str
    reason: str


def check_observer(robot: RobotParams, gains: ObserverGains, period: float) -> Refusal | None:
    """Refuse observer gains whose error dynamics are not Hurwitz or unstable when sampled."""
    poles = observer_mod.continuous_poles(robot, gains)
    if poles.real.max() >= 0:
        return Refusal('gains.observer', 'observer error dynamics A - K C are not Hurwitz '
                       f'(largest real part of a pole {poles.real.max():.3g})')
    radius = observer_mod.discrete_radius(robot, gains, period)
    if radius >= 1.0:
        return Refusal('gains.observer', f'observer unstable when sampled at control_period '
                       f'{period} s (spectral radius {radius:.3g} >= 1); lower the gains or '
                       f'the period')
    return None


def check_estimator(gains: EstimatorGains, adjacency: np.ndarray, leader_links: np.ndarray,
                    period: float, normalised: bool, switching: bool = True,
                    bounds: tuple[float, float] = (0.0, 0.0)) -> Refusal | None:
    """Check Theorem 1 and the sampled velocity and position consensus of estimator gains.

    ``bounds``: sup |dv0/dt| and sup |domega0/dt| (Theorem 1 needs k_b1, k_b2 at least
    these). ``switching``: the proposed estimator (tanh, steepest slope k_a + k_b/alpha_min);
    the CDE's sign law has no linear slope to check, only its k_a part. Returns None when
    stable, else a Refusal that names what would be stable (each alone): the smallest
    alpha_min, the largest k_a, the longest control period, or the designed gains.
    """
    for name, bound, what in (('kb1', bounds[0], 'dv0/dt'), ('kb2', bounds[1], 'domega0/dt')):
        if getattr(gains, name) < bound:
            return Refusal(f'gains.estimator.{name}', f'must be >= sup|{what}| = {bound:.3g} '
                           f'(Theorem 1), got {getattr(gains, name)}')
    consensus = 'normalised' if normalised else 'paper'
    designed = 'or leave gains.estimator out for gains designed for this graph and period'
    if normalised:
        leader_links = effective_leader_links(adjacency, leader_links, gains.leader_share)
    channels = ((gains.ka1, gains.kb1), (gains.ka2, gains.kb2))
    slopes = [ka + kb / gains.alpha_min if switching else ka for ka, kb in channels]
    slope = max(slopes)
    step = step_per_follower(adjacency, leader_links, period, slope, normalised)
    if not sampled_stable(adjacency, leader_links, step):
        radius = consensus_radius(adjacency, leader_links, step)
        # the largest stable slope on this graph, with a little margin
        limit = 0.999 * largest_stable_scale(adjacency, leader_links, step) * slope
        remedies = []
        if switching and all(limit > ka for ka, _ in channels):
            remedies.append(f'alpha_min >= {_up(max(kb / (limit - ka) for ka, kb in channels))}')
        lower_ka = []      # every channel above the limit must come down (one remedy)
        for suffix, (ka, kb) in zip(('1', '2'), channels, strict=True):
            room = limit - (kb / gains.alpha_min if switching else 0.0)
            if ka + (kb / gains.alpha_min if switching else 0.0) > limit:
                lower_ka.append(f'ka{suffix} <= {_down(room)}' if room > 0 else '')
        if lower_ka and all(lower_ka):
            remedies.append(' and '.join(lower_ka))
        remedies.append(f'control_period <= {_down(period * limit / slope)} s')
        return Refusal(
            'gains.estimator.alpha_min' if switching else 'gains.estimator.ka1',
            f'velocity consensus unstable when sampled at control_period {period} s with '
            f'neighbours one step old ({consensus} consensus, slope k_a + k_b/alpha_min = '
            f'{slope:.4g}, spectral radius {radius:.4g} >= 1); stable with '
            + ', or '.join(remedies) + f', {designed}')
    for name in ('kx', 'ky', 'ktheta'):
        gain = getattr(gains, name)
        step = step_per_follower(adjacency, leader_links, period, gain, normalised)
        if sampled_stable(adjacency, leader_links, step):
            continue
        radius = consensus_radius(adjacency, leader_links, step)
        limit = 0.999 * largest_stable_scale(adjacency, leader_links, step) * gain
        return Refusal(
            f'gains.estimator.{name}',
            f'position consensus unstable when sampled at control_period {period} s '
            f'({consensus} consensus, spectral radius {radius:.4g} >= 1); stable with '
            f'{name} <= {_down(limit)}, or control_period <= {_down(period * limit / gain)} s, '
            f'{designed}')
    return None


def _down(value: float) -> str:
    """Round a value down to 3 significant digits (so that it passes)."""
    if value <= 0 or not math.isfinite(value):
        return f'{value:.3g}'
    scale = 10.0 ** (math.floor(math.log10(value)) - 2)
    return f'{math.floor(value / scale) * scale:.3g}'


def _up(value: float) -> str:
    """Round a value up to 3 significant digits (so that it passes)."""
    if value <= 0 or not math.isfinite(value):
        return f'{value:.3g}'
    scale = 10.0 ** (math.floor(math.log10(value)) - 2)
    return f'{math.ceil(value / scale) * scale:.3g}'



def check_leader_frame(leader: LeaderParams, duration: float, lateral: dict[int, float]
                       ) -> Refusal | None:
    """Refuse a leader-frame slot that the leader's tightest turn would stop or reverse.

    ``lateral``: follower index -> its offset's y [m]. The slot's forward speed is
    v0 (1 + kappa dy); it must stay above 0.2 v0 at every curvature kappa of the run.
    """
    if not lateral:
        return None
    low, high = curvature_range(leader, duration)
    for i, dy in lateral.items():
        worst = 1.0 + min(low * dy, high * dy)
        if worst < 0.2:
            return Refusal(f'followers[{i}].offset',
                           f'in the leader frame, a lateral offset of {dy} m puts the slot '
                           f'near or beyond the centre of the leader\'s tightest turn '
                           f'(curvature {low:.3g} .. {high:.3g} 1/m; its speed falls to '
                           f'{worst:.2f} v0): keep |offset[1]| below '
                           f'{0.8 / max(abs(low), abs(high)):.3g} m or use the world frame')
    return None
