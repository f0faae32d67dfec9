"""Benchmark of the DDS run (a script, not a test).

In one run, so that the ratios compare on a shared machine:
- lockstep real-time factor of the paper scenario: separate processes and single process,
  with the in-process engine measured right before (the ratio is reported);
- realtime mode at 100 Hz for teams up the ladder 3, 5, 8, 10, 15, 20, 30 (separate processes
  and single process, each until a size misses >= 0.5 % of its deadlines; separate
  processes at least to 20): deadline misses, pose-to-effort
  latency (median, p99) where the plant reports it, and CPU seconds and peak memory per
  follower process (sampled from /proc while the run goes).
Writes bench/results_dds.json and prints a table. Every run is local to this host
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) on its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from formation_control.core import engine
from formation_control.core.params import load_scenario, validate
from formation_control.core.scenarios import team_scenario
from formation_control.ros.names import SUMMARY_PREFIX

ROOT = Path(__file__).resolve().parent.parent
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def children_of(pid: int) -> list[int]:
    """All descendants of a process (from /proc/<pid>/task/*/children)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f'/proc/{p}/task').glob('*'):
            try:
                kids = [int(x) for x in (task / 'children').read_text().split()]
            except OSError:
                continue
            out.extend(kids)
            todo.extend(kids)
    return out


def sample(pid: int) -> tuple[str, float, int] | None:
    """Return (command line, CPU seconds, resident kB) of a process, or None if gone."""
    try:
        cmd = Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode()
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        cpu = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
        rss = 0
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                rss = int(line.split()[1])
        return cmd, cpu, rss
    except (OSError, IndexError, ValueError):
        return None


def run_orchestrator(config: Path, mode: str, domain: int, extra: list[str], log_dir: Path
                     ) -> dict:
    """Run `formation-control run`, sample its followers, return the plant summary + usage."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(log_dir / 'ros'))
    # a free domain, picked and locked by the orchestrator (``domain`` is kept for the log)
    cmd = [sys.executable, '-m', 'formation_control', 'run', '--config', str(config),
           '--mode', mode, '--log-dir', str(log_dir), *extra]
    started = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    usage: dict[int, tuple[str, float, int]] = {}
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            for child in children_of(proc.pid):
                got = sample(child)
                if got is not None and 'formation_control' in got[0]:
                    old = usage.get(child)
                    usage[child] = (got[0], got[1], max(got[2], old[2] if old else 0))
            done.wait(0.2)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    output, _ = proc.communicate()
    command_s = time.monotonic() - started
    done.set()
    watcher.join()
    if proc.returncode != 0:
        raise RuntimeError(f'run failed ({proc.returncode}):\n{output[-2000:]}')
    summary = None
    for path in log_dir.glob('*.out'):
        for line in path.read_text().splitlines():
            if line.startswith(SUMMARY_PREFIX):
                summary = json.loads(line[len(SUMMARY_PREFIX):])
    if summary is None:
        raise RuntimeError(f'no plant summary in {log_dir}')
    summary['command_wall_s'] = command_s
    followers = [u for u in usage.values() if 'follower_node' in u[0]]
    # CPU per control step of each node (followers: the mean of their processes)
    per_step: dict[str, float] = {}
    for role in ('follower_node', 'leader_node', 'plant_node', 'recorder_node',
                 'single-process-worker'):
        found = [u[1] for u in usage.values() if role in u[0]]
        if found:
            name = role.replace('_node', '').replace('single-process-worker', 'system')
            per_step[name] = 1e6 * sum(found) / len(found) / summary['steps']
    summary['cpu_us_per_step'] = per_step
    if followers:
        summary['cpu_s_per_follower'] = sum(u[1] for u in followers) / len(followers)
        summary['peak_rss_mb_per_follower'] = max(u[2] for u in followers) / 1024
    return summary


#: Realtime team sizes tried, smallest first.
LADDER = (3, 5, 8, 10, 15, 20, 30)
#: The deadline-miss share a realtime team may have [%] (issue 13's goal).
MISS_GOAL_PERCENT = 0.5
#: Separate processes are measured up to this size even after a size missed too much.
MUST_MEASURE = 20


def largest_passing(runs: list[dict]) -> int:
    """Largest team size of ``runs`` (ascending) with every size up to it under the goal."""
    largest = 0
    for s in runs:
        if s['deadline_miss_percent'] >= MISS_GOAL_PERCENT:
            break
        largest = s['followers']
    return largest


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='fewer and shorter runs')
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results_dds.json'))
    parser.add_argument('--lockstep-only', action='store_true',
                        help='only the lockstep runs (an A/B comparison of a change)')
    args = parser.parse_args()
    paper_path = ROOT / 'config' / 'paper.yaml'
    paper = load_scenario(paper_path)
    domain = 150 + os.getpid() % 50
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix='fc_bench_dds_') as tmp:
        tmp_path = Path(tmp)
        engine.run(paper, duration=0.1)
        started = time.perf_counter()
        engine.run(paper)
        engine_wall = time.perf_counter() - started
        results['engine'] = {'wall_s': engine_wall,
                             'real_time_factor': paper.scenario.duration / engine_wall}
        for name, extra in (('separate', []), ('separate_recorded', [
                '--record', str(tmp_path / 'recorded'), '--no-figures']),
                ('single_process', ['--single-process'])):
            s = run_orchestrator(paper_path, 'lockstep', domain, extra, tmp_path / name)
            s['engine_over_dds_speed_ratio'] = s['wall_s'] / engine_wall
            results[f'lockstep_{name}'] = s
            domain += 1
        # realtime: team sizes up the ladder; separate processes always up to MUST_MEASURE
        # (the goal's size), then, like the single process, until a size misses too much
        sizes = () if args.lockstep_only else (3, 10) if args.quick else LADDER
        duration = 5.0 if args.quick else 10.0
        for layout, extra in (('separate', []), ('single_process', ['--single-process'])):
            runs: list[dict] = []
            for n in sizes:
                scn = paper if n == 3 else validate(team_scenario(paper, n, seed=n))
                config = tmp_path / f'team_{n}.yaml'
                config.write_text(yaml.safe_dump(scn.to_dict(), sort_keys=False))
                s = run_orchestrator(config, 'realtime', domain,
                                     ['--duration', str(duration), *extra],
                                     tmp_path / f'realtime_{layout}_{n}')
                misses = sum(s['deadline_misses'].values())
                s['followers'] = n
                s['deadline_miss_percent'] = 100.0 * misses / (n * s['steps'])
                runs.append(s)
                domain += 1
                if s['deadline_miss_percent'] >= MISS_GOAL_PERCENT and (
                        layout != 'separate' or n >= MUST_MEASURE):
                    break
            if not runs:
                continue
            key = 'realtime' if layout == 'separate' else f'realtime_{layout}'
            results[key] = runs
            results[f'largest_team_under_{MISS_GOAL_PERCENT}_percent_misses'] = {
                **results.get(f'largest_team_under_{MISS_GOAL_PERCENT}_percent_misses', {}),
                layout: largest_passing(runs)}
    Path(args.out).write_text(json.dumps(results, indent=2) + '\n')

    e = results['engine']
    print(f"in-process engine: paper 30 s in {e['wall_s']:.2f} s, real-time factor "
          f"{e['real_time_factor']:.1f}")
    for name in ('separate', 'separate_recorded', 'single_process'):
        s = results[f'lockstep_{name}']
        cpu = ', '.join(f'{k} {v:.0f}' for k, v in s.get('cpu_us_per_step', {}).items())
        print(f"lockstep {name:>17}: real-time factor {s['real_time_factor']:.2f} "
              f"({s['engine_over_dds_speed_ratio']:.1f}x slower than the engine), whole "
              f"command {s['command_wall_s']:.1f} s; CPU us/step: {cpu}")
    for key in ('realtime', 'realtime_single_process'):
        if key not in results:
            continue
        print(f'\n{key} 100 Hz:   N  misses[%]  latency p50/p99 [ms]  CPU s/follower  RSS MB')
        for s in results[key]:
            lat = s.get('latency_ms') or {}
            lat_text = f"{lat.get('p50', float('nan')):.2f}/{lat.get('p99', float('nan')):.2f}"
            print(f"{'':>17}{s['followers']:>4} {s['deadline_miss_percent']:>9.3f} "
                  f"{lat_text:>21} {s.get('cpu_s_per_follower', float('nan')):>15.2f} "
                  f"{s.get('peak_rss_mb_per_follower', float('nan')):>7.1f}")
    largest = results.get(f'largest_team_under_{MISS_GOAL_PERCENT}_percent_misses', {})
    print(f'\nlargest realtime team under {MISS_GOAL_PERCENT} % misses: '
          + ', '.join(f'{k} {v}' for k, v in largest.items()))
    print(f'\nwrote {args.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
