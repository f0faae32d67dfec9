"""The ``formation-control`` command: simulate, compare, report, run, demo and ROS tools.

``simulate``, ``compare`` and ``report`` need no ROS: they run the in-process engine and
read or write bags with the ``rosbags`` library; ``params`` writes a ROS params file (it
needs no running system).
``run`` and ``demo`` start the ROS 2 nodes as separate processes over DDS; ``record``,
``replay`` and ``graph`` are one ROS 2 node each on a live system (rclpy is imported only
when one of these runs). These three also take ROS arguments after ``--ros-args``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

from formation_control.core.params import ConfigError, Scenario, load_scenario
from formation_control.core.recording import RunArrays
from formation_control.ros_session import split_ros_args

#: The paper's comparisons (section 4): variant name -> changes to the scenario's variant.
VARIANTS: dict[str, dict] = {
    'proposed': {},
    'cde': {'estimator': 'cde'},
    'backstepping': {'controller': 'backstepping'},
    'smc': {'controller': 'smc'},
    'no_observer': {'observer': 'none'},
    'comm_noise': {'comm_noise_std': None},   # filled in from --noise-std
}

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'


def default_config() -> Path:
    """Return the paper scenario: from the source tree or the installed share directory."""
    if DEFAULT_CONFIG.exists():
        return DEFAULT_CONFIG
    share = Path(sys.prefix) / 'share' / 'formation_control' / 'config' / 'paper.yaml'
    return share


class ProgressBar:
    """A one-line progress bar on stderr for runs that take more than a moment."""

    def __init__(self, label: str, stream=sys.stderr, width: int = 30) -> None:
        """Prepare a bar titled ``label``; nothing is printed until a second has passed."""
        self.label, self.stream, self.width = label, stream, width
        self.started = time.perf_counter()
        self.last_percent = -1
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        """Update the bar to ``done`` of ``total`` steps."""
        percent = 100 * done // max(total, 1)
        if percent == self.last_percent:
            return
        self.last_percent = percent
        if not self.shown and time.perf_counter() - self.started < 1.0 and done < total:
            return
        self.shown = True
        filled = self.width * percent // 100
        bar = '#' * filled + '.' * (self.width - filled)
        end = '\n' if done >= total else ''
        self.stream.write(f'\r{self.label} [{bar}] {percent:3d}%{end}')
        self.stream.flush()


def _load(path: str | Path, duration: float | None = None) -> Scenario:
    scn = load_scenario(path)
    if duration is not None:
        if duration <= 0:
            raise ConfigError('--duration', f'must be positive, got {duration}')
        scn = scn.replace(scenario=_with(scn.scenario, duration=duration))
    return scn


def _with(obj, **changes):
    import dataclasses
    return dataclasses.replace(obj, **changes)


def simulate_to(scn: Scenario, out: Path, storage: str = 'mcap', label: str = 'simulate',
                quiet: bool = False) -> tuple[RunArrays, dict]:
    """Run the engine, write DIR/bag, DIR/metrics.json and DIR/figures; return run, metrics."""
    from formation_control import analysis, bag
    from formation_control.core import engine

    out.mkdir(parents=True, exist_ok=True)
    run = engine.run(scn, progress=None if quiet else ProgressBar(label))
    bag_path = out / 'bag'
    if bag_path.exists():
        _remove_bag(bag_path)
    bag.write_run(bag_path, run, storage=storage)
    metrics = analysis.metrics(run)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    analysis.figures(run, out / 'figures')
    return run, metrics


def _remove_bag(path: Path) -> None:
    """Remove a previous bag directory written by this tool (never anything else)."""
    import shutil
    if not (path / 'metadata.yaml').exists():
        raise ConfigError(str(path), 'exists and is not a bag; refusing to overwrite it')
    shutil.rmtree(path)


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run one scenario in-process; write bag, metrics, figures; print the summary."""
    from formation_control import analysis

    scn = _load(args.config, args.duration)
    out = Path(args.out)
    _, metrics = simulate_to(scn, out, args.storage)
    print(analysis.summary_text(metrics))
    print(f'wrote {out / "bag"}, {out / "metrics.json"}, {out / "figures"}/')
    return 0


def variant_scenarios(scn: Scenario, noise_std: float) -> dict[str, Scenario]:
    """Return the paper's comparison variants of a scenario."""
    variants = {}
    for name, changes in VARIANTS.items():
        if name == 'comm_noise':
            changes = {'comm_noise_std': noise_std}
        variants[name] = scn.with_variant(**changes) if changes else scn
    return variants


def cmd_compare(args: argparse.Namespace) -> int:
    """Run the paper's variants; write a table and figures 2-6 from the recorded bags."""
    from formation_control import analysis, bag

    if args.noise_std <= 0:
        raise ConfigError('--noise-std', f'must be positive, got {args.noise_std}')
    scn = _load(args.config, args.duration)
    out = Path(args.out)
    runs = {}
    for name, variant in variant_scenarios(scn, args.noise_std).items():
        run, _ = simulate_to(variant, out / 'runs' / name, args.storage, label=f'{name:>12}')
        recorded = bag.read_run(out / 'runs' / name / 'bag')
        recorded.wall_s = run.wall_s
        runs[name] = recorded
    markdown, rows = analysis.comparison_table(runs)
    (out / 'comparison.md').write_text(markdown + '\n')
    (out / 'comparison.json').write_text(json.dumps(rows, indent=2) + '\n')
    analysis.comparison_figures(runs, out / 'figures')
    print(markdown)
    print(f'wrote {out / "comparison.md"}, {out / "comparison.json"}, {out / "figures"}/')
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """Turn a bag written by this project into metrics.json and figures."""
    from formation_control import analysis, bag

    path = Path(args.bag)
    if not (path / 'metadata.yaml').exists():
        raise ConfigError(str(path), 'not a rosbag2 bag directory (no metadata.yaml)')
    run = bag.read_run(path)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = analysis.metrics(run)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    analysis.figures(run, out / 'figures')
    print(analysis.summary_text(metrics))
    print(f'wrote {out / "metrics.json"}, {out / "figures"}/')
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """Run the scenario as ROS 2 nodes over DDS (see orchestrator)."""
    from formation_control import orchestrator
    return orchestrator.run(args)


def cmd_demo(args: argparse.Namespace) -> int:
    """Run the main job: the paper scenario over DDS (recorded) and the comparison."""
    from formation_control import orchestrator

    out = Path(args.out)
    run_args = argparse.Namespace(**vars(args))
    run_args.record = str(out / 'dds')
    status = orchestrator.run(run_args)
    if status != 0:
        return status
    compare_args = argparse.Namespace(config=args.config or str(default_config()),
                                      out=str(out / 'compare'),
                                      duration=args.duration, storage=args.storage,
                                      noise_std=0.05)
    return cmd_compare(compare_args)


def cmd_record(args: argparse.Namespace) -> int:
    """Record a live ROS 2 system to a bag (see record)."""
    from formation_control import record
    return record.record(args)


def cmd_replay(args: argparse.Namespace) -> int:
    """Republish a bag's messages with their timing (see replay)."""
    from formation_control import replay
    return replay.replay(args)


def cmd_graph(args: argparse.Namespace) -> int:
    """Compare the live ROS graph with the configured topology (see graph_check)."""
    from formation_control import graph_check
    return graph_check.check(args)


def cmd_params(args: argparse.Namespace) -> int:
    """Write the ROS 2 params file of a scenario (see params_file)."""
    from formation_control import params_file
    return params_file.write(args)


#: Subcommands that accept ROS arguments after ``--ros-args``.
ROS_ARGS_COMMANDS = ('record', 'replay', 'graph')


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of every subcommand."""
    parser = argparse.ArgumentParser(prog='formation-control', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)

    def common(p: argparse.ArgumentParser, out: bool = True) -> None:
        p.add_argument('--config', default=str(default_config()),
                       help='scenario YAML (default: the paper scenario)')
        if out:
            p.add_argument('--out', required=True, help='output directory')
        p.add_argument('--duration', type=float, default=None,
                       help='simulated seconds (default: the scenario\'s)')
        p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                       help='bag storage format')

    p = sub.add_parser('simulate', help='run a scenario in-process; bag, metrics, figures')
    common(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('compare', help='run the paper\'s comparisons; table and figures 2-6')
    common(p)
    p.add_argument('--noise-std', type=float, default=0.05,
                   help='std of the Gaussian noise on communicated estimates')
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser('report', help='metrics and figures from a bag')
    p.add_argument('bag', help='bag directory')
    p.add_argument('--out', required=True, help='output directory')
    p.set_defaults(func=cmd_report)

    _add_ros_commands(sub, common)
    return parser


def _add_ros_commands(sub, common: Callable) -> None:
    try:
        from formation_control import orchestrator
    except ImportError:            # nodes not importable: the in-process commands still work
        return
    p = sub.add_parser('run', help='run the scenario as ROS 2 nodes over DDS')
    orchestrator.add_run_arguments(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser('demo', help='main job: paper scenario over DDS + comparison')
    orchestrator.add_run_arguments(p)
    p.add_argument('--out', default='out/demo', help='output directory')
    p.set_defaults(func=cmd_demo)

    from formation_control import graph_check, params_file, record, replay

    p = sub.add_parser('record', help='record a live ROS 2 system to a rosbag2 bag (raw)')
    record.add_arguments(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser('replay', help='republish a bag\'s messages with their original timing')
    replay.add_arguments(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser('graph', help='check the live ROS graph against the configured topology')
    graph_check.add_arguments(p, str(default_config()))
    p.set_defaults(func=cmd_graph)

    p = sub.add_parser('params', help='write the ROS 2 params file of a scenario')
    params_file.add_arguments(p, str(default_config()))
    p.set_defaults(func=cmd_params)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``formation-control`` console script."""
    parser = build_parser()
    argv, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if ros_args and args.command not in ROS_ARGS_COMMANDS:
        parser.error(f'--ros-args is only accepted by {", ".join(ROS_ARGS_COMMANDS)}')
    args.ros_args = ros_args
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f'formation-control: config error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('formation-control: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    raise SystemExit(main())
