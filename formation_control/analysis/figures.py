"""The paper's figures from :class:`RunArrays` (engine runs or bags), as PNG files.

Figures are drawn with matplotlib's Agg canvas directly (no pyplot, no display, no global
backend switch), so this module is safe to use from threads and headless machines.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from formation_control.analysis.metrics import slots, tracking_errors
from formation_control.core.angles import wrap
from formation_control.core.recording import RunArrays

#: Variants compared in figure 4 (commands).
FIG4_VARIANTS = ('proposed', 'cde', 'smc', 'backstepping')

_VARIANT_STYLE = {
    'proposed': dict(color='tab:blue', linestyle='-', label='proposed (PDE)'),
    'cde': dict(color='tab:orange', linestyle='--', label='CDE'),
    'smc': dict(color='tab:green', linestyle='-.', label='SMC'),
    'backstepping': dict(color='tab:red', linestyle=':', label='backstepping'),
    'no_observer': dict(color='tab:purple', linestyle='--', label='without ESO'),
    'comm_noise': dict(color='tab:brown', linestyle='-', label='proposed, communication noise'),
    'noise_backstepping': dict(color='tab:red', linestyle='-', label='backstepping, same noise'),
    'paper_gains': dict(color='tab:gray', linestyle='--', label='paper\'s printed gains'),
}
_EPS_T = 1e-9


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


def _robots(run: RunArrays) -> list[tuple[int, int, str]]:
    """Return ``(index, robot id, colour)`` per follower."""
    return [(n, rid, f'C{n % 10}') for n, rid in enumerate(run.robot_ids)]


#: Line styles per follower, so that followers whose curves coincide (the paper's
#: followers 2 and 3 share their leader estimate) stay visible: later ones dashed, thinner.
_LINESTYLES = ('-', '--', ':', '-.')


def _robot_style(n: int, rid: int) -> dict[str, Any]:
    """Plot style of follower number ``n`` (id ``rid``)."""
    return dict(color=f'C{n % 10}', linestyle=_LINESTYLES[n % len(_LINESTYLES)],
                linewidth=max(0.8, 2.0 - 0.4 * n), label=f'follower {rid}')


def _panel(ax: Axes, letter: str) -> None:
    """Mark a panel with its letter (A, B, ...) in the top left corner, as in the paper."""
    ax.text(0.01, 0.97, letter, transform=ax.transAxes, fontsize=11, fontweight='bold',
            va='top', ha='left')


def _busiest_window(run: RunArrays, channel: int, width_s: float, after_s: float
                    ) -> tuple[float, float]:
    """Window of ``width_s`` after ``after_s`` where the command varies most (its TV)."""
    t, cmd = run.t, run.cmd[..., channel]
    steps = np.abs(np.diff(cmd, axis=0))
    steps = np.where(np.isfinite(steps), steps, 0.0).sum(axis=1)
    period = float(t[1] - t[0]) if t.size > 1 else 1.0
    width = max(1, int(round(width_s / period)))
    start = int(np.searchsorted(t, after_s))
    if steps.size - start <= width:
        return float(t[0]), float(t[0]) + width_s
    window = np.convolve(steps[start:], np.ones(width), mode='valid')
    first = start + int(np.argmax(window))
    return float(t[first]), float(t[first]) + width_s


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
    err[..., 2] = wrap(err[..., 2])
    fig, axes = _figure(5, 1, height=1.8)
    for c, label in enumerate(labels):
        ax = axes[c, 0]
        for n, rid, _ in _robots(run):
            ax.plot(run.t, err[:, n, c], **_robot_style(n, rid))
        ax.set_ylabel(f'err {label}', fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=max(1, run.followers))
    axes[0, 0].set_title('Consensus error of the leader estimate (estimate - leader)')
    axes[-1, 0].set_xlabel('t [s]')
    return _save(fig, path)


def _plot_commands(run: RunArrays, path: Path, zoom_s: float = 1.0) -> Path:
    fig, axes = _figure(2, 2, width=12.0, height=3.2, sharex=False)
    for c, label in enumerate(('v_cmd [m/s]', 'omega_cmd [rad/s]')):
        for col in range(2):
            ax = axes[c, col]
            sel = slice(None) if col == 0 else run.t <= run.t[0] + zoom_s + _EPS_T
            for n, rid, _ in _robots(run):
                ax.plot(run.t[sel], run.cmd[sel, n, c], **_robot_style(n, rid))
            ax.grid(True, alpha=0.3)
            if col == 0:
                ax.set_ylabel(label)
        axes[c, 1].set_title(f'first {zoom_s:g} s' if c == 0 else '', fontsize=9)
    axes[0, 0].legend(fontsize=8, loc='best')
    axes[0, 0].set_title('Kinematic commands')
    axes[-1, 0].set_xlabel('t [s]')
    axes[-1, 1].set_xlabel('t [s]')
    return _save(fig, path)


def _plot_observer(run: RunArrays, path: Path) -> Path:
    rows = (('v [m/s]', run.truth[..., 3], run.state_estimate[..., 3]),
            ('omega [rad/s]', run.truth[..., 4], run.state_estimate[..., 4]),
            ('delta1 [m/s^2]', run.disturbance[..., 0], run.disturbance_estimate[..., 0]),
            ('delta2 [rad/s^2]', run.disturbance[..., 1], run.disturbance_estimate[..., 1]))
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
        for n, rid, _ in _robots(run):
            ax.plot(run.t, e[:, n], **_robot_style(n, rid))
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title('Tracking error in the follower frame (driving, lateral, heading)')
    axes[-1, 0].set_xlabel('t [s]')
    return _save(fig, path)


def figures(run: RunArrays, out_dir: str | Path) -> list[Path]:
    """Write the single-run figures as PNGs into ``out_dir``; return their paths.

    ``trajectories.png`` (paper fig. 2), ``consensus_error.png`` (fig. 3),
    ``commands.png`` (with the first 1 s beside it), ``observer.png`` (fig. 5),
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


def _plot_fig4(runs: dict[str, RunArrays], path: Path, zoom_s: float = 1.0) -> Path:
    """Commands of each variant: full runs (A-C linear, D-F angular) and a zoom on each.

    The zoom shows, for the CDE and the proposed estimator (PDE) only, the second where the
    CDE's command varies most after 5 s (its switching steps; without CDE: the first
    second); the proposed estimator is drawn on top.
    """
    names = [v for v in FIG4_VARIANTS if v in runs]
    ref = runs[names[0]]
    cols = max(1, ref.followers)
    zoom = (_busiest_window(runs['cde'], 0, zoom_s, 5.0) if 'cde' in runs
            else (float(ref.t[0]), float(ref.t[0]) + zoom_s))
    fig, axes = _figure(4, cols, width=4.5 * cols, height=2.6, sharex=False)
    letters = 'ABCDEFGHIJKLMNOPQRSTUVWXYZ'
    for c, label in enumerate(('v_cmd [m/s]', 'omega_cmd [rad/s]')):
        for n, rid in enumerate(ref.robot_ids):
            for z in range(2):
                ax = axes[2 * c + z, n]
                # the zoom compares the estimators: the proposed one last, on top
                shown = names if z == 0 else [v for v in names if v in ('cde', 'proposed')]
                for name in reversed(shown):
                    run = runs[name]
                    if rid not in run.robot_ids:
                        continue
                    sel = slice(None) if z == 0 else \
                        (run.t >= zoom[0] - _EPS_T) & (run.t <= zoom[1] + _EPS_T)
                    style = dict(_VARIANT_STYLE.get(name, dict(label=name)))
                    top = name == 'proposed'
                    ax.plot(run.t[sel], run.cmd[sel, run.robot_ids.index(rid), c],
                            linewidth=1.8 if top else 1.1, zorder=3 if top else 2,
                            alpha=1.0 if top else 0.85, **style)
                ax.grid(True, alpha=0.3)
                letter = letters[(c * cols + n) % len(letters)]
                _panel(ax, letter if z == 0 else f'{letter} zoom: CDE and PDE')
                if n == 0:
                    ax.set_ylabel(label)
                if c == 0 and z == 0:
                    ax.set_title(f'follower {rid}')
    for n in range(cols):
        axes[-1, n].set_xlabel('t [s]')
    axes[0, 0].legend(fontsize=8, loc='lower right')
    fig.suptitle(f'Fig. 4: velocity commands (A-C linear, D-F angular; zoom: '
                 f'{zoom[0]:.1f}-{zoom[1]:.1f} s)')
    return _save(fig, path)


def _plot_fig6_observer(runs: dict[str, RunArrays], path: Path, steady_s: float = 5.0
                        ) -> Path:
    """Tracking errors with and without the ESO: the whole run and, at its own scale, t >= 5 s.

    The start-up errors are metres, the observer's effect centimetres: the right column
    shows it.
    """
    names = [v for v in ('proposed', 'no_observer') if v in runs]
    fig, axes = _figure(3, 2, width=12.0, height=2.4, sharex=False)
    for name in names:
        run = runs[name]
        errors = tracking_errors(run)
        style = dict(_VARIANT_STYLE[name])
        label = 'with ESO' if name == 'proposed' else 'without ESO'
        style.pop('label')
        style.pop('color')
        late = run.t >= steady_s - _EPS_T
        for r, e in enumerate(errors):
            for n, rid, color in _robots(run):
                for col, sel in enumerate((slice(None), late)):
                    axes[r, col].plot(run.t[sel], e[sel, n], color=color, linewidth=1.2,
                                      label=f'follower {rid}, {label}', **style)
    for r, label in enumerate(_TRACKING_LABELS):
        axes[r, 0].set_ylabel(label)
        for col in range(2):
            axes[r, col].grid(True, alpha=0.3)
        _panel(axes[r, 0], 'ABC'[r])
        _panel(axes[r, 1], f'{"ABC"[r]}, t >= {steady_s:g} s')
    axes[0, 1].legend(fontsize=7, ncol=2)
    axes[0, 0].set_title('Fig. 6A-C: tracking error with (solid) and without (dashed) ESO')
    axes[0, 1].set_title(f'the same from t = {steady_s:g} s, at its own scale', fontsize=9)
    axes[-1, 0].set_xlabel('t [s]')
    axes[-1, 1].set_xlabel('t [s]')
    return _save(fig, path)


def _plot_fig6_noise(runs: dict[str, RunArrays], path: Path) -> Path:
    """Linear velocity commands under communication noise, with backstepping under it too."""
    names = [v for v in ('noise_backstepping', 'proposed', 'comm_noise') if v in runs]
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
                ax.plot(run.t, run.cmd[:, run.robot_ids.index(rid), 0], linewidth=1.2,
                        zorder=3 if name == 'comm_noise' else 2, **style)
        ax.set_ylabel(f'v_cmd {rid} [m/s]')
        ax.grid(True, alpha=0.3)
        _panel(ax, 'DEFGHIJKLMNOPQRSTUVWXYZ'[n % 23])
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
    ``fig6_comm_noise.png`` (``comm_noise``, vs ``proposed`` and ``noise_backstepping`` if
    present).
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
