"""Metrics and tables from a :class:`RunArrays` (engine run or bag).

Formation slot of follower ``i``: ``leader_xy - offset_i`` with ``offset_i`` the
``offset`` of the scenario's follower entry with id ``i`` (turned by the leader's heading
for an ``offset_frame: leader``). Position error is
``|truth_xy - slot|``. Tracking errors in the follower's body frame (paper eqs 30-31, the
controller's own :func:`formation_control.core.kinematic.tracking_errors` fed with the
true state and the true leader): ``[e_D, e_L] = R(-theta) (slot - truth_xy)``,
``e_theta = wrap(leader_theta - theta)``.

Metric values are plain floats, or None where undefined (no samples, never settled), so
a metrics dict is JSON-serialisable as it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from formation_control.core import kinematic
from formation_control.core.leader import slot_positions
from formation_control.core.recording import RunArrays

#: Position error below which a follower counts as settled [m].
SETTLING_TOLERANCE_M = 0.1
#: Start of the window of the "after 5 s" metrics [s].
STEADY_AFTER_S = 5.0
#: Length of the final window of the rms position error [s].
LAST_WINDOW_S = 5.0
#: Variant names in the order tables and legends list them.
VARIANT_ORDER = ('proposed', 'paper_gains', 'cde', 'backstepping', 'smc', 'no_observer',
                 'comm_noise', 'noise_backstepping')
_EPS_T = 1e-9


# ------------------------------------------------------------------------------------------
# helpers


def _finite_or_none(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if np.isfinite(value) else None


def _finite(values: Any) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64).ravel()
    return arr[np.isfinite(arr)]


def _nanmax(values: Any) -> float | None:
    arr = _finite(values)
    return float(arr.max()) if arr.size else None


def _rms(values: Any) -> float | None:
    arr = _finite(values)
    return float(np.sqrt(np.mean(arr * arr))) if arr.size else None


def control_period(run: RunArrays) -> float:
    """Return the control period: the scenario's, else ``t[1] - t[0]``, else NaN."""
    try:
        return float(run.scenario['scenario']['control_period'])
    except (KeyError, TypeError, ValueError):
        pass
    if run.steps >= 2:
        return float(run.t[1] - run.t[0])
    return float('nan')


def duration_s(run: RunArrays) -> float:
    """Return the sim time the recording spans, ``t[-1] - t[0]`` (0 for < 2 steps)."""
    return float(run.t[-1] - run.t[0]) if run.steps >= 2 else 0.0


def offsets(run: RunArrays) -> np.ndarray:
    """Return the formation offsets ``(N, 2)`` of the followers, in ``robot_ids`` order."""
    followers = run.scenario.get('followers') if isinstance(run.scenario, dict) else None
    by_id: dict[int, Any] = {}
    for entry in followers or []:
        if isinstance(entry, dict) and 'id' in entry:
            by_id[int(entry['id'])] = entry.get('offset')
    out = np.empty((run.followers, 2))
    for n, rid in enumerate(run.robot_ids):
        offset = by_id.get(int(rid))
        if offset is None:
            raise ValueError(f"scenario has no followers entry with id {rid} and an 'offset' "
                             '(needed for the formation slot)')
        out[n] = np.asarray(offset, dtype=np.float64)[:2]
    return out


def leader_frame(run: RunArrays) -> np.ndarray:
    """Return, per follower in ``robot_ids`` order, whether its offset is in the leader's frame.

    The scenario's ``offset_frame`` of each follower entry (``world`` when absent).
    """
    followers = run.scenario.get('followers') if isinstance(run.scenario, dict) else None
    frames = {int(e['id']): e.get('offset_frame', 'world') for e in followers or []
              if isinstance(e, dict) and 'id' in e}
    return np.array([frames.get(int(rid), 'world') == 'leader' for rid in run.robot_ids])


def slots(run: RunArrays) -> np.ndarray:
    """Return the formation slots ``(K, N, 2)``: ``leader_xy - offset_i``.

    For an offset in the leader's frame: ``leader_xy - R(leader_theta) offset_i``.
    """
    return slot_positions(run.leader, offsets(run), leader_frame(run))


def position_errors(run: RunArrays) -> np.ndarray:
    """Return the position errors ``(K, N)``: ``|truth_xy - slot|`` [m]."""
    return np.linalg.norm(run.truth[:, :, :2] - slots(run), axis=-1)


def tracking_errors(run: RunArrays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the body-frame tracking errors ``(e_D, e_L, e_theta)``, each ``(K, N)``.

    ``(slot - truth_xy)`` rotated into the true heading frame (driving, lateral), and
    ``wrap(leader_theta - theta)``: eqs 30-31 on the true states.
    """
    reference = np.repeat(run.leader[:, None, :], run.followers, axis=1)
    reference[..., :2] = slots(run)
    turning = leader_frame(run)
    if np.any(turning):     # a leader-frame slot heads along its own velocity
        moving, _ = kinematic.slot_reference(run.leader[:, None, :],
                                             np.zeros_like(run.leader[:, None, :]),
                                             offsets(run)[None, :, :])
        reference[..., 2] = np.where(turning, moving[..., 2], reference[..., 2])
    errors = kinematic.tracking_errors(reference, run.truth[..., :3],
                                       np.zeros((1, run.followers, 2)))
    return errors[..., 0], errors[..., 1], errors[..., 2]


def settling_time(t: np.ndarray, error: np.ndarray,
                  tolerance: float = SETTLING_TOLERANCE_M) -> float | None:
    """Return the earliest sample time after which ``error`` stays below ``tolerance``.

    NaN samples are ignored; None if the last finite sample is not below the tolerance
    (never settled) or there is no finite sample.
    """
    idx = np.flatnonzero(np.isfinite(error))
    if idx.size == 0:
        return None
    above = idx[error[idx] >= tolerance]
    if above.size == 0:
        return float(t[idx[0]])
    after = idx[idx > above[-1]]
    return float(t[after[0]]) if after.size else None


# ------------------------------------------------------------------------------------------
# metrics


def metrics(run: RunArrays) -> dict:
    """Return the run's metrics: one dict per follower (key ``robot_<id>``) plus totals.

    Per follower: ``final_position_error_m``, ``rms_position_error_last5s_m``,
    ``settling_time_s`` (first time after which the position error stays < 0.1 m, None if
    never), ``max_abs_v_cmd``, ``max_abs_omega_cmd``, ``v_cmd_at_start``,
    ``max_abs_dv_cmd_dt``, ``tv_v_cmd_per_s`` and ``tv_omega_cmd_per_s`` (total variation
    per second of sim time), ``max_consensus_error_after5s`` (leader x, y estimate),
    ``max_consensus_speed_error_after5s`` (leader v estimate),
    ``rms_disturbance_error_after5s``. Top level: ``duration_s``, ``wall_s``,
    ``real_time_factor`` (duration / wall time), ``steps``.
    """
    t = run.t
    dt = control_period(run)
    duration = duration_s(run)
    wall = _finite_or_none(run.wall_s)
    out: dict[str, Any] = {
        'duration_s': duration,
        'wall_s': wall,
        'real_time_factor': duration / wall if wall else None,
        'steps': run.steps,
    }
    if run.steps == 0:
        for rid in run.robot_ids:
            out[f'robot_{rid}'] = {}
        return out

    err = position_errors(run)
    t_end = float(t[-1])
    last = t >= t_end - LAST_WINDOW_S - _EPS_T
    steady = t >= STEADY_AFTER_S - _EPS_T
    cons = np.linalg.norm(run.leader_estimate[:, :, :2] - run.leader[:, None, :2], axis=-1)
    cons_v = np.abs(run.leader_estimate[:, :, 3] - run.leader[:, None, 3])
    dist = np.linalg.norm(run.disturbance_estimate - run.disturbance, axis=-1)

    for n, rid in enumerate(run.robot_ids):
        e = err[:, n]
        finite = np.flatnonzero(np.isfinite(e))
        v_cmd, w_cmd = run.cmd[:, n, 0], run.cmd[:, n, 1]
        dv = np.abs(np.diff(v_cmd))
        dw = np.abs(np.diff(w_cmd))
        max_dv = _nanmax(dv)
        out[f'robot_{rid}'] = {
            'final_position_error_m': float(e[finite[-1]]) if finite.size else None,
            'rms_position_error_last5s_m': _rms(e[last]),
            'settling_time_s': settling_time(t, e),
            'max_abs_v_cmd': _nanmax(np.abs(v_cmd)),
            'max_abs_omega_cmd': _nanmax(np.abs(w_cmd)),
            'v_cmd_at_start': _finite_or_none(v_cmd[0]),
            'max_abs_dv_cmd_dt': max_dv / dt if max_dv is not None and dt > 0 else None,
            'tv_v_cmd_per_s': (float(np.nansum(dv)) / duration
                               if duration > 0 and _finite(dv).size else None),
            'tv_omega_cmd_per_s': (float(np.nansum(dw)) / duration
                                   if duration > 0 and _finite(dw).size else None),
            'max_consensus_error_after5s': _nanmax(cons[steady, n]),
            'max_consensus_speed_error_after5s': _nanmax(cons_v[steady, n]),
            'rms_disturbance_error_after5s': _rms(dist[steady, n]),
        }
    return out


def _fmt(value: Any, none: str = '-') -> str:
    if value is None:
        return none
    if isinstance(value, float):
        return f'{value:.4g}'
    return str(value)


_SUMMARY_COLUMNS = (
    ('final_position_error_m', 'final[m]'),
    ('rms_position_error_last5s_m', 'rms5[m]'),
    ('settling_time_s', 'settle[s]'),
    ('max_abs_v_cmd', '|v|max'),
    ('max_abs_omega_cmd', '|w|max'),
    ('v_cmd_at_start', 'v(0)'),
    ('max_abs_dv_cmd_dt', '|dv/dt|'),
    ('max_consensus_error_after5s', 'cons[m]'),
    ('max_consensus_speed_error_after5s', 'cons_v'),
    ('rms_disturbance_error_after5s', 'dist_rms'),
)


def summary_text(metrics: dict) -> str:
    """Return a one-screen text table of a :func:`metrics` dict (a row per follower)."""
    robots = [k for k in metrics if k.startswith('robot_')]
    header = ['robot'] + [title for _, title in _SUMMARY_COLUMNS]
    rows = [header]
    for key in robots:
        m = metrics[key]
        rows.append([key.removeprefix('robot_')] + [
            _fmt(m.get(col), none='never' if col == 'settling_time_s' else '-')
            for col, _ in _SUMMARY_COLUMNS])
    widths = [max(len(r[c]) for r in rows) for c in range(len(header))]
    lines = ['  '.join(cell.rjust(w) for cell, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    wall = metrics.get('wall_s')
    rtf = metrics.get('real_time_factor')
    lines.insert(0, f"steps {metrics.get('steps')}, sim {_fmt(metrics.get('duration_s'))} s, "
                    f'wall {_fmt(wall)} s, real-time factor {_fmt(rtf)}')
    return '\n'.join(lines) + '\n'


# ------------------------------------------------------------------------------------------
# comparison table

_TABLE_COLUMNS = (
    # row key, metric key, reduction over followers, markdown header
    ('max_final_position_error_m', 'final_position_error_m', 'max', 'final err [m]'),
    ('max_rms_position_error_last5s_m', 'rms_position_error_last5s_m', 'max', 'rms err 5s [m]'),
    ('max_settling_time_s', 'settling_time_s', 'max_or_never', 'settling [s]'),
    ('max_abs_v_cmd', 'max_abs_v_cmd', 'max', 'max abs v_cmd'),
    ('max_abs_omega_cmd', 'max_abs_omega_cmd', 'max', 'max abs w_cmd'),
    ('max_abs_v_cmd_at_start', 'v_cmd_at_start', 'maxabs', 'abs v_cmd(0)'),
    ('max_abs_dv_cmd_dt', 'max_abs_dv_cmd_dt', 'max', 'max abs dv/dt'),
    ('max_tv_v_cmd_per_s', 'tv_v_cmd_per_s', 'max', 'TV(v_cmd)/s'),
    ('max_tv_omega_cmd_per_s', 'tv_omega_cmd_per_s', 'max', 'TV(w_cmd)/s'),
    ('max_consensus_error_after5s', 'max_consensus_error_after5s', 'max', 'consensus err [m]'),
    ('max_consensus_speed_error_after5s', 'max_consensus_speed_error_after5s', 'max',
     'consensus v err'),
    ('max_rms_disturbance_error_after5s', 'rms_disturbance_error_after5s', 'max',
     'disturbance rms err'),
)


def _ordered(names: Sequence[str]) -> list[str]:
    known = [v for v in VARIANT_ORDER if v in names]
    return known + [v for v in names if v not in known]


def _reduce(values: list[Any], how: str) -> float | None:
    if how == 'max_or_never':
        if not values or any(v is None for v in values):
            return None
        return float(max(values))
    present = [abs(v) if how == 'maxabs' else v for v in values if v is not None]
    return float(max(present)) if present else None


def comparison_table(runs: dict[str, RunArrays]) -> tuple[str, list[dict]]:
    """Return a markdown table and its rows, one per variant, worst follower per column.

    Columns: max final position error, max rms position error over the last 5 s, max
    settling time (None / "never" if any follower never settles), max |v_cmd|,
    max |omega_cmd|, max |v_cmd at k=0|, max |dv_cmd/dt|, total variation per second of
    v_cmd and omega_cmd, max consensus (position and speed) error after 5 s, max rms
    disturbance-estimate error after 5 s.
    """
    rows: list[dict] = []
    for name in _ordered(list(runs)):
        m = metrics(runs[name])
        per = [m[k] for k in m if k.startswith('robot_')]
        row: dict[str, Any] = {'variant': name}
        for key, metric, how, _ in _TABLE_COLUMNS:
            row[key] = _reduce([p.get(metric) for p in per], how)
        rows.append(row)
    header = ['variant'] + [title for *_, title in _TABLE_COLUMNS]
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    for row in rows:
        cells = [row['variant']] + [
            _fmt(row[key], none='never' if how == 'max_or_never' else '-')
            for key, _, how, _ in _TABLE_COLUMNS]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n', rows
