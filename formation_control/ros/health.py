"""Diagnostics of a node: input rates, drops by cause, a status, on /diagnostics at 1 Hz.

Every node of the package holds one :class:`Health`. It counts the messages of each input
topic (``input``), the messages it dropped, by cause (``drop``, which also logs the drop
with a rate limit), and publishes one ``diagnostic_msgs/DiagnosticStatus`` per node on
``/diagnostics`` every :data:`PERIOD_S` seconds of *wall* time (a steady timer: a lockstep
run that is stuck, or one that has not started, still reports). The node adds its own
level, message and values through a ``status`` callback.

Status name ``formation_control: <fully qualified node name>``, hardware id the robot
(``robot_<id>``, ``leader``, ``plant``, ``recorder``). Keys common to every node:

- ``rate_hz:<topic>`` messages per wall second received on an input topic (last period);
- ``received:<topic>`` messages received on it in total;
- ``dropped:<cause>`` messages dropped, per cause
  (:data:`formation_control.core.inputs.DROP_CAUSES`);
- ``sim_time_s`` the node's sim time: its ROS time with ``use_sim_time``, the plant's own
  step times the period (it publishes /clock; its ROS clock is the wall clock).

Levels: OK; WARN when the node is degraded (a follower cut off from the leader or hearing
a neighbour no more, a silent leader, a plant no longer waiting for a follower); ERROR when
its configuration is refused (:func:`publish_config_error`, just before the node exits),
and while an input topic has a publisher that is not the one the run expects (``expect``:
``foreign_publishers:<topic>`` lists the nodes; also logged once per node).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.logging import get_logger
from rclpy.node import Node

from formation_control.core.config import ConfigError, number
from formation_control.core.inputs import DROP_CAUSES
from formation_control.ros.names import (
    CONFIG_ERROR_LINGER_ENV,
    DIAGNOSTICS_TOPIC,
    NS_PER_S,
    UNKNOWN_NODE_NAME,
)
from formation_control.ros.qos import diagnostics_qos

#: Wall seconds between two diagnostics messages of a node.
PERIOD_S = 1.0
#: Minimum wall seconds between two log lines about dropped messages of one cause.
DROP_LOG_THROTTLE_S = 5.0
#: Wall seconds a node that refuses its configuration waits for /diagnostics readers.
CONFIG_ERROR_LINGER_S = 3.0    # covers the slow tail of discovery (2-3 s) under load
#: The most that ``$FORMATION_CONTROL_CONFIG_ERROR_LINGER`` may ask for.
CONFIG_ERROR_LINGER_MAX_S = 300.0

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}


StatusCallback = Callable[[], tuple[bytes, str, list[tuple[str, Any]]]]


def status_name(fqn: str) -> str:
    """Name of a node's DiagnosticStatus."""
    return f'formation_control: {fqn}'


def format_value(value: Any) -> str:
    """Render a diagnostics value as a string (floats with 6 significant digits)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, list | tuple | set):
        return '[' + ', '.join(format_value(v) for v in value) + ']'
    return str(value)


def make_status(level: bytes, name: str, message: str, hardware_id: str,
                values: Iterable[tuple[str, Any]]) -> DiagnosticStatus:
    """Build a DiagnosticStatus."""
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=str(k), value=format_value(v))
                                    for k, v in values])


@dataclass
class _Input:
    count: int = 0
    last_count: int = 0
    last_wall: float | None = None


@dataclass
class Health:
    """Counters of one node and its periodic /diagnostics status.

    Create it at the end of the node's constructor (``Health(node, hardware_id, status)``);
    it creates the publisher and the timer itself.
    """

    node: Node
    hardware_id: str
    status: StatusCallback | None = None
    period_s: float = PERIOD_S
    #: The node's sim time [s] (default: its ROS clock, sim time with ``use_sim_time``).
    sim_time: Callable[[], float] | None = None
    drops: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DROP_CAUSES, 0))
    _inputs: dict[str, _Input] = field(default_factory=dict)
    _loggers: dict[str, RcutilsLogger] = field(default_factory=dict)
    _expected: dict[str, str] = field(default_factory=dict)
    _foreign_seen: set[tuple[str, str]] = field(default_factory=set)

    def __post_init__(self) -> None:
        """Create the publisher and the steady (wall-clock) timer."""
        self.name = status_name(self.node.get_fully_qualified_name())
        self._pub = self.node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                               diagnostics_qos())
        self._last_publish = time.monotonic()
        self._timer = self.node.create_timer(self.period_s, self.publish,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

    # -- counting ------------------------------------------------------------------------
    def watch(self, topic: str) -> None:
        """Declare an input topic (reported even before its first message)."""
        self._inputs.setdefault(topic, _Input())

    def expect(self, topic: str, publisher: str) -> None:
        """Declare the one node (fully qualified) that may publish ``topic``."""
        self._expected[topic] = publisher

    def foreign(self) -> dict[str, list[str]]:
        """Topic -> the publishers of an expected topic that are not the expected node."""
        out = {}
        for topic, expected in self._expected.items():
            nodes = sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in
                            self.node.get_publishers_info_by_topic(topic)
                            if i.node_name != UNKNOWN_NODE_NAME} - {expected})
            if nodes:
                out[topic] = nodes
        for topic, nodes in out.items():
            for name in nodes:
                if (topic, name) not in self._foreign_seen:
                    self._foreign_seen.add((topic, name))
                    self.node.get_logger().error(f'foreign publisher on {topic}: {name} '
                                                 '(not a node of this run)')
        return out

    def input(self, topic: str) -> None:
        """Count one message received on ``topic``."""
        entry = self._inputs.get(topic)
        if entry is None:
            entry = self._inputs[topic] = _Input()
        entry.count += 1
        entry.last_wall = time.monotonic()

    def wall_age(self, topic: str) -> float | None:
        """Wall seconds since the last message on ``topic`` (None: nothing yet)."""
        entry = self._inputs.get(topic)
        if entry is None or entry.last_wall is None:
            return None
        return time.monotonic() - entry.last_wall

    def drop(self, cause: str, source: str, detail: str = '') -> None:
        """Count a dropped message and log it, at most once per cause per throttle period."""
        self.drops[cause] = self.drops.get(cause, 0) + 1
        logger = self._loggers.get(cause)
        if logger is None:
            # one logger object per cause: rclpy throttles per logger object and call site
            logger = self._loggers[cause] = get_logger(self.node.get_logger().name)
        logger.warn(f'dropped a message from {source}: {cause}'
                    + (f' ({detail})' if detail else '')
                    + f'; {self.drops[cause]} dropped for this cause so far',
                    throttle_duration_sec=DROP_LOG_THROTTLE_S)

    # -- publishing ----------------------------------------------------------------------
    def values(self) -> list[tuple[str, Any]]:
        """Return the common keys: rates and totals per input, drops per cause, sim time."""
        now = time.monotonic()
        span = max(now - self._last_publish, 1e-9)
        sim_time = (self.sim_time() if self.sim_time is not None
                    else self.node.get_clock().now().nanoseconds * 1e-9)
        out: list[tuple[str, Any]] = [('sim_time_s', sim_time)]
        for topic, entry in sorted(self._inputs.items()):
            out.append((f'rate_hz:{topic}', (entry.count - entry.last_count) / span))
            out.append((f'received:{topic}', entry.count))
        out.extend((f'dropped:{cause}', n) for cause, n in self.drops.items())
        return out

    def build(self) -> DiagnosticStatus:
        """Build this node's status now (its own callback first, then the common keys)."""
        level, message, extra = OK, 'ok', []
        if self.status is not None:
            level, message, extra = self.status()
        foreign = self.foreign()
        if foreign:
            level = ERROR
            message = ('foreign publisher(s): ' + '; '.join(
                f'{topic} by {", ".join(nodes)}' for topic, nodes in foreign.items())
                + f'; {message}')
            extra = [*extra, *((f'foreign_publishers:{t}', n) for t, n in foreign.items())]
        return make_status(level, self.name, message, self.hardware_id,
                           [*extra, *self.values()])

    def publish(self) -> None:
        """Publish the status (timer callback; also callable at any time)."""
        if not self.node.context.ok():
            return
        status = self.build()
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)
        now = time.monotonic()
        for entry in self._inputs.values():
            entry.last_count = entry.count
        self._last_publish = now


def config_error_linger() -> float:
    """Return how long a refusing node waits for a reader: the environment's, else 3 s.

    ``$FORMATION_CONTROL_CONFIG_ERROR_LINGER`` (wall seconds, 0 to 300) is for a monitor
    that discovers nodes late (a loaded machine); a value that is not such a number is
    named in a warning and the default used: the error being reported comes first.
    """
    text = os.environ.get(CONFIG_ERROR_LINGER_ENV)
    if text is None:
        return CONFIG_ERROR_LINGER_S
    try:
        return number(float(text), CONFIG_ERROR_LINGER_ENV, 0.0, CONFIG_ERROR_LINGER_MAX_S)
    except (ValueError, ConfigError):
        get_logger('formation_control').warning(
            f'{CONFIG_ERROR_LINGER_ENV}: expected wall seconds in 0..'
            f'{CONFIG_ERROR_LINGER_MAX_S:g}, got {text[:40]!r}; using {CONFIG_ERROR_LINGER_S} s')
        return CONFIG_ERROR_LINGER_S


def publish_config_error(node: Node, hardware_id: str, message: str,
                         linger_s: float | None = None) -> None:
    """Publish an ERROR status for a refused configuration; wait a moment for readers.

    Waits up to ``linger_s`` wall seconds (default :func:`config_error_linger`) for a
    /diagnostics reader to match and acknowledge it (a monitor that is already running gets
    it; one that joins later gets it from the transient-local history as long as this node
    lives).
    """
    if linger_s is None:
        linger_s = config_error_linger()
    pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, diagnostics_qos())
    msg = DiagnosticArray(status=[make_status(
        ERROR, status_name(node.get_fully_qualified_name()), f'bad configuration: {message}',
        hardware_id, [('config_error', message)])])
    msg.header.stamp = node.get_clock().now().to_msg()
    pub.publish(msg)
    deadline = time.monotonic() + linger_s
    while time.monotonic() < deadline and pub.get_subscription_count() == 0:
        time.sleep(0.02)
    remaining = deadline - time.monotonic()
    if pub.get_subscription_count() and remaining > 0:
        pub.wait_for_all_acked(Duration(nanoseconds=int(remaining * NS_PER_S)))
