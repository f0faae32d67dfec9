"""``formation-control record``: record a live ROS 2 system to a rosbag2 bag, raw.

Like ``ros2 bag record``, and for any ROS 2 system, not only this package's: the topics and
their types come from the ROS graph, which is looked at again every
:data:`DISCOVERY_PERIOD_S` while recording, so a topic that appears later is recorded from
then on. Messages are taken as the CDR bytes DDS delivered (``raw=True`` subscriptions) and
written as they are with :meth:`formation_control.bag.BagWriter.write_raw`: nothing is
deserialised. The bag (MCAP by default, or sqlite3) stores every topic's message definition
and, in ``metadata.yaml``, the QoS profiles its publishers offered, so ``ros2 bag``, this
project's ``replay`` and other MCAP readers can use it.

A topic is subscribed once it has a publisher, with the QoS that matches every offer (as
rosbag2 does): reliable only if every publisher is reliable, transient local only if every
publisher is (then the publishers' history is recorded too), a deep keep-last history.
A message type that is not in the ROS 2 Jazzy typestore of ``rosbags`` is looked up as a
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
import os
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import yaml
from rosbags.typesys import get_types_from_msg

from formation_control import bag
from formation_control.core.params import ConfigError
from formation_control.ros_session import add_ros_arguments, effective_domain_id

#: How often the ROS graph is looked at for new topics [s] (rosbag2 polls every 0.1 s too).
DISCOVERY_PERIOD_S = 0.1
#: Keep-last depth of the recorder's subscriptions: nobody waits for a recorder.
SUBSCRIPTION_DEPTH = 2000
#: Wall seconds the recorder keeps taking queued messages after the stop.
DRAIN_TIMEOUT_S = 5.0

DEFAULT_NODE_NAME = 'bag_recorder'
#: Key of the bag's custom metadata naming the tool that recorded it.
CUSTOM_RECORDED_BY = 'formation_control.recorded_by'

_PRIMITIVE_NODETYPE = 1     # rosbags Nodetype.BASE
_NAME_NODETYPE = 2          # rosbags Nodetype.NAME


def _log(message: str, stream: Any = None) -> None:
    print(f'formation-control record: {message}', file=stream or sys.stdout, flush=True)


# -- pure helpers (no rclpy) ----------------------------------------------------------------


def is_hidden_topic(topic: str) -> bool:
    """Whether a topic is hidden by the ROS convention (a name part starting with ``_``)."""
    return any(part.startswith('_') for part in topic.split('/') if part)


def _duration_dict(duration: Any) -> dict[str, int]:
    """``{sec, nsec}`` of an rclpy Duration (infinite: INT64_MAX ns, as rosbag2 writes)."""
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def qos_profile_dict(qos: Any) -> dict[str, Any]:
    """Return one rclpy QoSProfile as a rosbag2 (metadata version 9) profile dict.

    Discovered endpoints do not carry history and depth over DDS: rclpy reports
    ``unknown``/0 for them and rosbag2 stores exactly that, so this does too.
    """
    return {
        'history': qos.history.name.lower(),
        'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': _duration_dict(qos.deadline),
        'lifespan': _duration_dict(qos.lifespan),
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': _duration_dict(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def offered_qos_yaml(profiles: Iterable[Any]) -> str:
    """Return the ``offered_qos_profiles`` YAML of some rclpy QoS profiles ('' for none)."""
    dicts = [qos_profile_dict(q) for q in profiles]
    return yaml.safe_dump(dicts, sort_keys=False) if dicts else ''


def subscription_qos(offered: Sequence[Any], depth: int = SUBSCRIPTION_DEPTH) -> Any:
    """Return the QoS that matches every offered profile and loses the least.

    Reliable if every publisher offers reliable (else best effort), transient local if
    every one offers it (else volatile), keep last ``depth``.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = bool(offered) and all(
        q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def interface_prefixes() -> list[Path]:
    """Install prefixes where message definitions are looked up, in search order."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    unique: list[Path] = []
    for prefix in prefixes:
        if prefix not in unique:
            unique.append(prefix)
    return unique


def _referenced_names(node: Any) -> Iterable[str]:
    """Message type names referenced by one parsed rosbags field type."""
    kind, detail = node
    if int(kind) == _NAME_NODETYPE:
        yield detail
    elif int(kind) != _PRIMITIVE_NODETYPE:         # array / sequence of something
        yield from _referenced_names(detail[0])


def ensure_message_type(msgtype: str, prefixes: Sequence[Path] | None = None) -> None:
    """Make ``msgtype`` (and what it uses) known to :data:`formation_control.bag.TYPESTORE`.

    Types of the ROS 2 Jazzy typestore are known already; any other is read from
    ``PREFIX/share/<pkg>/msg/<Name>.msg``. Raise ValueError naming the type that is missing.
    """
    prefixes = interface_prefixes() if prefixes is None else list(prefixes)
    found: dict[str, Any] = {}
    pending = [bag._normalise_msgtype(msgtype)]
    while pending:
        name = pending.pop()
        if name in bag.TYPESTORE.types or name in found:
            continue
        package, _, short = name.partition('/msg/')
        if not short:
            raise ValueError(f'{name!r} is not a message type (pkg/msg/Name)')
        for prefix in prefixes:
            path = prefix / 'share' / package / 'msg' / f'{short}.msg'
            if path.is_file():
                break
        else:
            raise ValueError(f'no definition of {name} (looked for share/{package}/msg/'
                             f'{short}.msg under {", ".join(map(str, prefixes))})')
        parsed = get_types_from_msg(path.read_text(), name)
        found.update(parsed)
        for _, fields in parsed.values():
            for _, field_type in fields:
                pending.extend(_referenced_names(field_type))
    if found:
        bag.TYPESTORE.register(found)


# -- the node -------------------------------------------------------------------------------


def _recorder_node_class() -> type:
    """Build the recorder node class (rclpy is imported only when recording)."""
    from formation_control.nodes import common

    class TopicRecorder(common.FormationNode):
        """Subscribe to every (or each requested) topic once it has publishers; write raw."""

        drains_input = True

        def __init__(self, writer: bag.BagWriter, topics: Sequence[str] | None,
                     include_hidden: bool, node_name: str, **kwargs: Any) -> None:
            """Record into the open ``writer``: ``topics``, or every topic when None."""
            super().__init__(node_name, **kwargs)
            self.writer = writer
            self.requested = list(topics) if topics else None
            self.include_hidden = include_hidden
            self.counts: dict[str, int] = {}
            self.skipped: dict[str, str] = {}       # topic -> why it is not recorded
            self._clock = self.get_clock()
            self.discover()
            self.steady_timer(DISCOVERY_PERIOD_S, self.discover)

        def _wanted(self, topic: str) -> bool:
            if topic in self.counts or topic in self.skipped:
                return False
            if self.requested is not None:
                return topic in self.requested
            return self.include_hidden or not is_hidden_topic(topic)

        def discover(self) -> None:
            """Subscribe to the wanted topics that have publishers now."""
            for topic, types in self.get_topic_names_and_types():
                if not self._wanted(topic) or not types:
                    continue
                offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
                if not offered:
                    continue           # only subscribers so far: wait for a publisher's QoS
                self._subscribe(topic, types, offered)

        def _subscribe(self, topic: str, types: list[str], offered: list[Any]) -> None:
            msgtype = types[0]
            if len(types) > 1:
                self.get_logger().warn(f'{topic} has several types {types}; recording '
                                       f'{msgtype}')
            try:
                ensure_message_type(msgtype)
                msg_class = common.message_class(msgtype)
                connection = self.writer.add_topic(topic, msgtype, offered_qos_yaml(offered))
            except (ValueError, ImportError, AttributeError) as exc:
                self.skipped[topic] = f'{msgtype}: {exc}'
                self.get_logger().error(f'cannot record {topic}: {self.skipped[topic]}')
                return
            qos = subscription_qos(offered)
            self.counts[topic] = 0
            counts, write, clock = self.counts, self.writer.write_raw, self._clock

            def record(data: bytes) -> None:
                write(connection, clock.now().nanoseconds, data)
                counts[topic] += 1

            # default QoS event handlers kept: an incompatible publisher is worth a warning
            self.create_subscription(msg_class, topic, record, qos, raw=True)
            _log(f'+ {topic} ({msgtype}, {qos.reliability.name.lower()}, '
                 f'{qos.durability.name.lower()})')

        @property
        def pending_count(self) -> int:
            """Messages written so far (moves while queued messages are drained)."""
            return self.writer.message_count

    return TopicRecorder


# -- the command ----------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``formation-control record`` to ``parser``."""
    parser.add_argument('--out', required=True, type=Path,
                        help='directory of the new bag (must not exist)')
    parser.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                        help='record only these topics (default: every topic, as they appear)')
    parser.add_argument('--include-hidden-topics', action='store_true',
                        help='with no --topics: also record hidden topics (a part starting '
                        'with "_")')
    parser.add_argument('--storage', choices=sorted(bag.STORAGES), default='mcap',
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

    from formation_control.nodes import common
    from formation_control.ros_session import make_executor, ros_session

    if args.duration is not None and not args.duration > 0:
        raise ConfigError('--duration', f'must be positive, got {args.duration}')
    if args.out.exists():
        raise ConfigError('--out', f'{args.out} exists already, not overwriting')
    writer = bag.BagWriter(args.out, args.storage)
    node = None
    stopped_by = 'the end of --duration'
    started = time.monotonic()
    with ros_session(args) as (context, stop):
        executor = make_executor(context)
        try:
            try:
                writer.open()
            except OSError as exc:
                raise ConfigError('--out', str(exc)) from None
            writer.set_custom_data(CUSTOM_RECORDED_BY, 'formation-control record')
            overrides = [Parameter('use_sim_time', value=True)] if args.use_sim_time else []
            node = _recorder_node_class()(writer, args.topics, args.include_hidden_topics,
                                          args.node_name, context=context,
                                          parameter_overrides=overrides)
            executor.add_node(node)
            what = ', '.join(args.topics) if args.topics else 'every topic'
            _log(f'recording {what} to {args.out} ({args.storage}), ROS_DOMAIN_ID='
                 f'{effective_domain_id(args.domain_id)}; Ctrl-C to stop')
            deadline = None if args.duration is None else started + args.duration
            while not stop.is_set():
                remaining = 0.1 if deadline is None else deadline - time.monotonic()
                if remaining <= 0:
                    break
                executor.spin_once(timeout_sec=min(0.1, remaining))
            if stop.is_set():
                stopped_by = stop.signal_name or 'a stop request'
            common.wind_down(executor, [node], flush_timeout=0.0,
                             drain_timeout=DRAIN_TIMEOUT_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            stopped_by = 'a second signal'
        finally:
            writer.close()
            if node is not None:
                with contextlib.suppress(Exception):
                    node.destroy_node()
            executor.shutdown(timeout_sec=0)
    _report(args, writer, node, stopped_by, time.monotonic() - started)
    return 0


def _report(args: argparse.Namespace, writer: bag.BagWriter, node: Any, stopped_by: str,
            wall_s: float) -> None:
    """Print how the recording ended and a table of the topics recorded."""
    counts = node.counts if node is not None else {}
    _log(f'stopped by {stopped_by} after {wall_s:.1f} s; bag {args.out} closed: '
         f'{writer.message_count} messages on {len(counts)} topics')
    types = writer.topics
    if counts:
        width = max(len(t) for t in counts)
        for topic in sorted(counts):
            print(f'  {topic:<{width}}  {counts[topic]:>8}  {types.get(topic, "")}')
    if node is not None:
        for topic, why in sorted(node.skipped.items()):
            _log(f'not recorded: {topic}: {why}', sys.stderr)
    if args.topics:
        never = [t for t in args.topics if t not in counts and (
            node is None or t not in node.skipped)]
        if never:
            _log(f'never published while recording: {", ".join(never)}', sys.stderr)
