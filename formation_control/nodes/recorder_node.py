"""Recorder node: writes the CDR bytes of a run's topics to a rosbag2 bag.

Subscribes with ``raw=True`` (the bytes rosbag2 stores, and 2-3x cheaper than decoding)
to ``topics`` (default: every topic of a run of ``scenario``) and writes each message
with ``bag.BagWriter.write_raw`` (MCAP by default, ``storage:=sqlite3`` too). Readers are
reliable and transient local, so they match every publisher of the package and also get
the latched /formation/scenario; their depth is large because nobody waits for the
recorder once the run is going. On SIGINT/SIGTERM or the end of the run it first takes
what is still queued, then closes the bag (index and metadata written: readable).
With ``estimate_reliability:=best_effort`` (a run whose followers publish their leader
estimates best effort) those topics are read best effort and volatile, to match. Health on
/diagnostics (1 Hz wall): messages written, their rate, the bag.
"""

from __future__ import annotations

from typing import Any

from rclpy.qos import DurabilityPolicy, QoSProfile

from formation_control import bag
from formation_control.core.params import ConfigError
from formation_control.nodes import common, health
from formation_control.nodes.common import RECORDER_NODE, FormationNode, to_str, to_str_list

#: How often topics that are not in the topic table are looked up in the graph [s].
DISCOVERY_PERIOD_S = 0.5


class RecorderNode(FormationNode):
    """Record topics to a bag, raw."""

    drains_input = True

    def __init__(self, **kwargs: Any) -> None:
        """Read the parameters, open the bag and subscribe."""
        super().__init__(RECORDER_NODE, **kwargs)
        self.default_use_sim_time(True)    # bag timestamps in sim time, like the stamps
        scn = self.scenario_parameter()
        path = to_str('bag', self.parameter('bag', '', 'directory of the new bag (required)'))
        if not path:
            raise ConfigError('bag', 'required parameter missing: the bag directory to create')
        storage = to_str('storage', self.parameter('storage', 'mcap', 'mcap | sqlite3'))
        if storage not in bag.STORAGES:
            raise ConfigError('storage', f'must be one of {sorted(bag.STORAGES)}, '
                              f'got {storage!r}')
        reliability = self.estimate_reliability('QoS of the followers\' leader_estimate '
                                                'topics: reliable | best_effort')
        known = common.run_topics(scn)
        topics = to_str_list('topics', self.parameter(
            'topics', list(known), 'topics to record (default: every topic of the run)'))
        if not topics:
            raise ConfigError('topics', 'no topic to record')
        self._writer = bag.BagWriter(path, storage)
        try:
            self._writer.open()
        except (FileExistsError, OSError) as exc:
            raise ConfigError('bag', str(exc)) from None
        self._unknown = [t for t in topics if t not in known]
        self.path = path
        self.health = health.Health(self, 'recorder', self._status)
        estimates = {common.robot_topic(i, 'leader_estimate') for i in scn.robot_ids}
        for topic in topics:
            if topic in known:
                qos = (common.estimate_qos(reliability, common.RECORDER_DEPTH)
                       if topic in estimates else common.stream_qos(common.RECORDER_DEPTH))
                self._subscribe(topic, known[topic], qos)
        if self._unknown:
            self._discovery = self.steady_timer(DISCOVERY_PERIOD_S, self._discover)
        self.get_logger().info(f'recording {len(topics)} topics to {path} ({storage})')

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile) -> None:
        conn = self._writer.add_topic(
            topic, msgtype, bag.SCENARIO_QOS if topic == common.SCENARIO_TOPIC else '')
        write = self._writer.write_raw
        clock = self.get_clock()
        count = self.health.input

        def record(data: bytes) -> None:
            count(topic)
            write(conn, clock.now().nanoseconds, data)

        # default QoS event handlers kept: a foreign publisher with an incompatible QoS
        # is worth a warning here
        self.create_subscription(common.message_class(msgtype), topic, record, qos, raw=True)

    def _discover(self) -> None:
        """Subscribe to topics outside the topic table once their publishers show up."""
        types = dict(self.get_topic_names_and_types())
        for topic in list(self._unknown):
            if topic not in types or not types[topic]:
                continue
            msgtype = types[topic][0]
            publishers = self.get_publishers_info_by_topic(topic)
            # match what is offered: transient local only if every publisher offers it
            durability = (DurabilityPolicy.TRANSIENT_LOCAL if publishers and all(
                p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                for p in publishers) else DurabilityPolicy.VOLATILE)
            qos = common.stream_qos(common.RECORDER_DEPTH)
            qos.durability = durability
            try:
                self._subscribe(topic, msgtype, qos)
            except (ValueError, ImportError, AttributeError) as exc:
                self.get_logger().error(f'cannot record {topic} ({msgtype}): {exc}')
            self._unknown.remove(topic)
        if not self._unknown:
            self._discovery.cancel()

    def _status(self) -> tuple[bytes, str, list[tuple[str, Any]]]:
        """Level, message and values of the recorder's /diagnostics status."""
        count = self._writer.message_count
        state = 'recording' if self._writer.is_open else 'closed'
        return health.OK, f'{state}: {count} messages in {self.path}', [
            ('bag', self.path), ('messages', count), ('state', state),
            ('topics_not_yet_found', len(self._unknown))]

    @property
    def pending_count(self) -> int:
        """Messages written so far (moves while queued messages are drained)."""
        return self._writer.message_count

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._writer.is_open:
            count = self._writer.message_count
            self._writer.close()
            if self.context.ok():
                self.get_logger().info(f'bag {self._writer.path} closed: {count} messages')


def main(args: list[str] | None = None) -> int:
    """Run the recorder node; return its exit status."""
    return common.run_node(RecorderNode, args, RECORDER_NODE)


if __name__ == '__main__':
    raise SystemExit(main())
