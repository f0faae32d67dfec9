"""Default gains on every graph kind (a script, not a test): the closing table of issue 10.

For each graph kind (path, ring, star, complete, k-nearest with k = 3, random) and team size
N = 3, 10, 30: a generated scenario (``generators.scenario_dict``: wedge formation in the
world frame, one leader link at follower 1, which is a path's end and a star's centre, and
for N = 30 also three links spread over the ids; seed 1, initial poses within 1 m of the
slots) with the default (designed) gains, run
in-process at 100 Hz for 60 s, with two leaders: the generator's sinusoid (3 m at
0.15 rad/s) and the paper's (0.5 m at 1 rad/s). Reported per run: the worst slot error
at 30 s and at 60 s, when every follower last entered 0.1 m (settling), max |v_cmd|,
max |omega_cmd|, and the graph's depth (hops from the farthest follower to a linked
one). Writes bench/results_graphs.json and prints the table.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np
import yaml

from formation_control.core import engine, generators
from formation_control.core.leader import slot_positions
from formation_control.core.params import scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
PAPER_LEADER = yaml.safe_load((ROOT / 'config' / 'paper.yaml').read_text())['leader']
#: (N, leader links): one link each, and for N = 30 also one in ten (3).
SIZES = ((3, 1), (10, 1), (30, 1), (30, 3))
LEADERS = ('generator sinusoid', 'paper sinusoid')


def scenario(kind: str, n: int, links: int, leader: str, duration: float) -> dict:
    return generators.scenario_dict(
        n, kind, 'wedge', leader_links=links, seed=1, heading=0.0, trajectory='sinusoid',
        duration=duration, leader=copy.deepcopy(PAPER_LEADER) if leader == 'paper sinusoid'
        else None)


def depth(adjacency: np.ndarray, leader_links: np.ndarray) -> int:
    """Largest number of hops from a follower to the nearest follower that hears the leader."""
    hops = np.where(leader_links > 0, 0, -1)
    frontier = list(np.flatnonzero(leader_links > 0))
    while frontier:
        nxt = []
        for i in frontier:
            for j in np.flatnonzero(adjacency[i] > 0):
                if hops[j] < 0:
                    hops[j] = hops[i] + 1
                    nxt.append(j)
        frontier = nxt
    return int(hops.max())


def measure(data: dict) -> dict:
    scn = scenario_from_dict(data)
    started = time.perf_counter()
    run = engine.run(scn)
    wall = time.perf_counter() - started
    offsets = np.array([f.offset for f in scn.followers], float)
    slots = slot_positions(run.leader, offsets, scn.leader_frame)
    err = np.linalg.norm(run.truth[..., :2] - slots, axis=-1).max(axis=1)
    outside = np.flatnonzero(err >= 0.1)
    settled = None if outside.size and outside[-1] == run.steps - 1 else \
        float(run.t[outside[-1] + 1]) if outside.size else 0.0
    at30 = int(round(30.0 / scn.scenario.control_period))
    return {'followers': len(scn.followers), 'depth': depth(scn.adjacency, scn.leader_links),
            'final_30s_m': float(err[at30]),
            'final_60s_m': float(err[-1]), 'settling_s': settled,
            'max_abs_v_cmd': float(np.abs(run.cmd[..., 0]).max()),
            'max_abs_omega_cmd': float(np.abs(run.cmd[..., 1]).max()),
            'omega_max': scn.gains.kinematic.omega_max, 'wall_s': wall}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results_graphs.json'))
    parser.add_argument('--duration', type=float, default=60.0)
    args = parser.parse_args()
    results: dict = {'duration_s': args.duration, 'runs': []}
    for leader in LEADERS:
        for kind in generators.GRAPHS:
            for n, links in SIZES:
                r = measure(scenario(kind, n, links, leader, args.duration))
                r.update(graph=kind, leader=leader, leader_links=links)
                results['runs'].append(r)
                print(f"{leader:18s} {kind:9s} N={n:2d} K={links} final30 "
                      f"{r['final_30s_m']:.3f} final60 {r['final_60s_m']:.3f} "
                      f"settle {r['settling_s']} |v| {r['max_abs_v_cmd']:.2f} "
                      f"|w| {r['max_abs_omega_cmd']:.2f}", flush=True)
    Path(args.out).write_text(json.dumps(results, indent=2) + '\n')
    for leader in LEADERS:
        print(f'\n{leader}: worst slot error at 30 s / 60 s [m], settling [s], '
              'max |v_cmd| [m/s], max |omega_cmd| [rad/s], depth [hops]')
        print('| graph | ' + ' | '.join(f'N = {n}, K = {k}' for n, k in SIZES) + ' |')
        print('|---|' + '---|' * len(SIZES))
        for kind in generators.GRAPHS:
            cells = []
            for n, links in SIZES:
                r = next(x for x in results['runs']
                         if x['graph'] == kind and x['followers'] == n and x['leader'] == leader
                         and x['leader_links'] == links)
                settle = '-' if r['settling_s'] is None else f"{r['settling_s']:.1f}"
                cells.append(f"{r['final_30s_m']:.3f} / {r['final_60s_m']:.3f}, {settle}, "
                             f"{r['max_abs_v_cmd']:.2f}, {r['max_abs_omega_cmd']:.2f}, "
                             f"{r['depth']}")
            print(f'| {kind} | ' + ' | '.join(cells) + ' |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
