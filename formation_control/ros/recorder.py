"""The one recording component: topics of the ROS graph into a bag, raw, as they appear.

Used by ``formation-control record`` (any ROS 2 system) and by the recorder node of a run
(:mod:`formation_control.nodes.recorder_node`). Like ``ros2 bag record``: the topics and
their types come from the ROS graph, looked at again every :data:`DISCOVERY_PERIOD_S`, so
a topic that appears later is recorded from then on (with a list of topics, looking stops
once every one is recorded). A topic is subscribed once it has a publisher, with the QoS
that matches every offer, rosbag2's rule (:func:`~formation_control.ros.qos.
subscription_qos`: reliable only if every publisher is, transient local only if every one
is, then their history is recorded too, a deep keep-last history). Messages are taken as
the CDR bytes DDS delivered (``raw=True``) and written as they are with
:meth:`~formation_control.bag.BagWriter.write_raw`, stamped with the node's clock (the wall
clock, or sim time with ``use_sim_time``); the bag stores each topic's message definition
and the QoS profiles its publishers offered (typed ``rosbags`` values).

This lives in the ROS layer, not with the commands, because a node uses it: nodes never
import the tools (the tools start the nodes).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from formation_control.bag import BagWriter
from formation_control.bag.writer import BagWriteError
from formation_control.ros.interfaces import ensure_message_type, message_class
from formation_control.ros.node import FormationNode
from formation_control.ros.qos import bag_qos, subscription_qos

#: How often the ROS graph is looked at for new topics [s] (rosbag2 polls every 0.1 s too).
DISCOVERY_PERIOD_S = 0.1


def is_hidden_topic(topic: str) -> bool:
    """Whether a topic is hidden by the ROS convention (a name part starting with ``_``)."""
    return any(part.startswith('_') for part in topic.split('/') if part)


class TopicRecorder:
    """Subscribe ``node`` to every (or each requested) topic once it has publishers; write raw.

    ``topics``: the topics to record (None: every topic but hidden ones, unless
    ``include_hidden``). ``on_message(topic)`` is called for every message written (health
    counters), ``on_subscribe(text)`` once per topic subscribed (a log line). ``bag_names``:
    the name a (fully qualified) topic gets in the bag, when not its own (a namespaced
    fleet's topics under their names at the root, as a lone run's and the engine's bags).
    """

    def __init__(self, node: FormationNode, writer: BagWriter, topics: Sequence[str] | None,
                 include_hidden: bool = False,
                 on_message: Callable[[str], None] | None = None,
                 on_subscribe: Callable[[str], None] | None = None,
                 bag_names: Mapping[str, str] | None = None) -> None:
        """Record into the open ``writer`` through ``node``; look at the graph at once."""
        self.node = node
        self.writer = writer
        self.requested = list(topics) if topics is not None else None
        self.include_hidden = include_hidden
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, str] = {}       # topic -> why it is not recorded
        self.failure: str | None = None         # why writing stopped (a full disk)
        self._on_message = on_message
        self._on_subscribe = on_subscribe
        self._bag_names = dict(bag_names or {})
        self._clock = node.get_clock()
        self._timer = None
        self.discover()
        if not self.complete:
            self._timer = node.steady_timer(DISCOVERY_PERIOD_S, self.discover)

    @property
    def complete(self) -> bool:
        """Whether every requested topic is recorded or refused (never, without a list)."""
        return self.requested is not None and all(
            t in self.counts or t in self.skipped for t in self.requested)

    @property
    def waiting_for(self) -> list[str]:
        """Requested topics not recorded yet (no publisher seen so far)."""
        return [t for t in self.requested or () if t not in self.counts and t not in self.skipped]

    def _wanted(self, topic: str) -> bool:
        if topic in self.counts or topic in self.skipped:
            return False
        if self.requested is not None:
            return topic in self.requested
        return self.include_hidden or not is_hidden_topic(topic)

    def discover(self) -> None:
        """Subscribe to the wanted topics that have publishers now."""
        for topic, types in self.node.get_topic_names_and_types():
            if not self._wanted(topic) or not types:
                continue
            offered = [info.qos_profile
                       for info in self.node.get_publishers_info_by_topic(topic)]
            if not offered:
                continue           # only subscribers so far: wait for a publisher's QoS
            self._subscribe(topic, types, offered)
        if self._timer is not None and self.complete:
            self._timer.cancel()

    def _subscribe(self, topic: str, types: list[str], offered: list[Any]) -> None:
        msgtype = types[0]
        if len(types) > 1:
            self.node.get_logger().warn(f'{topic} has several types {types}; recording '
                                        f'{msgtype}')
        try:
            ensure_message_type(msgtype)
            msg_class = message_class(msgtype)
            connection = self.writer.add_topic(self._bag_names.get(topic, topic), msgtype,
                                               [bag_qos(q) for q in offered])
        except (ValueError, ImportError, AttributeError) as exc:
            self.skipped[topic] = f'{msgtype}: {exc}'
            self.node.get_logger().error(f'cannot record {topic}: {self.skipped[topic]}')
            return
        qos = subscription_qos(offered)
        self.counts[topic] = 0
        counts, write, clock = self.counts, self.writer.write_raw, self._clock
        counted = self._on_message

        def record(data: bytes) -> None:
            try:
                write(connection, clock.now().nanoseconds, data)
            except BagWriteError as exc:      # a full disk: one line, the run goes on
                if self.failure is None:
                    self.failure = str(exc)
                    self.node.get_logger().error(f'recording stopped: {exc}')
                return
            counts[topic] += 1
            if counted is not None:
                counted(topic)

        # default QoS event handlers kept: an incompatible publisher is worth a warning
        self.node.create_subscription(msg_class, topic, record, qos, raw=True)
        if self._on_subscribe is not None:
            self._on_subscribe(f'+ {topic} ({msgtype}, {qos.reliability.name.lower()}, '
                               f'{qos.durability.name.lower()})')
