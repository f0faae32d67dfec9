"""Benchmark of the in-process engine (a script, not a test).

Measures, in one run so that the ratios are comparable on a shared machine:
- the paper scenario (3 followers, 30 s): wall time and real-time factor;
- generated teams of N = 10, 100, 1000 followers (random connected graphs, several leader
  links): wall time per simulated second;
- batch mode: M randomised variants of the paper scenario (initial poses, disturbances,
  noise seeds) in one vectorised run, M = 1, 10, 100, 1000.
Writes bench/results.json and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from formation_control.core import engine
from formation_control.core.params import load_scenario, validate
from formation_control.core.scenarios import team_scenario

ROOT = Path(__file__).resolve().parent.parent


def bench_paper(scn, repeats: int) -> dict:
    engine.run(scn, duration=0.1)          # compile / warm caches
    walls = []
    for _ in range(repeats):
        started = time.perf_counter()
        engine.run(scn)
        walls.append(time.perf_counter() - started)
    wall = min(walls)
    return {'followers': 3, 'sim_s': scn.scenario.duration, 'wall_s': wall,
            'real_time_factor': scn.scenario.duration / wall, 'repeats': repeats}


def bench_team(base, n: int, sim_s: float) -> dict:
    scn = validate(team_scenario(base, n, seed=n))
    started = time.perf_counter()
    engine.run(scn, duration=sim_s)
    wall = time.perf_counter() - started
    return {'followers': n, 'sim_s': sim_s, 'wall_s': wall, 'real_time_factor': sim_s / wall,
            'wall_per_follower_step_us': 1e6 * wall / (n * (sim_s / 0.01 + 1))}


def bench_batch(scn, m: int, sim_s: float, rng: np.random.Generator) -> dict:
    n = len(scn.followers)
    poses = np.array([f.initial_pose for f in scn.followers], float)
    poses = poses + rng.uniform(-1.0, 1.0, (m, n, 3)) * np.array([1.0, 1.0, 0.3])
    coeffs = engine.disturbance_coefficients(scn)
    coeffs = coeffs * rng.uniform(0.5, 1.5, (m, n, 2, 4))
    noisy = scn.with_variant(comm_noise_std=0.02)
    result = engine.run_batch(noisy, poses, coeffs, noise_seeds=rng.integers(0, 2**31, m),
                              duration=sim_s)
    return {'scenarios': m, 'followers': n, 'sim_s': sim_s, 'wall_s': result.wall_s,
            'scenario_sim_s_per_wall_s': m * sim_s / result.wall_s,
            'median_final_error_m': float(np.median(result.final_position_error)),
            'max_final_error_m': float(result.final_position_error.max())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='smaller sizes (a smoke run)')
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results.json'))
    args = parser.parse_args()
    scn = load_scenario(ROOT / 'config' / 'paper.yaml')
    rng = np.random.default_rng(0)
    results = {'machine': platform.platform(), 'python': platform.python_version(),
               'numba': engine.model._integrate_compiled is not None}
    results['paper'] = bench_paper(scn, 1 if args.quick else 3)
    sizes = [(10, 5.0), (100, 5.0)] if args.quick else [(10, 10.0), (100, 10.0), (1000, 2.0)]
    results['teams'] = [bench_team(scn, n, s) for n, s in sizes]
    batches = [1, 10] if args.quick else [1, 10, 100, 1000]
    results['batch'] = [bench_batch(scn, m, 5.0 if m < 1000 else 2.0, rng) for m in batches]
    Path(args.out).write_text(json.dumps(results, indent=2) + '\n')

    p = results['paper']
    print(f"paper scenario: {p['sim_s']:.0f} s simulated in {p['wall_s']:.3f} s wall, "
          f"real-time factor {p['real_time_factor']:.1f}")
    print('\n  N  sim[s]  wall[s]  real-time factor  us per follower-step')
    for r in results['teams']:
        print(f"{r['followers']:>5} {r['sim_s']:>6.1f} {r['wall_s']:>8.2f} "
              f"{r['real_time_factor']:>17.1f} {r['wall_per_follower_step_us']:>21.2f}")
    print('\n    M  sim[s]  wall[s]  scenario-s per wall-s  median final err [m]')
    for r in results['batch']:
        print(f"{r['scenarios']:>5} {r['sim_s']:>6.1f} {r['wall_s']:>8.2f} "
              f"{r['scenario_sim_s_per_wall_s']:>22.1f} {r['median_final_error_m']:>21.3f}")
    print(f'\nwrote {args.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
