"""``formation-control record``: record a live ROS 2 system to a rosbag2 bag, raw.

Like ``ros2 bag record``, and for any ROS 2 system, not only this package's: the package's
recording component (:class:`~formation_control.ros.recorder.TopicRecorder`, the one the
run's recorder node uses too) finds topics and their types on the ROS graph, keeps
looking, subscribes each raw once it has a publisher with the QoS that matches every offer,
and writes the CDR bytes as they are. The bag (MCAP by default, or sqlite3) stores every
topic's message definition and, in ``metadata.yaml``, the QoS profiles its publishers
offered, so ``ros2 bag``, this project's ``replay`` and other MCAP readers can use it. A
message type that is not in the ROS 2 Jazzy typestore of ``rosbags`` is looked up as a
``.msg`` file under ``share/<package>/msg`` of every prefix on ``AMENT_PREFIX_PATH`` (and
this Python's prefix); a topic whose type cannot be found there, or cannot be imported in
Python, is reported and left out.

Bag timestamps are the recording node's ROS time when a message arrived: the wall clock, or
sim time with ``--use-sim-time`` (as ``ros2 bag record --use-sim-time``). The bag is closed,
readable, after ``--duration`` wall seconds, Ctrl-C or SIGTERM, once what is still queued
has been written.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path
from typing import Any

from formation_control.bag import BagWriter
from formation_control.bag.writer import BagWriteError
from formation_control.core import config
from formation_control.core.config import ConfigError
from formation_control.ros.names import EXIT_FAILED, STORAGES
from formation_control.ros.session import add_ros_arguments, effective_domain_id

#: Wall seconds the recorder keeps taking queued messages after the stop.
DRAIN_TIMEOUT_S = 5.0

DEFAULT_NODE_NAME = 'bag_recorder'
#: Key of the bag's custom metadata naming the tool that recorded it.
CUSTOM_RECORDED_BY = 'formation_control.recorded_by'


def _log(message: str, stream: Any = None) -> None:
    print(f'formation-control record: {message}', file=stream or sys.stdout, flush=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``formation-control record`` to ``parser``."""
    parser.add_argument('--out', required=True, type=Path,
                        help='directory of the new bag (must not exist)')
    parser.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                        help='record only these topics (default: every topic, as they appear)')
    parser.add_argument('--include-hidden-topics', action='store_true',
                        help='with no --topics: also record hidden topics (a part starting '
                        'with "_")')
    parser.add_argument('--storage', choices=STORAGES, default=STORAGES[0],
                        help='bag storage (default: %(default)s)')
    parser.add_argument('--duration', type=float, default=None,
                        help='stop after this many wall seconds (default: until Ctrl-C or '
                        'SIGTERM)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='bag timestamps in sim time (/clock) instead of the wall clock')
    add_ros_arguments(parser, DEFAULT_NODE_NAME)


def record(args: argparse.Namespace) -> int:
    """Record as ``args`` say; return the exit status (0, or 2 for a bad option)."""
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter

    from formation_control.ros import runtime
    from formation_control.ros.node import FormationNode
    from formation_control.ros.recorder import TopicRecorder
    from formation_control.ros.session import ros_session

    class RecordNode(FormationNode):
        """The command's node: it drains what is queued before the bag is closed."""

        drains_input = True

        @property
        def pending_count(self) -> int:
            return writer.message_count

    if args.duration is not None:
        config.positive(args.duration, '--duration')
    if args.out.exists():
        raise ConfigError('--out', f'{args.out} exists already, not overwriting')
    writer = BagWriter(args.out, args.storage)
    node = None
    recorder = None
    stopped_by = 'the end of --duration'
    started = time.monotonic()
    with ros_session(args) as (context, stop):
        executor = runtime.make_executor(context=context)
        try:
            try:
                writer.open()
            except OSError as exc:
                raise ConfigError('--out', str(exc)) from None
            writer.set_custom_data(CUSTOM_RECORDED_BY, 'formation-control record')
            overrides = [Parameter('use_sim_time', value=True)] if args.use_sim_time else []
            node = RecordNode(args.node_name, context=context, parameter_overrides=overrides)
            recorder = TopicRecorder(node, writer, args.topics, args.include_hidden_topics,
                                     on_subscribe=_log)
            executor.add_node(node)
            what = ', '.join(args.topics) if args.topics else 'every topic'
            _log(f'recording {what} to {args.out} ({args.storage}), ROS_DOMAIN_ID='
                 f'{effective_domain_id(args.domain_id)}; Ctrl-C to stop')
            deadline = None if args.duration is None else started + args.duration
            while not stop.is_set():
                remaining = 0.1 if deadline is None else deadline - time.monotonic()
                if remaining <= 0 or recorder.failure is not None:     # a full disk
                    break
                executor.spin_once(timeout_sec=min(0.1, remaining))
            if stop.is_set():
                stopped_by = stop.signal_name or 'a stop request'
            runtime.wind_down(executor, [node], flush_timeout=0.0,
                              drain_timeout=DRAIN_TIMEOUT_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            stopped_by = 'a second signal'
        finally:
            with contextlib.suppress(BagWriteError):    # reported below, one line
                writer.close()
            if node is not None:
                with contextlib.suppress(Exception):
                    node.destroy_node()
            executor.shutdown(timeout_sec=0)
    if writer.failure is not None:
        stopped_by = 'a write error'
    _report(args, writer, recorder, stopped_by, time.monotonic() - started)
    if writer.failure is not None:
        _log(f'recording stopped: {writer.failure}', sys.stderr)
        return EXIT_FAILED
    return 0


def _report(args: argparse.Namespace, writer: BagWriter, recorder: Any, stopped_by: str,
            wall_s: float) -> None:
    """Print how the recording ended and a table of the topics recorded."""
    counts = recorder.counts if recorder is not None else {}
    _log(f'stopped by {stopped_by} after {wall_s:.1f} s; bag {args.out} closed: '
         f'{writer.message_count} messages on {len(counts)} topics')
    types = writer.topics
    if counts:
        width = max(len(t) for t in counts)
        for topic in sorted(counts):
            print(f'  {topic:<{width}}  {counts[topic]:>8}  {types.get(topic, "")}')
    if recorder is not None:
        for topic, why in sorted(recorder.skipped.items()):
            _log(f'not recorded: {topic}: {why}', sys.stderr)
    if args.topics:
        never = [t for t in args.topics if t not in counts and (
            recorder is None or t not in recorder.skipped)]
        if never:
            _log(f'never published while recording: {", ".join(never)}', sys.stderr)
