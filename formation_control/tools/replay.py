"""``formation-control replay``: republish a bag's messages with their original timing.

Like ``ros2 bag play``: the CDR bytes of each message go out as they are (rclpy
``Publisher.publish(bytes)``; nothing is deserialised), in the bag's timestamp order, a
message of bag time ``t`` at wall time ``start + (t - t_bag_start) / rate`` on the steady
clock. Each topic gets a publisher of its recorded type with the QoS its recorded
publishers offered (``metadata.yaml``; reliable and transient local if any of them was,
keep last ``max(recorded depth, 100)``: :func:`~formation_control.ros.qos.replay_qos`), so
the subscribers that matched the original
publishers match the replay.

``--clock`` publishes /clock (rosgraph_msgs/Clock, reliable, transient local: it matches
rclpy's sim-time subscription and this package's nodes) with every new bag timestamp of
the whole bag just before the messages of that time, so sim-time nodes follow the bag's
time; a /clock recorded in the bag is then not republished. ``--loop`` starts again at
the end (time jumps back). ``--wait-for-subscribers [TOPIC ...]`` first waits until each
of these topics (default: every replayed one) has a matched subscription and every
subscription the ROS graph shows on it is matched, so that what is listening does not
miss the start (``ros2 topic pub --wait-matching-subscriptions`` does the like).

Ending: at the end of the bag (unless ``--loop``), Ctrl-C or SIGTERM; the reliable
publishers then wait (bounded) until their subscribers acknowledged everything.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader

from formation_control.bag.source import BagError, open_bag
from formation_control.core import config, limits
from formation_control.core.config import ConfigError
from formation_control.ros.codec import encode_clock
from formation_control.ros.names import CLOCK_TOPIC, NS_PER_S
from formation_control.ros.session import add_ros_arguments, effective_domain_id

#: Longest single wait of the playback loop [s] (how fast a stop request is seen).
MAX_WAIT_S = 0.1
#: Wall seconds the reliable publishers wait for acknowledgements at the end.
ACK_TIMEOUT_S = 5.0
#: Default of ``--wait-timeout``.
WAIT_TIMEOUT_S = 30.0

DEFAULT_NODE_NAME = 'bag_player'


def _log(message: str, stream: Any = None) -> None:
    print(f'formation-control replay: {message}', file=stream or sys.stdout, flush=True)


# -- pure helpers (no rclpy) ----------------------------------------------------------------


def playback_offset(t_ns: int, start_ns: int, rate: float) -> float:
    """Wall seconds after the start of a pass at which a message of bag time ``t_ns`` goes out."""
    return max(0, t_ns - start_ns) / NS_PER_S / rate


def select_connections(connections: Sequence[Any], topics: Sequence[str] | None,
                       clock: bool) -> list[Any]:
    """Return the bag connections to republish (ConfigError for a topic not in the bag).

    With ``clock``, a recorded /clock is left out: the generated one replaces it.
    """
    present = sorted({c.topic for c in connections})
    if topics:
        missing = [t for t in topics if t not in present]
        if missing:
            raise ConfigError('--topics', f'not in the bag: {", ".join(missing)}; the bag has '
                              f'{", ".join(present)}')
    chosen = [c for c in connections if not topics or c.topic in topics]
    if clock:
        chosen = [c for c in chosen if c.topic != CLOCK_TOPIC]
    return chosen


# -- the player -----------------------------------------------------------------------------


class Player:
    """Publishers of one bag's topics on an rclpy node, and the playback loop."""

    def __init__(self, node: Any, executor: Any, reader: Reader, connections: Sequence[Any],
                 clock: bool) -> None:
        """Create one publisher per replayed topic (and /clock with ``clock``)."""
        from rosgraph_msgs.msg import Clock

        from formation_control.ros.interfaces import message_class
        from formation_control.ros.qos import replay_qos, stream_qos

        self.node, self.executor, self.reader = node, executor, reader
        self.publishers: dict[int, Any] = {}          # connection id -> publisher
        self.by_topic: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        for conn in connections:
            if conn.topic in self.by_topic:           # one topic in several storages
                self.publishers[conn.id] = self.by_topic[conn.topic]
                continue
            try:
                msg_class = message_class(conn.msgtype)
            except (ImportError, AttributeError) as exc:
                self.skipped[conn.topic] = f'{conn.msgtype} cannot be imported: {exc}'
                continue
            qos = replay_qos(getattr(conn.ext, 'offered_qos_profiles', ()))
            pub = node.create_publisher(msg_class, conn.topic, qos.profile())
            self.publishers[conn.id] = pub
            self.by_topic[conn.topic] = pub
            self.counts[conn.topic] = 0
        self.clock_publisher = None
        if clock:
            self.clock_publisher = node.create_publisher(Clock, CLOCK_TOPIC, stream_qos())
        self.clock_count = 0

    def all_publishers(self) -> list[tuple[str, Any]]:
        """(topic, publisher) of every publisher, /clock included."""
        pubs = list(self.by_topic.items())
        if self.clock_publisher is not None:
            pubs.append((CLOCK_TOPIC, self.clock_publisher))
        return pubs

    def unmatched(self, topics: Sequence[str], at_least: int = 1) -> list[str]:
        """Of ``topics``, those short of ``at_least`` matched subscriptions, or with one unmatched.

        A subscription is unmatched when the ROS graph shows more subscriptions on the
        topic than its publisher has matched (discovery and matching are not one event).
        The graph of a participant that has just joined may not show them all yet:
        ``at_least`` is how many the caller knows there are.
        """
        pubs = dict(self.all_publishers())
        left = []
        for topic in topics:
            matched = pubs[topic].get_subscription_count()
            if matched < max(at_least, 1, self.node.count_subscribers(topic)):
                left.append(topic)
        return left

    def wait_for_subscribers(self, topics: Sequence[str], stop: Any, timeout_s: float,
                             at_least: int = 1) -> list[str]:
        """Spin until :meth:`unmatched` is empty, the timeout or a stop; return what is left."""
        deadline = time.monotonic() + timeout_s
        while not stop.is_set():
            left = self.unmatched(topics, at_least)
            if not left or time.monotonic() >= deadline:
                return left
            self.executor.spin_once(timeout_sec=0.05)
        return []

    def _wait_until(self, due: float, stop: Any) -> bool:
        """Spin until the steady clock reaches ``due``; False if a stop came first."""
        while True:
            if stop.is_set():
                return False
            remaining = due - time.monotonic()
            if remaining <= 0:
                return True
            self.executor.spin_once(timeout_sec=min(remaining, MAX_WAIT_S))

    def play_once(self, rate: float, stop: Any) -> bool:
        """Play the bag once from now; return False if stopped before the end."""
        start_ns = self.reader.start_time
        began = time.monotonic()
        last_clock = None
        # with --clock every message of the bag is the time line; only ours are published
        wanted = () if self.clock_publisher is not None else [
            c for c in self.reader.connections if c.id in self.publishers]
        for conn, t_ns, data in self.reader.messages(connections=wanted):
            if not self._wait_until(began + playback_offset(t_ns, start_ns, rate), stop):
                return False
            if self.clock_publisher is not None and (last_clock is None or t_ns > last_clock):
                self.clock_publisher.publish(encode_clock(t_ns))
                self.clock_count += 1
                last_clock = t_ns
            pub = self.publishers.get(conn.id)
            if pub is not None:
                pub.publish(bytes(data))
                self.counts[conn.topic] += 1
        return True

    def wait_for_acks(self, timeout_s: float = ACK_TIMEOUT_S) -> None:
        """Let every reliable publisher's subscribers acknowledge what was published."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        for _, pub in self.all_publishers():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            with contextlib.suppress(Exception):
                pub.wait_for_all_acked(Duration(nanoseconds=int(remaining * NS_PER_S)))


# -- the command ----------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``formation-control replay`` to ``parser``."""
    parser.add_argument('bag', type=Path, help='bag directory (with metadata.yaml)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed: 2 plays twice as fast (default: %(default)s)')
    parser.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                        help='republish only these topics (default: every topic of the bag)')
    parser.add_argument('--clock', action='store_true',
                        help='publish /clock with the bag\'s timestamps (for sim-time nodes)')
    parser.add_argument('--loop', action='store_true', help='start again at the end')
    parser.add_argument('--wait-for-subscribers', nargs='*', default=None, metavar='TOPIC',
                        help='before playing, wait until each of these topics (none named: '
                        'every replayed topic) has a matched subscription and every '
                        'subscription the graph shows on it is matched (at most '
                        '--wait-timeout seconds)')
    parser.add_argument('--min-subscribers', type=int, default=1, metavar='N',
                        help='with --wait-for-subscribers: at least N matched subscriptions on '
                        'each topic (the graph of a replay that has just started may not show '
                        'them all yet; default: %(default)s)')
    parser.add_argument('--wait-timeout', type=float, default=WAIT_TIMEOUT_S,
                        help='wall seconds of --wait-for-subscribers (default: %(default)s)')
    add_ros_arguments(parser, DEFAULT_NODE_NAME)


def wait_topics(player: Player, named: Sequence[str]) -> list[str]:
    """Topics of ``--wait-for-subscribers``: those named, else every replayed one."""
    published = [topic for topic, _ in player.all_publishers()]
    unknown = [t for t in named if t not in published]
    if unknown:
        raise ConfigError('--wait-for-subscribers', f'not replayed: {", ".join(unknown)}; '
                          f'replayed are {", ".join(published)}')
    return list(named) or published


def replay(args: argparse.Namespace) -> int:
    """Replay as ``args`` say; return the exit status (0, or 2 for a bad option or bag)."""
    from rclpy.executors import ExternalShutdownException

    from formation_control.ros.runtime import make_executor
    from formation_control.ros.session import ros_session

    config.number(config.positive(args.rate, '--rate'), '--rate', 1e-3, 1e3)
    config.number(config.positive(args.wait_timeout, '--wait-timeout'), '--wait-timeout',
                  hi=limits.MAX_TIMEOUT_S)
    config.integer(args.min_subscribers, '--min-subscribers', minimum=1, maximum=1000)
    if open_bag(args.bag).recovered:      # BagError (one line) if it cannot be read
        raise BagError(str(args.bag), 'its index or metadata.yaml is damaged; replay needs '
                       f'them: run formation-control bag reindex {args.bag}')
    with Reader(args.bag) as reader:
        connections = select_connections(reader.connections, args.topics, args.clock)
        if not connections and not args.clock:
            raise ConfigError('--topics', 'nothing to replay')
        with ros_session(args) as (context, stop):
            from rclpy.node import Node

            executor = make_executor(context=context)
            node = Node(args.node_name, context=context)
            executor.add_node(node)
            player = Player(node, executor, reader, connections, args.clock)
            for topic, why in sorted(player.skipped.items()):
                _log(f'not replayed: {topic}: {why}', sys.stderr)
            duration_s = (reader.end_time - reader.start_time) / NS_PER_S
            _log(f'replaying {len(player.by_topic)} topics of {args.bag} '
                 f'({duration_s:.3f} s at rate {args.rate:g}'
                 + (', with /clock' if args.clock else '') + (', looping' if args.loop else '')
                 + f'), ROS_DOMAIN_ID={effective_domain_id(args.domain_id)}')
            started = time.monotonic()
            loops = 0
            ended_by = 'the end of the bag'
            try:
                if args.wait_for_subscribers is not None:
                    left = player.wait_for_subscribers(
                        wait_topics(player, args.wait_for_subscribers), stop,
                        args.wait_timeout, args.min_subscribers)
                    if left:
                        _log(f'subscriptions still unmatched after {args.wait_timeout:g} s on '
                             f'{", ".join(left)}; playing anyway', sys.stderr)
                started = time.monotonic()
                while player.play_once(args.rate, stop):
                    loops += 1
                    if not args.loop:
                        break
                if stop.is_set():
                    ended_by = stop.signal_name or 'a stop request'
                else:
                    player.wait_for_acks()
            except (KeyboardInterrupt, ExternalShutdownException):
                ended_by = 'a second signal'
            finally:
                wall_s = time.monotonic() - started
                node.destroy_node()
                executor.shutdown(timeout_sec=0)
    published = sum(player.counts.values())
    _log(f'stopped by {ended_by}: {published} messages on {len(player.counts)} topics'
         + (f' and {player.clock_count} /clock' if args.clock else '')
         + f' in {wall_s:.2f} s wall ({loops} complete pass(es))')
    return 0
