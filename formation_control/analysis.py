"""Metrics, tables and the paper's figures from a :class:`RunArrays` (engine run or bag).

Formation slot of follower ``i``: ``leader_xy - offset_i`` with ``offset_i`` the
``offset`` of the scenario's follower entry with id ``i``. Position error is
``|truth_xy - slot|``. Tracking errors in the follower's body frame (paper eq. 31, from
the true state): ``[e_D, e_L] = R(-theta) (slot - truth_xy)``,
``e_theta = wrap(leader_theta - theta)``.

Figures are drawn with matplotlib's Agg canvas directly (no pyplot, no display, no global
backend switch), so this module is safe to use from threads and headless machines.
Metric values are plain floats, or None where undefined (no samples, never settled), so
a metrics dict is JSON-serialisable as it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from formation_control.core import angles
from formation_control.core.recording import RunArrays

#: Position error below which a follower counts as settled [m].
SETTLING_TOLERANCE_M = 0.1
#: Start of the window of the "after 5 s" metrics [s].
STEADY_AFTER_S = 5.0
#: Length of the final window of the rms position error [s].
LAST_WINDOW_S = 5.0
#: Variant names in the order tables and legends list them.
VARIANT_ORDER = ('proposed', 'cde', 'backstepping', 'smc', 'no_observer', 'comm_noise')
#: Variants compared in figure 4 (commands).
FIG4_VARIANTS = ('proposed', 'cde', 'smc', 'backstepping')

_VARIANT_STYLE = {
    'proposed': dict(color='tab:blue', linestyle='-', label='proposed (PDE)'),
    'cde': dict(color='tab:orange', linestyle='--', label='CDE'),
    'smc': dict(color='tab:green', linestyle='-.', label='SMC'),
    'backstepping': dict(color='tab:red', linestyle=':', label='backstepping'),
    'no_observer': dict(color='tab:purple', linestyle='--', label='without ESO'),
    'comm_noise': dict(color='tab:brown', linestyle='--', label='communication noise'),
}
_EPS_T = 1e-9


# ------------------------------------------------------------------------------------------
# helpers


def wrap_angle(angle: Any) -> Any:
    """Wrap an angle (or array) to ``[-pi, pi)`` (:func:`formation_control.core.angles.wrap`)."""
    return angles.wrap(angle)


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


def slots(run: RunArrays) -> np.ndarray:
    """Return the formation slots ``(K, N, 2)``: ``leader_xy - offset_i``."""
    return run.leader[:, None, :2] - offsets(run)[None, :, :]


def position_errors(run: RunArrays) -> np.ndarray:
    """Return the position errors ``(K, N)``: ``|truth_xy - slot|`` [m]."""
    return np.linalg.norm(run.truth[:, :, :2] - slots(run), axis=-1)


def tracking_errors(run: RunArrays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the body-frame tracking errors ``(e_D, e_L, e_theta)``, each ``(K, N)``.

    ``(slot - truth_xy)`` rotated into the true heading frame (driving, lateral), and
    ``wrap(leader_theta - theta)``.
    """
    d = slots(run) - run.truth[:, :, :2]
    theta = run.truth[:, :, 2]
    c, s = np.cos(theta), np.sin(theta)
    e_d = c * d[..., 0] + s * d[..., 1]
    e_l = -s * d[..., 0] + c * d[..., 1]
    e_th = wrap_angle(run.leader[:, None, 2] - theta)
    return e_d, e_l, e_th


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


# ------------------------------------------------------------------------------------------
# figures


def _figure(rows: int, cols: int, width: float = 11.0, height: float = 2.4,
            sharex: bool = True) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(width, max(3.0, height * rows)), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _zoom_inset(ax: Axes, series: list[tuple[np.ndarray, np.ndarray, dict]],
                t_max: float) -> None:
    """Add an inset to ``ax`` showing the ``(t, y, style)`` series on ``t <= t_max``."""
    drawn = False
    ins = None
    for t, y, style in series:
        sel = t <= t_max + _EPS_T
        if np.count_nonzero(sel) < 2:
            continue
        if ins is None:
            ins = ax.inset_axes([0.58, 0.52, 0.4, 0.44])
        kwargs = {k: v for k, v in style.items() if k != 'label'}
        ins.plot(t[sel], y[sel], linewidth=1.0, **kwargs)
        drawn = True
    if ins is None or not drawn:
        return
    ins.set_xlim(min(float(t[0]) for t, _, _ in series), t_max)
    ins.tick_params(labelsize=7)
    ins.set_title(f'zoom t <= {t_max:g} s', fontsize=7)
    ax.indicate_inset_zoom(ins, edgecolor='0.5')


def _robots(run: RunArrays) -> list[tuple[int, int, str]]:
    """Return ``(index, robot id, colour)`` per follower."""
    return [(n, rid, f'C{n % 10}') for n, rid in enumerate(run.robot_ids)]


def _plot_trajectories(run: RunArrays, path: Path, title: str = '') -> Path:
    fig = Figure(figsize=(8.0, 6.5), layout='constrained')
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot(run.leader[:, 0], run.leader[:, 1], 'k--', linewidth=1.5, label='leader')
    slot = slots(run)
    for n, rid, color in _robots(run):
        xy = run.truth[:, n, :2]
        ax.plot(xy[:, 0], xy[:, 1], color=color, label=f'follower {rid}')
        ok = np.flatnonzero(np.isfinite(xy).all(axis=1))
        if ok.size:
            ax.plot(*xy[ok[0]], 'o', color=color, markersize=6)
            ax.plot(*xy[ok[-1]], 's', color=color, markersize=6)
        ok_slot = np.flatnonzero(np.isfinite(slot[:, n]).all(axis=1))
        if ok_slot.size:
            ax.plot(*slot[ok_slot[-1], n], 'x', color=color, markersize=10, markeredgewidth=2)
    ok = np.flatnonzero(np.isfinite(run.leader[:, :2]).all(axis=1))
    if ok.size:
        ax.plot(*run.leader[ok[0], :2], 'ko', markersize=6)
        ax.plot(*run.leader[ok[-1], :2], 'ks', markersize=6)
    ax.plot([], [], 'o', color='0.4', label='start')
    ax.plot([], [], 's', color='0.4', label='end')
    ax.plot([], [], 'x', color='0.4', markeredgewidth=2, label='slot at end')
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc='best')
    ax.set_title(title or 'Leader and follower trajectories')
    return _save(fig, path)


def _plot_consensus(run: RunArrays, path: Path) -> Path:
    labels = ('x [m]', 'y [m]', 'theta [rad]', 'v [m/s]', 'omega [rad/s]')
    err = run.leader_estimate - run.leader[:, None, :]
    err[..., 2] = wrap_angle(err[..., 2])
    fig, axes = _figure(5, 1, height=1.8)
    for c, label in enumerate(labels):
        ax = axes[c, 0]
        for n, rid, color in _robots(run):
            ax.plot(run.t, err[:, n, c], color=color, label=f'follower {rid}')
        ax.set_ylabel(f'err {label}', fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=max(1, run.followers))
    axes[0, 0].set_title('Consensus error of the leader estimate (estimate - leader)')
    axes[-1, 0].set_xlabel('t [s]')
    return _save(fig, path)


def _plot_commands(run: RunArrays, path: Path, zoom_s: float = 1.0) -> Path:
    fig, axes = _figure(2, 1, height=3.2)
    for c, label in enumerate(('v_cmd [m/s]', 'omega_cmd [rad/s]')):
        ax = axes[c, 0]
        series = []
        for n, rid, color in _robots(run):
            style = dict(color=color, label=f'follower {rid}')
            ax.plot(run.t, run.cmd[:, n, c], **style)
            series.append((run.t, run.cmd[:, n, c], style))
        _zoom_inset(ax, series, zoom_s)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc='lower left')
    axes[0, 0].set_title('Kinematic commands')
    axes[-1, 0].set_xlabel('t [s]')
    return _save(fig, path)


def _plot_observer(run: RunArrays, path: Path) -> Path:
    rows = (('v [m/s]', run.truth[..., 3], run.state_estimate[..., 3]),
            ('omega [rad/s]', run.truth[..., 4], run.state_estimate[..., 4]),
            ('delta1', run.disturbance[..., 0], run.disturbance_estimate[..., 0]),
            ('delta2', run.disturbance[..., 1], run.disturbance_estimate[..., 1]))
    cols = max(1, run.followers)
    fig, axes = _figure(len(rows), cols, width=4.0 * cols, height=2.0)
    for n, rid in enumerate(run.robot_ids):
        for r, (label, true, est) in enumerate(rows):
            ax = axes[r, n]
            ax.plot(run.t, true[:, n], 'k-', linewidth=1.2, label='true')
            ax.plot(run.t, est[:, n], 'C3--', linewidth=1.2, label='estimated')
            ax.grid(True, alpha=0.3)
            if n == 0:
                ax.set_ylabel(label)
        axes[0, n].set_title(f'follower {rid}')
        axes[-1, n].set_xlabel('t [s]')
    axes[0, 0].legend(fontsize=8)
    fig.suptitle('Observer: velocity and disturbance estimates vs truth')
    return _save(fig, path)


_TRACKING_LABELS = ('e_D [m]', 'e_L [m]', 'e_theta [rad]')


def _plot_tracking(run: RunArrays, path: Path) -> Path:
    errors = tracking_errors(run)
    fig, axes = _figure(3, 1, height=2.4)
    for r, (label, e) in enumerate(zip(_TRACKING_LABELS, errors, strict=True)):
        ax = axes[r, 0]
        for n, rid, color in _robots(run):
            ax.plot(run.t, e[:, n], color=color, label=f'follower {rid}')
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title('Tracking error in the follower frame (driving, lateral, heading)')
    axes[-1, 0].set_xlabel('t [s]')
    return _save(fig, path)


def figures(run: RunArrays, out_dir: str | Path) -> list[Path]:
    """Write the single-run figures as PNGs into ``out_dir``; return their paths.

    ``trajectories.png`` (paper fig. 2), ``consensus_error.png`` (fig. 3),
    ``commands.png`` (with a zoom on the first 1 s), ``observer.png`` (fig. 5),
    ``tracking_error.png``.
    """
    out = Path(out_dir)
    return [
        _plot_trajectories(run, out / 'trajectories.png'),
        _plot_consensus(run, out / 'consensus_error.png'),
        _plot_commands(run, out / 'commands.png'),
        _plot_observer(run, out / 'observer.png'),
        _plot_tracking(run, out / 'tracking_error.png'),
    ]


def _plot_fig4(runs: dict[str, RunArrays], path: Path, zoom_s: float = 1.5) -> Path:
    names = [v for v in FIG4_VARIANTS if v in runs]
    ref = runs[names[0]]
    cols = max(1, ref.followers)
    fig, axes = _figure(2, cols, width=4.5 * cols, height=3.2)
    for c, label in enumerate(('v_cmd [m/s]', 'omega_cmd [rad/s]')):
        for n, rid in enumerate(ref.robot_ids):
            ax = axes[c, n]
            series = []
            for name in names:
                run = runs[name]
                if rid not in run.robot_ids:
                    continue
                y = run.cmd[:, run.robot_ids.index(rid), c]
                style = _VARIANT_STYLE.get(name, dict(label=name))
                ax.plot(run.t, y, linewidth=1.2, **style)
                series.append((run.t, y, style))
            _zoom_inset(ax, series, zoom_s)
            ax.grid(True, alpha=0.3)
            if n == 0:
                ax.set_ylabel(label)
            if c == 0:
                ax.set_title(f'follower {rid}')
            else:
                ax.set_xlabel('t [s]')
    axes[0, 0].legend(fontsize=8, loc='lower left')
    fig.suptitle('Fig. 4: velocity commands (A-C linear, D-F angular)')
    return _save(fig, path)


def _plot_fig6_observer(runs: dict[str, RunArrays], path: Path) -> Path:
    names = [v for v in ('proposed', 'no_observer') if v in runs]
    fig, axes = _figure(3, 1, height=2.4)
    for name in names:
        run = runs[name]
        errors = tracking_errors(run)
        style = dict(_VARIANT_STYLE[name])
        label = 'with ESO' if name == 'proposed' else 'without ESO'
        style.pop('label')
        style.pop('color')
        for r, e in enumerate(errors):
            for n, rid, color in _robots(run):
                axes[r, 0].plot(run.t, e[:, n], color=color, linewidth=1.2,
                                label=f'follower {rid}, {label}', **style)
    for r, label in enumerate(_TRACKING_LABELS):
        axes[r, 0].set_ylabel(label)
        axes[r, 0].grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=2)
    axes[0, 0].set_title('Fig. 6A-C: tracking error with (solid) and without (dashed) ESO')
    axes[-1, 0].set_xlabel('t [s]')
    return _save(fig, path)


def _plot_fig6_noise(runs: dict[str, RunArrays], path: Path) -> Path:
    names = [v for v in ('proposed', 'comm_noise') if v in runs]
    ref = runs['comm_noise'] if 'comm_noise' in runs else runs[names[0]]
    rows = max(1, ref.followers)
    fig, axes = _figure(rows, 1, height=2.4)
    for n, rid in enumerate(ref.robot_ids):
        ax = axes[n, 0]
        for name in names:
            run = runs[name]
            if rid in run.robot_ids:
                style = dict(_VARIANT_STYLE[name])
                if name == 'proposed':
                    style['label'] = 'proposed (no noise)'
                ax.plot(run.t, run.cmd[:, run.robot_ids.index(rid), 0], linewidth=1.2, **style)
        ax.set_ylabel(f'v_cmd {rid} [m/s]')
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title('Fig. 6D-F: linear velocity command under communication noise')
    axes[-1, 0].set_xlabel('t [s]')
    return _save(fig, path)


def comparison_figures(runs: dict[str, RunArrays], out_dir: str | Path) -> list[Path]:
    """Write the paper's comparison figures from variant runs; return the paths written.

    ``runs`` is keyed by variant name (``proposed``, ``cde``, ``backstepping``, ``smc``,
    ``no_observer``, ``comm_noise``); a figure is written when a variant it needs is there:
    ``fig2_trajectories.png``, ``fig3_consensus.png``, ``fig5_observer.png`` (from
    ``proposed``), ``fig4_commands.png`` (any of proposed/cde/smc/backstepping),
    ``fig6_tracking_no_observer.png`` (``no_observer``, vs ``proposed`` if present),
    ``fig6_comm_noise.png`` (``comm_noise``, vs ``proposed`` if present).
    """
    out = Path(out_dir)
    written: list[Path] = []
    if 'proposed' in runs:
        proposed = runs['proposed']
        written.append(_plot_trajectories(proposed, out / 'fig2_trajectories.png',
                                          'Fig. 2: positions of the robots (proposed)'))
        written.append(_plot_consensus(proposed, out / 'fig3_consensus.png'))
        written.append(_plot_observer(proposed, out / 'fig5_observer.png'))
    if any(v in runs for v in FIG4_VARIANTS):
        written.append(_plot_fig4(runs, out / 'fig4_commands.png'))
    if 'no_observer' in runs:
        written.append(_plot_fig6_observer(runs, out / 'fig6_tracking_no_observer.png'))
    if 'comm_noise' in runs:
        written.append(_plot_fig6_noise(runs, out / 'fig6_comm_noise.png'))
    return written
