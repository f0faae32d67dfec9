"""The ``formation-control`` command: simulate, compare, report, run, demo and ROS tools.

``simulate``, ``compare`` and ``report`` need no ROS: they run the in-process engine and
read or write bags with the ``rosbags`` library (:mod:`formation_control.tools.study`);
``scenario new`` writes a scenario for a generated team (:mod:`formation_control.tools.scenario`);
``params`` writes a ROS params file (it needs no running system). ``run`` and ``demo``
start the ROS 2 nodes as separate processes over DDS (:mod:`formation_control.tools.run`);
``record``, ``replay`` and ``graph`` are one ROS 2 node each on a live system (rclpy is
imported only when one of these runs). These three also take ROS arguments after
``--ros-args``. This module only builds the parser and dispatches.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import Any

from formation_control.core.config import ConfigError
from formation_control.ros.names import EXIT_CONFIG, EXIT_FAILED, EXIT_INTERRUPTED, STORAGES
from formation_control.ros.session import split_ros_args
from formation_control.ros.share import default_config
from formation_control.tools import scenario, study

#: Subcommands that accept ROS arguments after ``--ros-args``.
ROS_ARGS_COMMANDS = ('record', 'replay', 'graph')


def cmd_run(args: argparse.Namespace) -> int:
    """Run the scenario as ROS 2 nodes over DDS (see tools.run.orchestrator)."""
    from formation_control.tools.run import orchestrator
    return orchestrator.run_command(args)


def cmd_demo(args: argparse.Namespace) -> int:
    """Run the main job: the paper scenario over DDS (recorded) and the comparison."""
    from pathlib import Path

    from formation_control.tools.run import orchestrator
    from formation_control.tools.run.options import RunOptions

    out = Path(args.out)
    try:
        options = RunOptions.from_args(args).replace(record=out / 'dds')
    except ConfigError as exc:
        orchestrator.log(f'bad configuration: {exc}', sys.stderr)
        return EXIT_CONFIG
    status = orchestrator.run(options)
    if status != 0:
        return status
    compare_args = argparse.Namespace(config=str(options.config), out=str(out / 'compare'),
                                      duration=args.duration, storage=args.storage,
                                      noise_std=0.05)
    return study.compare(compare_args)


def cmd_record(args: argparse.Namespace) -> int:
    """Record a live ROS 2 system to a bag (see tools.record)."""
    from formation_control.tools import record
    return record.record(args)


def cmd_replay(args: argparse.Namespace) -> int:
    """Republish a bag's messages with their timing (see tools.replay)."""
    from formation_control.tools import replay
    return replay.replay(args)


def cmd_graph(args: argparse.Namespace) -> int:
    """Compare the live ROS graph with the configured topology (see tools.graph)."""
    from formation_control.tools import graph
    return graph.check(args)


def cmd_bag_reindex(args: argparse.Namespace) -> int:
    """Rebuild a bag's index and metadata from its data files (see bag.reindex)."""
    from formation_control.bag import reindex
    return reindex.command(args)


def cmd_params(args: argparse.Namespace) -> int:
    """Write the ROS 2 params file of a scenario (see tools.params_file)."""
    from formation_control.tools import params_file
    return params_file.write(args)


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of every subcommand."""
    parser = argparse.ArgumentParser(prog='formation-control', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument('--config', default=str(default_config()),
                       help='scenario YAML (default: the paper scenario)')
        p.add_argument('--out', required=True, help='output directory')
        p.add_argument('--duration', type=float, default=None,
                       help='simulated seconds (default: the scenario\'s)')
        p.add_argument('--storage', choices=STORAGES, default=STORAGES[0],
                       help='bag storage format')

    p = sub.add_parser('simulate', help='run a scenario in-process; bag, metrics, figures')
    common(p)
    p.set_defaults(func=study.simulate)

    p = sub.add_parser('compare', help='run the paper\'s comparisons; table and figures 2-6')
    common(p)
    p.add_argument('--noise-std', type=float, default=0.05,
                   help='std of the Gaussian noise on communicated estimates')
    p.set_defaults(func=study.compare)

    p = sub.add_parser('scenario', help='scenario files: new (a generated team)')
    scenario_sub = p.add_subparsers(dest='scenario_command', required=True)
    p = scenario_sub.add_parser('new', help='write a valid scenario for a generated team')
    scenario.add_arguments(p)
    p.set_defaults(func=scenario.new)

    p = sub.add_parser('report', help='metrics and figures from a bag')
    p.add_argument('bag', help='bag directory')
    p.add_argument('--out', required=True, help='output directory')
    p.set_defaults(func=study.report)

    p = sub.add_parser('bag', help='bags: reindex (readable again after a crash)')
    bag_sub = p.add_subparsers(dest='bag_command', required=True)
    p = bag_sub.add_parser('reindex', help='rebuild a bag\'s index and metadata.yaml from its '
                           'data files (the original is kept as BAG.orig)')
    p.add_argument('bag', help='bag directory')
    p.set_defaults(func=cmd_bag_reindex)

    _add_ros_commands(sub)
    return parser


def _add_ros_commands(sub: Any) -> None:
    from formation_control.tools import graph, params_file, record, replay
    from formation_control.tools.run import options

    p = sub.add_parser('run', help='run the scenario as ROS 2 nodes over DDS')
    options.add_arguments(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser('demo', help='main job: paper scenario over DDS + comparison')
    options.add_arguments(p)
    p.add_argument('--out', default='out/demo', help='output directory')
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser('record', help='record a live ROS 2 system to a rosbag2 bag (raw)')
    record.add_arguments(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser('replay', help='republish a bag\'s messages with their original timing')
    replay.add_arguments(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser('graph', help='check the live ROS graph against the configured topology')
    graph.add_arguments(p, str(default_config()))
    p.set_defaults(func=cmd_graph)

    p = sub.add_parser('params', help='write the ROS 2 params file of a scenario')
    params_file.add_arguments(p, str(default_config()))
    p.set_defaults(func=cmd_params)


def _one_line_warning(message: Warning | str, category: type[Warning], filename: str,
                      lineno: int, line: str | None = None) -> str:
    """Format a warning as one line, without the source line (the user reads it)."""
    return f'formation-control: warning: {message}\n'


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``formation-control`` console script."""
    parser = build_parser()
    argv, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if ros_args and args.command not in ROS_ARGS_COMMANDS:
        parser.error(f'--ros-args is only accepted by {", ".join(ROS_ARGS_COMMANDS)}')
    args.ros_args = ros_args
    warnings.formatwarning = _one_line_warning
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        what = 'bad bag' if type(exc).__name__ == 'BagError' else 'config error'
        print(f'formation-control: {what}: {exc}', file=sys.stderr)
        return EXIT_CONFIG
    except OSError as exc:      # a full disk, a file-size limit, an unwritable --out
        print(f'formation-control: error: {exc}', file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print('formation-control: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == '__main__':
    raise SystemExit(main())
