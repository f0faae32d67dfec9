"""Distributed estimator of the leader's state (eqs 3-6) and the CDE baseline.

Every follower i holds an estimate E_i = [x, y, theta, v, omega] of the leader. The
consensus error of each component is (eqs 3, 5)

    e_i = a_i0 (E_i - E_0) + sum_j a_ij (E_i - E_j),

with heading differences wrapped to [-pi, pi). The velocity estimates follow eq 4,

    dv_i/dt = -k_a1 e_iv - k_b1 phi(e_iv / alpha(t)),

with phi = tanh for the proposed estimator (PDE) and phi = sign for the conventional
discontinuous estimator (CDE); alpha(t) = max(exp(-c t), alpha_min). The position
estimates follow eq 6. The floor alpha_min is ours (docs/paper-notes.md): without it
tanh(e/alpha) becomes sign(e) and the proposed estimator turns into the CDE.

Two choices of ours (docs/paper-notes.md, "Eqs 3-6"):

- ``normalised`` consensus (the default): follower i divides its consensus error by its
  total weight w_i = sum_j a_ij + a_i0, so that the error is its own estimate minus the
  weighted average of its neighbours' and the leader's (what it did not hear this step
  keeps its weight on its own estimate). That is eq 4 with the per-follower
  gains k_a/w_i, k_b and boundary layer w_i alpha; with T (k_a + k_b/alpha_min) <= 1 and
  T k_x <= 1 every sampled update is a convex combination of the follower's estimate, its
  neighbours' and the leader's, on any graph. A follower that hears the leader gives it
  at least ``leader_share`` (0.9) of that average: the leader's state is exact, and a
  single link into a dense group is otherwise diluted by the group's degree (a complete
  graph of 30 with one link lagged the leader by metres). ``paper`` is eq 3 as printed.
- the consensus correction of eq 6 is bounded: k e is replaced by u tanh(|k e|/u) k e/|k e|
  (u = ``max_position_correction`` [m/s], ``max_heading_correction`` [rad/s] for the
  heading), linear near consensus, so that an estimate moves at most at |v_hat| + u.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_control.core.angles import stack_last, wrap

ESTIMATORS = ('proposed', 'cde')
CONSENSUS = ('normalised', 'paper')


@dataclass(frozen=True)
class EstimatorGains:
    """Gains of eqs 4 and 6."""

    ka1: float = 15.0
    ka2: float = 15.0
    kb1: float = 5.0
    kb2: float = 5.0
    kx: float = 5.0
    ky: float = 5.0
    ktheta: float = 5.0
    c: float = 1.0            # alpha(t) = exp(-c t)
    alpha_min: float = 0.1    # floor of alpha(t)
    max_position_correction: float = 4.0    # bound of the eq 6 correction of x, y [m/s]
    max_heading_correction: float = 2.0     # bound of the eq 6 correction of theta [rad/s]
    leader_share: float = 0.9   # normalised consensus: the leader's least share at a linked i


def alpha(gains: EstimatorGains, t: float) -> float:
    """Return the boundary-layer width of eq 4, exp(-c t) floored at alpha_min."""
    return max(float(np.exp(-gains.c * t)), gains.alpha_min)


def consensus_error(own: np.ndarray, neighbours: np.ndarray, weights: np.ndarray,
                    leader: np.ndarray, leader_gain: np.ndarray, normalise: bool = False,
                    leader_share: float = 0.0, degree: np.ndarray | None = None,
                    leader_link: np.ndarray | None = None) -> np.ndarray:
    """Consensus errors of eqs 3 and 5 for every component.

    own (..., 5); neighbours (..., D, 5) the estimates heard from up to D neighbours;
    weights (..., D) their a_ij (0 pads absent neighbours); leader (..., 5) the leader
    state where heard (any finite value where leader_gain is 0); leader_gain (...,) a_i0
    where the leader was heard, else 0.

    ``normalise``: divide by the follower's total weight w_i = d_i + a'_i0, with its
    configured ``degree`` d_i = sum_j a_ij and ``leader_link`` a_i0 (default: what was
    heard) and a'_i0 = max(a_i0, d_i share / (1 - share)) (``leader_share``: a linked
    follower gives the leader at least that share). What was not heard this step keeps its
    weight on the follower's own value, so every update stays a convex combination.
    """
    diff = own[..., None, :] - neighbours
    diff[..., 2] = wrap(diff[..., 2])
    err = np.einsum('...d,...dc->...c', weights, diff)
    to_leader = own - leader
    to_leader[..., 2] = wrap(to_leader[..., 2])
    heard = leader_gain > 0
    if normalise:
        d = weights.sum(axis=-1) if degree is None else degree
        link = leader_gain if leader_link is None else leader_link
        if leader_share > 0:
            link = np.where(link > 0, np.maximum(link, leader_share / (1.0 - leader_share) * d),
                            0.0)
        total = d + link
        err = err + np.where(heard, link, 0.0)[..., None] * np.where(heard[..., None],
                                                                      to_leader, 0.0)
        return err / np.where(total > 0, total, 1.0)[..., None]
    return err + leader_gain[..., None] * np.where(heard[..., None], to_leader, 0.0)


def bounded_correction(correction: np.ndarray, bound: float) -> np.ndarray:
    """Smoothly bound the norm of a correction (..., K) to ``bound``: u tanh(|c|/u) c/|c|.

    Linear near zero (slope 1), so the consensus near agreement is eq 6 unchanged.
    """
    x = np.sqrt(np.sum(correction * correction, axis=-1, keepdims=True)) / bound
    return correction * (np.tanh(x) / np.maximum(x, 1e-300))    # tanh(x)/x, 0 at x = 0


def predict_estimate(estimate: np.ndarray, age: np.ndarray | float) -> np.ndarray:
    """Carry a received leader estimate forward by its age with the leader model it holds.

    A neighbour's estimate is one control step old when it is used (and older over a
    slow network). Left as it is, that delay biases the position consensus: in the
    paper scenario every estimate then trails the leader by several times v0 T (6-9 cm at
    100 Hz). Moving it along its own heading at its own speed removes that bias; the
    velocities are kept (no acceleration is communicated).
    """
    out = np.array(estimate, dtype=float, copy=True)
    age = np.asarray(age, dtype=float)
    out[..., 0] += age * out[..., 3] * np.cos(out[..., 2])
    out[..., 1] += age * out[..., 3] * np.sin(out[..., 2])
    out[..., 2] = wrap(out[..., 2] + age * out[..., 4])
    return out


def estimator_rate(estimate: np.ndarray, error: np.ndarray, gains: EstimatorGains,
                   t: float, kind: str = 'proposed') -> np.ndarray:
    """Time derivative of the leader estimate (eqs 4 and 6), arrays (..., 5)."""
    if kind == 'proposed':
        a = alpha(gains, t)
        switch_v, switch_w = np.tanh(error[..., 3] / a), np.tanh(error[..., 4] / a)
    elif kind == 'cde':
        switch_v, switch_w = np.sign(error[..., 3]), np.sign(error[..., 4])
    else:
        raise ValueError(f'unknown estimator {kind!r}; choose one of {ESTIMATORS}')
    theta, v = estimate[..., 2], estimate[..., 3]
    # eq 6's corrections k e, bounded smoothly (bounded_correction, written out for speed)
    px, py = gains.kx * error[..., 0], gains.ky * error[..., 1]
    x = np.sqrt(px * px + py * py) / gains.max_position_correction
    scale = np.tanh(x) / np.maximum(x, 1e-300)
    bound_th = gains.max_heading_correction
    heading = bound_th * np.tanh(gains.ktheta * error[..., 2] / bound_th)
    return stack_last(
        v * np.cos(theta) - scale * px,
        v * np.sin(theta) - scale * py,
        estimate[..., 4] - heading,
        -gains.ka1 * error[..., 3] - gains.kb1 * switch_v,
        -gains.ka2 * error[..., 4] - gains.kb2 * switch_w,
    )


def estimator_step(estimate: np.ndarray, rate: np.ndarray, period: float) -> np.ndarray:
    """Forward-Euler update of the estimate over one control period (heading wrapped)."""
    new = estimate + period * rate
    new[..., 2] = wrap(new[..., 2])
    return new
