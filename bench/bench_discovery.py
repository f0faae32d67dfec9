"""Benchmark of discovery: simple (multicast) against ``run --discovery-server`` (a script).

For teams of N = 3, 10, 30 followers (the paper scenario, then ``team_scenario``), a short
lockstep run (0.1 s of sim time) is started ``--repeat`` times with each discovery; the
plant's "graph complete after X s" (start of the plant to every endpoint of the run on
its graph and matched, i.e. start to the first step) and the whole command's wall time are
reported, median and max. Writes bench/results_discovery.json and prints a table. Every run
is local to this host and picks a free domain.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from formation_control.core.params import load_scenario, validate
from formation_control.core.scenarios import team_scenario

ROOT = Path(__file__).resolve().parent.parent
GRAPH_COMPLETE = re.compile(r'graph complete after ([0-9.]+) s')


def one_run(config: Path, log_dir: Path, extra: list[str]) -> tuple[float, float]:
    """Return (plant's start-to-first-step seconds, whole command's wall seconds)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(log_dir / 'ros'))
    cmd = [sys.executable, '-m', 'formation_control', 'run', '--config', str(config),
           '--duration', '0.1', '--log-dir', str(log_dir), *extra]
    started = time.monotonic()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    wall = time.monotonic() - started
    if done.returncode != 0:
        raise RuntimeError(f'run failed ({done.returncode}):\n{done.stderr[-2000:]}')
    found = GRAPH_COMPLETE.search((log_dir / 'plant.err').read_text())
    if found is None:
        raise RuntimeError(f'no "graph complete" line in {log_dir / "plant.err"}')
    return float(found.group(1)), wall


def main() -> int:
    """Run the benchmark; write the JSON file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sizes', default='3,10,30', help='team sizes (default: %(default)s)')
    parser.add_argument('--repeat', type=int, default=3, help='runs per cell')
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results_discovery.json'))
    args = parser.parse_args()
    paper = load_scenario(ROOT / 'config' / 'paper.yaml')
    results: dict = {'machine': os.uname().nodename, 'cpus': os.cpu_count(), 'cells': []}
    print(f'{"N":>4} {"discovery":>10} {"first step [s] median / max":>28} '
          f'{"command [s] median":>19}')
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        for n in (int(v) for v in args.sizes.split(',')):
            scn = paper if n == 3 else validate(team_scenario(paper, n, seed=n))
            config = tmp_path / f'team_{n}.yaml'
            config.write_text(yaml.safe_dump(scn.to_dict(), sort_keys=False))
            for name, extra in (('simple', []), ('server', ['--discovery-server'])):
                firsts, walls = [], []
                for r in range(args.repeat):
                    first, wall = one_run(config, tmp_path / f'{name}_{n}_{r}', extra)
                    firsts.append(first)
                    walls.append(wall)
                cell = {'followers': n, 'discovery': name, 'first_step_s': firsts,
                        'command_s': walls, 'first_step_median_s': statistics.median(firsts),
                        'command_median_s': statistics.median(walls)}
                results['cells'].append(cell)
                print(f'{n:>4} {name:>10} {cell["first_step_median_s"]:>14.2f} / '
                      f'{max(firsts):<11.2f} {cell["command_median_s"]:>19.2f}', flush=True)
    Path(args.out).write_text(json.dumps(results, indent=2) + '\n')
    print(f'written {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
