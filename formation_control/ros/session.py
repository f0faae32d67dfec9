"""The rclpy session of the ROS tool commands (record, replay, graph): options, environment.

Each command is one rclpy node in its own context. Like ``formation-control run``, it
discovers only this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless ``--network``
is given, uses the environment's ``ROS_DOMAIN_ID`` unless ``--domain-id`` is, and gets the
project's Fast DDS profile (config/fastdds_localhost.xml: timing, data on 127.0.0.1) unless
``FASTRTPS_DEFAULT_PROFILES_FILE`` is already set. Arguments after ``--ros-args`` go to
rclpy unchanged (``-r __node:=NAME``, ``-p use_sim_time:=true``, ...).

rclpy is imported only inside :func:`ros_session`, so building the command line stays cheap.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator, Sequence
from typing import Any

from formation_control.core import config
from formation_control.ros.names import MAX_DOMAIN_ID
from formation_control.ros.share import FASTDDS_PROFILE, config_file


def add_ros_arguments(parser: argparse.ArgumentParser, node_name: str) -> None:
    """Add ``--domain-id``, ``--network`` and ``--node-name`` to a command's parser."""
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID to join (default: $ROS_DOMAIN_ID, else 0)')
    parser.add_argument('--network', action='store_true',
                        help='let DDS discovery leave this host (default: localhost only)')
    parser.add_argument('--node-name', default=node_name,
                        help='name of this tool\'s ROS node (default: %(default)s)')
    parser.epilog = ('ROS arguments may follow --ros-args at the end, e.g. --ros-args '
                     '-r __node:=NAME -p use_sim_time:=true')


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split a command line at ``--ros-args``: (our arguments, the ROS arguments)."""
    argv = list(argv)
    if '--ros-args' not in argv:
        return argv, []
    at = argv.index('--ros-args')
    return argv[:at], argv[at:]


def check_domain_id(domain_id: int | None) -> None:
    """Refuse a domain id outside ``0..MAX_DOMAIN_ID`` (ConfigError)."""
    if domain_id is not None:
        config.integer(domain_id, '--domain-id', 0, MAX_DOMAIN_ID)


def prepare_environment(network: bool) -> None:
    """Set this process's discovery range and Fast DDS profile, as ``run`` does for its nodes."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET' if network else 'LOCALHOST'
    profile = config_file(FASTDDS_PROFILE)
    if not network and profile is not None and 'FASTRTPS_DEFAULT_PROFILES_FILE' not in os.environ:
        os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)


def effective_domain_id(domain_id: int | None) -> int:
    """Return the domain the node joins: ``--domain-id``, else ``$ROS_DOMAIN_ID``, else 0."""
    if domain_id is not None:
        return domain_id
    try:
        return int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    except ValueError:
        return 0


@contextlib.contextmanager
def ros_session(args: argparse.Namespace) -> Iterator[tuple[Any, Any]]:
    """Initialise rclpy for one tool node; yield ``(context, stop_request)``; shut down.

    ``args`` carries ``domain_id``, ``network`` and ``ros_args`` (may be empty). SIGINT and
    SIGTERM set the yielded :class:`~formation_control.ros.runtime.StopRequest` (a
    second one raises KeyboardInterrupt), so the caller can close what it wrote first.
    """
    check_domain_id(args.domain_id)
    prepare_environment(args.network)
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from formation_control.ros.runtime import StopRequest

    context = Context()
    init_args = ['formation-control', *getattr(args, 'ros_args', [])]
    kwargs: dict[str, Any] = {}
    if args.domain_id is not None:
        kwargs['domain_id'] = args.domain_id
    rclpy.init(args=init_args, context=context, signal_handler_options=SignalHandlerOptions.NO,
               **kwargs)
    stop = StopRequest().install()
    try:
        yield context, stop
    finally:
        rclpy.try_shutdown(context=context)
