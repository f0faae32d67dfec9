"""Tests of formation_control.analysis: metrics, tables and figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from formation_control.analysis import (
    comparison_figures,
    comparison_table,
    figures,
    metrics,
    position_errors,
    settling_time,
    summary_text,
    tracking_errors,
)
from formation_control.core.angles import wrap
from formation_control.core.recording import RunArrays

DT = 0.01
OFFSETS = {1: (3.0, 0.0), 2: (5.0, 4.0), 3: (5.0, -4.0)}
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def make_run(steps: int = 1000, ids: tuple[int, ...] = (1, 2, 3)) -> RunArrays:
    """Return a run whose followers sit exactly in their slots, heading like the leader."""
    scenario = {
        'scenario': {'duration': (steps - 1) * DT, 'control_period': DT},
        'followers': [{'id': i, 'offset': list(OFFSETS[i])} for i in ids],
    }
    run = RunArrays.empty(steps, list(ids), scenario, DT)
    t = run.t
    run.leader[:] = np.stack([1 + t, 4 + 0.5 * np.cos(-np.pi / 2 + t),
                              np.arctan2(0.5 * np.cos(t), 1.0), 1 - np.exp(-2 * t),
                              0.1 * np.sin(t)], axis=1)
    for n, rid in enumerate(ids):
        run.truth[:, n, :2] = run.leader[:, :2] - np.asarray(OFFSETS[rid])
        run.truth[:, n, 2:] = run.leader[:, 2:]
        run.pose[:, n] = run.truth[:, n, :3]
        run.state_estimate[:, n] = run.truth[:, n]
        run.leader_estimate[:, n] = run.leader
        run.disturbance[:, n] = np.stack([np.sin(t), np.cos(t)], axis=1)
        run.disturbance_estimate[:, n] = run.disturbance[:, n]
        run.cmd[:, n] = run.leader[:, 3:5]
        run.effort[:, n] = 0.1
    return run


def test_constant_offset_error_never_settles() -> None:
    """A constant 0.2 m error: final and rms error 0.2, never settles."""
    run = make_run()
    angle = 0.7
    run.truth[:, 0, :2] += 0.2 * np.array([np.cos(angle), np.sin(angle)])
    m = metrics(run)
    r1 = m['robot_1']
    assert r1['final_position_error_m'] == pytest.approx(0.2, abs=1e-12)
    assert r1['rms_position_error_last5s_m'] == pytest.approx(0.2, abs=1e-12)
    assert r1['settling_time_s'] is None
    # untouched followers: zero error, settled from the start
    assert m['robot_2']['final_position_error_m'] == pytest.approx(0.0, abs=1e-12)
    assert m['robot_2']['settling_time_s'] == 0.0


def test_exponential_error_settling_time() -> None:
    """An exponentially decaying error settles at tau ln(e0 / 0.1), within a step."""
    run = make_run()
    e0, tau = 2.0, 0.8
    decay = e0 * np.exp(-run.t / tau)
    direction = np.array([0.6, -0.8])
    run.truth[:, 1, :2] += decay[:, None] * direction
    settle = metrics(run)['robot_2']['settling_time_s']
    analytic = tau * math.log(e0 / 0.1)
    assert analytic <= settle <= analytic + DT + 1e-12
    np.testing.assert_allclose(position_errors(run)[:, 1], decay, atol=1e-12)


def test_settling_time_edge_cases() -> None:
    """Settling time with re-crossings, late settling, never and NaNs."""
    t = np.arange(6) * 0.5
    assert settling_time(t, np.array([1, 0.05, 0.2, 0.05, 0.05, 0.05])) == 1.5
    assert settling_time(t, np.array([1, 1, 1, 1, 1, 0.05])) == 2.5
    assert settling_time(t, np.array([1, 1, 1, 1, 1, 1.0])) is None
    assert settling_time(t, np.array([1, 0.01, np.nan, 0.02, np.nan, np.nan])) == 0.5
    assert settling_time(t, np.full(6, np.nan)) is None


def test_tracking_errors_body_frame() -> None:
    """Driving, lateral and heading errors in the follower frame."""
    run = make_run(steps=10, ids=(1,))
    heading = 0.5
    run.truth[:, 0, 2] = heading
    slot = run.leader[:, :2] - np.asarray(OFFSETS[1])
    forward = np.array([np.cos(heading), np.sin(heading)])
    left = np.array([-np.sin(heading), np.cos(heading)])
    # the slot lies 0.3 m ahead of and 0.2 m to the left of the follower
    run.truth[:, 0, :2] = slot - 0.3 * forward - 0.2 * left
    run.leader[:, 2] = 3.0
    run.truth[:5, 0, 2] = -3.0     # e_theta = wrap(6.0) = 6 - 2 pi
    run.truth[:5, 0, :2] = slot[:5]
    e_d, e_l, e_th = tracking_errors(run)
    assert e_d.shape == e_l.shape == e_th.shape == (10, 1)
    np.testing.assert_allclose(e_d[5:, 0], 0.3, atol=1e-12)
    np.testing.assert_allclose(e_l[5:, 0], 0.2, atol=1e-12)
    np.testing.assert_allclose(e_th[5:, 0], 3.0 - heading, atol=1e-12)
    np.testing.assert_allclose(e_th[:5, 0], 6.0 - 2 * np.pi, atol=1e-12)
    np.testing.assert_allclose(e_d[:5, 0], 0.0, atol=1e-12)
    assert wrap(np.pi) == pytest.approx(-np.pi)


def test_command_consensus_disturbance_metrics() -> None:
    """Command, consensus and disturbance metrics on known signals."""
    run = make_run()
    t = run.t
    n = 2                                  # robot 3
    run.cmd[:, n, 0] = 0.25 + 0.5 * t      # ramp: dv/dt = 0.5, TV per second = 0.5
    run.cmd[:, n, 1] = -2.0 * np.exp(-t)
    run.cmd[700, n, 0] = np.nan            # a lost sample must not break anything
    after = t >= 5.0 - 1e-9
    run.leader_estimate[:, n, :2] += np.where(after, 1.0, 3.0)[:, None] * np.array([0.3, 0.4])
    run.leader_estimate[:, n, 3] += np.where(after, 0.05, 1.0)
    run.disturbance_estimate[:, n] += np.where(after, 1.0, 10.0)[:, None] * np.array([0.6, 0.8])
    run.wall_s = 2.0
    m = metrics(run)
    r3 = m['robot_3']
    assert r3['v_cmd_at_start'] == pytest.approx(0.25)
    assert r3['max_abs_v_cmd'] == pytest.approx(0.25 + 0.5 * t[-1])
    assert r3['max_abs_omega_cmd'] == pytest.approx(2.0)
    assert r3['max_abs_dv_cmd_dt'] == pytest.approx(0.5, rel=1e-9)
    duration = t[-1] - t[0]
    assert r3['tv_v_cmd_per_s'] == pytest.approx(0.5 * (duration - 2 * DT) / duration)
    assert r3['tv_omega_cmd_per_s'] == pytest.approx(2.0 * (1 - np.exp(-t[-1])) / duration)
    assert r3['max_consensus_error_after5s'] == pytest.approx(0.5)
    assert r3['max_consensus_speed_error_after5s'] == pytest.approx(0.05)
    assert r3['rms_disturbance_error_after5s'] == pytest.approx(1.0)
    assert m['robot_1']['max_consensus_error_after5s'] == pytest.approx(0.0, abs=1e-15)
    assert m['duration_s'] == pytest.approx(9.99)
    assert m['wall_s'] == 2.0
    assert m['real_time_factor'] == pytest.approx(9.99 / 2.0)
    assert m['steps'] == 1000
    json.dumps(m)                          # JSON-ready: no NaN, no numpy types
    assert 'NaN' not in json.dumps(m)


def test_metrics_unknown_wall_time_and_missing_data() -> None:
    """Undefined metrics are None, not NaN."""
    run = make_run(steps=300)              # 3 s: no samples after 5 s
    run.cmd[:, 0] = np.nan
    m = metrics(run)
    assert m['wall_s'] is None and m['real_time_factor'] is None
    r1 = m['robot_1']
    assert r1['max_abs_v_cmd'] is None and r1['v_cmd_at_start'] is None
    assert r1['max_abs_dv_cmd_dt'] is None and r1['tv_v_cmd_per_s'] is None
    assert r1['max_consensus_error_after5s'] is None
    assert r1['rms_position_error_last5s_m'] == pytest.approx(0.0, abs=1e-12)
    json.dumps(m)


def test_missing_offset_is_a_clear_error() -> None:
    """A follower without a scenario offset is a ValueError naming it."""
    run = make_run(steps=10)
    run.scenario['followers'] = run.scenario['followers'][:2]
    with pytest.raises(ValueError, match='id 3'):
        metrics(run)


def test_summary_text() -> None:
    """The summary is a table with one row per follower."""
    run = make_run()
    run.truth[:, 0, 0] += 0.2
    text = summary_text(metrics(run))
    lines = text.strip().splitlines()
    assert len(lines) == 3 + 3          # info, header, rule, one row per follower
    assert 'never' in lines[3] and lines[3].split()[0] == '1'
    assert lines[4].split()[0] == '2' and lines[5].split()[0] == '3'
    assert all(len(line) <= 160 for line in lines)


def _variants() -> dict[str, RunArrays]:
    runs = {}
    for k, name in enumerate(('smc', 'proposed', 'cde', 'backstepping', 'no_observer',
                              'comm_noise', 'custom')):
        run = make_run(steps=300)
        run.truth[:, :, 0] += 0.01 * (k + 1)
        run.cmd[:, :, 0] += 0.1 * k * np.sin(40 * run.t)[:, None]
        runs[name] = run
    return runs


def test_comparison_table() -> None:
    """The comparison table orders variants and reduces over followers."""
    runs = _variants()
    runs['smc'].truth[:, 2, 1] += 1.0             # smc: follower 3 never settles
    markdown, rows = comparison_table(runs)
    names = [r['variant'] for r in rows]
    assert names == ['proposed', 'cde', 'backstepping', 'smc', 'no_observer', 'comm_noise',
                     'custom']
    by = {r['variant']: r for r in rows}
    assert by['proposed']['max_final_position_error_m'] == pytest.approx(0.02)
    assert by['proposed']['max_settling_time_s'] == 0.0
    assert by['smc']['max_settling_time_s'] is None
    assert by['smc']['max_final_position_error_m'] == pytest.approx(math.hypot(0.01, 1.0))
    assert by['proposed']['max_tv_v_cmd_per_s'] < by['cde']['max_tv_v_cmd_per_s']
    assert by['proposed']['max_abs_v_cmd_at_start'] == pytest.approx(0.0)
    lines = markdown.strip().splitlines()
    assert len(lines) == 2 + len(runs)
    assert lines[0].startswith('| variant |')
    assert len({line.count('|') for line in lines}) == 1, 'same number of cells in every row'
    smc_line = next(line for line in lines if line.startswith('| smc |'))
    assert 'never' in smc_line
    json.dumps(rows)


def _assert_pngs(paths: list[Path], names: set[str]) -> None:
    assert {p.name for p in paths} == names
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000, p


def test_figures_write_pngs(tmp_path: Path) -> None:
    """figures() writes the five single-run PNGs."""
    run = make_run(steps=300)
    run.truth[:, 1, :2] += np.exp(-run.t)[:, None]
    run.cmd[50:60, 0] = np.nan
    paths = figures(run, tmp_path / 'fig')
    _assert_pngs(paths, {'trajectories.png', 'consensus_error.png', 'commands.png',
                         'observer.png', 'tracking_error.png'})
    assert all(p.parent == tmp_path / 'fig' for p in paths)


@pytest.mark.slow
def test_comparison_figures(tmp_path: Path) -> None:
    """comparison_figures() writes the figures whose variants are present."""
    paths = comparison_figures(_variants(), tmp_path)
    _assert_pngs(paths, {'fig2_trajectories.png', 'fig3_consensus.png', 'fig5_observer.png',
                         'fig4_commands.png', 'fig6_tracking_no_observer.png',
                         'fig6_comm_noise.png'})
    only = comparison_figures({'cde': make_run(steps=50)}, tmp_path / 'only')
    _assert_pngs(only, {'fig4_commands.png'})
