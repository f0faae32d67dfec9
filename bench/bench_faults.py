"""Formation error against network faults, measured over DDS (a script, not a test).

For every pair (drop probability, delay) of a grid, runs the paper scenario as ROS 2
processes in lockstep (``formation-control run --faults FILE --record DIR``) with that
drop and delay on every follower-to-follower link (the leader link untouched), and reads
the metrics of the recorded bag. The fault model is the nodes' own
(:mod:`formation_control.core.faults`, applied on the receiving side of each follower's
estimate subscriptions), so what is measured is what a DDS run does; lockstep makes each
run deterministic (one seed per run, the same for every cell).

Writes docs/network-faults.md (the tables) and bench/faults_results.json, and prints the
tables. About 5 s of wall time per cell on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config' / 'paper.yaml'
DROPS = (0.0, 0.1, 0.3, 0.5)
DELAYS = (0, 2, 5, 10)


def run_cell(drop: float, delay: int, duration: float, seed: int, work: Path,
             domain_id: int, attempt: int = 1) -> dict:
    """Run one (drop, delay) cell over DDS; return its metrics."""
    name = f'drop{drop:g}_delay{delay}' + (f'_{attempt}' if attempt > 1 else '')
    faults = work / f'{name}.yaml'
    faults.write_text(yaml.safe_dump({'seed': seed,
                                      'default': {'drop': drop, 'delay_steps': delay}}))
    record = work / name
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_LOG_DIR', str(work / 'ros_log'))
    started = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, '-m', 'formation_control.tools.run.orchestrator', '--config', str(PAPER),
         '--duration', str(duration), '--record', str(record), '--no-figures',
         '--faults', str(faults), '--domain-id', str(domain_id)],
        env=env, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise RuntimeError(f'{name}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}')
    metrics = json.loads((record / 'metrics.json').read_text())
    robots = [v for k, v in metrics.items() if k.startswith('robot_')]
    return {
        'drop': drop, 'delay_steps': delay,
        'rms_last5s_m': max(r['rms_position_error_last5s_m'] for r in robots),
        'final_m': max(r['final_position_error_m'] for r in robots),
        'consensus_after5s_m': max(r['max_consensus_error_after5s'] for r in robots),
        'settling_s': max((r['settling_time_s'] for r in robots), key=lambda s: s or 1e9),
        'wall_s': wall,
    }


def table(cells: list[dict], key: str, fmt: str) -> str:
    """Return a markdown table of ``key``: one row per drop, one column per delay."""
    head = '| drop \\ delay | ' + ' | '.join(f'{d} steps' for d in DELAYS) + ' |'
    rule = '|---|' + '---:|' * len(DELAYS)
    rows = [head, rule]
    for drop in DROPS:
        values = [next(c[key] for c in cells if c['drop'] == drop and c['delay_steps'] == d)
                  for d in DELAYS]
        rows.append(f'| {drop:g} | ' + ' | '.join(
            '-' if v is None else format(v, fmt) for v in values) + ' |')
    return '\n'.join(rows)


def main() -> int:
    """Run the grid; write docs/network-faults.md and bench/faults_results.json."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=15.0, help='sim seconds per run')
    parser.add_argument('--seed', type=int, default=1, help='seed of the fault model')
    parser.add_argument('--domain-id', type=int, default=1 + os.getpid() % 101)
    parser.add_argument('--doc', type=Path, default=ROOT / 'docs' / 'network-faults.md')
    parser.add_argument('--json', type=Path, default=ROOT / 'bench' / 'faults_results.json')
    args = parser.parse_args()
    cells = []
    with tempfile.TemporaryDirectory(prefix='bench_faults_') as tmp:
        for drop in DROPS:
            for delay in DELAYS:
                try:
                    cell = run_cell(drop, delay, args.duration, args.seed, Path(tmp),
                                    args.domain_id)
                except RuntimeError as exc:    # a process that did not end cleanly: once more
                    print(f'warning: {exc}\nrunning the cell again', file=sys.stderr)
                    cell = run_cell(drop, delay, args.duration, args.seed, Path(tmp),
                                    args.domain_id, attempt=2)
                cells.append(cell)
                print(f'drop {drop:<4g} delay {delay:>2} steps: rms(last 5 s) '
                      f'{cell["rms_last5s_m"]:.4f} m, final {cell["final_m"]:.4f} m '
                      f'({cell["wall_s"]:.1f} s wall)', flush=True)
    rms = table(cells, 'rms_last5s_m', '.4f')
    final = table(cells, 'final_m', '.4f')
    consensus = table(cells, 'consensus_after5s_m', '.3f')
    settle = table(cells, 'settling_s', '.2f')
    period_ms = yaml.safe_load(PAPER.read_text())['scenario']['control_period'] * 1e3

    def cell(drop: float, delay: int) -> dict:
        return next(c for c in cells if c['drop'] == drop and c['delay_steps'] == delay)

    base, worst_drop = cell(0.0, 0)['rms_last5s_m'], cell(DROPS[-1], 0)['rms_last5s_m']
    worst_delay = cell(0.0, DELAYS[-1])['rms_last5s_m']
    reading = (
        f'Reading: drops alone cost little (RMS {base:.3f} m without faults, '
        f'{worst_drop:.3f} m with half the estimates lost), because a lost estimate is '
        f'replaced by the previous one carried forward by its age. Delay costs more: '
        f'{worst_delay:.3f} m at {DELAYS[-1]} steps ({DELAYS[-1] * period_ms:g} ms). '
        'What grows is the leader-estimate (consensus) error: the neighbours\' velocity '
        'and heading estimates are that much older, and carrying the position forward does '
        'not correct them. '
        + ('The error stays bounded: every cell ends within '
           f'{max(c["final_m"] for c in cells):.2f} m of its slot.'
           if max(c['final_m'] for c in cells) < 1.0 else
           'Some cells end more than 1 m from their slots: see the final-error table.'))
    doc = f'''# Formation error under network faults

Measured by `bench/bench_faults.py` (a script, not a test): the paper scenario
(`config/paper.yaml`, 3 followers, all-to-all graph, follower 1 linked to the leader) run
over DDS as separate processes in lockstep for {args.duration:g} s of sim time, with
`formation-control run --faults FILE`, where FILE puts the same drop probability and delay
on every follower-to-follower link (each direction; the leader link is untouched):

```yaml
seed: {args.seed}
default: {{drop: P, delay_steps: D}}
```

A step is {period_ms:g} ms, so 10 steps are 0.1 s. Semantics
(`formation_control/core/faults.py`, `core/inbox.py`): the estimate a neighbour published
at step m is usable from step m + 1 + delay unless it is dropped; at each step a follower
uses, of each neighbour, the newest usable estimate (carried forward by its age with the
leader model it holds), or leaves the neighbour out of that step's consensus if there is
none younger than `stale_after` (0.5 s). Nothing is ever waited for in vain: the fault
model tells a lockstep follower which message a step will use.

Errors are the distance of a follower to its slot (leader position - offset), the worst
follower of the three. Without faults the DDS run equals the in-process engine.

## RMS formation error over the last 5 s [m]

{rms}

## Final formation error [m]

{final}

## Largest leader-estimate (consensus) error after 5 s [m]

{consensus}

## Settling time [s] (position error below 0.1 m for good; slowest follower)

{settle}

("-": not below 0.1 m for good within the run.)

{reading}

Machine: {platform.platform()}, Python {platform.python_version()},
{os.cpu_count()} CPUs; {sum(c["wall_s"] for c in cells):.0f} s of wall time in all.
Reproduce with `.venv/bin/python bench/bench_faults.py` (`--duration`, `--seed`).
'''
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(doc)
    args.json.write_text(json.dumps({'duration_s': args.duration, 'seed': args.seed,
                                     'cells': cells}, indent=2) + '\n')
    print(f'\n{rms}\n\nwrote {args.doc} and {args.json}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
