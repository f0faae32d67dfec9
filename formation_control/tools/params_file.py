"""``formation-control params``: the ROS 2 params file of a scenario.

Writes the parameters every node gets from ``formation-control run``, by fully qualified
node name (``/plant``, ``/leader``, ``/robot_<id>/follower``, and ``/markers``), each with
``ros__parameters``, so that ``ros2 run ... --ros-args --params-file FILE`` and a user's
own launch file start the nodes with the same values as the orchestrator. The values come
from :func:`formation_control.tools.run.options.node_parameters` (the function that
writes the run's ``params.yaml``) with a :class:`~formation_control.tools.run.options.
RunOptions` of ``run``'s defaults but the mode and duration given; the markers section from
:func:`formation_control.nodes.markers_node.parameters_of_markers`. The scenario path in it
is absolute.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import yaml

from formation_control.core.config import ConfigError
from formation_control.ros.names import MARKERS_NODE, MODES
from formation_control.tools.run.options import RunOptions, prepare


def run_parameters(config: str | Path, mode: str = 'lockstep', duration: float | None = None,
                   markers: bool = True, namespace: str = '') -> dict[str, dict[str, Any]]:
    """Return the params-file mapping of a run of ``config`` (validated; ConfigError).

    ``namespace``: the fleet's (sections ``/NS/plant``, ...; see ``run --namespace``).
    """
    options = RunOptions(config=Path(config), mode=mode, duration=duration,
                         namespace=namespace)
    _, params = prepare(options, starting=False)
    if markers:
        from formation_control.nodes.markers_node import parameters_of_markers
        params[f'{options.namespace}/{MARKERS_NODE}'] = {
            'ros__parameters': parameters_of_markers()}
    return params


def params_yaml(config: str | Path, params: dict[str, dict[str, Any]]) -> str:
    """Return the params file text: a comment saying how to use it, then the YAML."""
    followers = [name for name in params if name.endswith('/follower')]
    example = followers[0].removesuffix('/follower') if followers else '/robot_1'
    header = (
        f'# ROS 2 parameters of every formation_control node for {Path(config).resolve()},\n'
        '# as `formation-control run` passes them (written by `formation-control params`).\n'
        '# Use: ros2 run formation_control <node> --ros-args --params-file THIS_FILE\n'
        f'#      (a follower also needs its namespace: -r __ns:={example})\n')
    fleet = next((name.removesuffix('/plant') for name in params if name.endswith('/plant')), '')
    if fleet:
        header += (f'# A fleet under {fleet}: every other node with -r __ns:={fleet}, and every '
                   f'node with -r /clock:={fleet}/clock\n')
    return header + yaml.safe_dump(params, sort_keys=False)


def add_arguments(parser: argparse.ArgumentParser, default_config: str) -> None:
    """Add the options of ``formation-control params`` to ``parser``."""
    parser.add_argument('--config', default=default_config,
                        help='scenario YAML (default: the paper scenario)')
    parser.add_argument('--out', type=Path, default=None,
                        help='file to write (default: print to stdout)')
    parser.add_argument('--mode', choices=MODES, default=MODES[0],
                        help='pacing the nodes are configured for (default: %(default)s)')
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated seconds the plant runs (default: the scenario\'s)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='sections for a fleet under NS (/NS/plant, ...; start each node '
                        'with -r __ns:=/NS, the followers /NS/robot_<id>, and every node with '
                        '-r /clock:=/NS/clock)')


def write(args: argparse.Namespace) -> int:
    """Write (or print) the params file of ``args.config``; return 0."""
    params = run_parameters(args.config, args.mode, args.duration,
                            namespace=getattr(args, 'namespace', ''))
    text = params_yaml(args.config, params)
    if args.out is None:
        sys.stdout.write(text)
        return 0
    if args.out.is_dir():
        raise ConfigError('--out', f'{args.out} is a directory')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f'formation-control params: wrote {args.out} ({len(params)} nodes)')
    return 0
