"""Recorder node: writes the CDR bytes of a run's topics to a rosbag2 bag.

Records ``topics`` (default: every topic of a run of ``scenario``) with the package's one
recording component (:class:`~formation_control.ros.recorder.TopicRecorder`): each topic
is subscribed, raw, once its publisher is on the graph, with a QoS matching what it offers
(so it also gets the latched /formation/scenario, and best-effort estimates when the
followers publish them so); the bag is MCAP by default, ``storage:=sqlite3`` too. On
SIGINT/SIGTERM or the end of the run it first takes what is still queued, then closes the
bag (index and metadata written: readable). Health on /diagnostics (1 Hz wall): messages
written, their rate, the bag.
"""

from __future__ import annotations

from typing import Any

from formation_control.bag import BagWriter
from formation_control.bag.writer import BagWriteError
from formation_control.core import config
from formation_control.core.config import ConfigError
from formation_control.ros import health, parameters, runtime
from formation_control.ros.names import RECORDER_NODE, STORAGES, run_topics
from formation_control.ros.node import FormationNode
from formation_control.ros.parameters import ParamSpec, choice_of
from formation_control.ros.recorder import TopicRecorder

BAG = ParamSpec('bag', '', 'directory of the new bag (required)', config.string,
                read_only=True)
STORAGE = ParamSpec('storage', 'mcap', 'mcap | sqlite3', choice_of(STORAGES), read_only=True)
TOPICS = ParamSpec('topics', ['/clock'], 'topics to record (default: every topic of the run)',
                   config.string_list, read_only=True)
#: Every parameter of the recorder (``--help``).
PARAMETERS = (parameters.SCENARIO, BAG, STORAGE, TOPICS)


class RecorderNode(FormationNode):
    """Record topics to a bag, raw."""

    drains_input = True

    def __init__(self, **kwargs: Any) -> None:
        """Read the parameters, open the bag and start recording."""
        super().__init__(RECORDER_NODE, **kwargs)
        self.default_use_sim_time(True)    # bag timestamps in sim time, like the stamps
        scn = self.declare_scenario()
        path = self.declare(BAG)
        if not path:
            raise ConfigError('bag', 'required parameter missing: the bag directory to create')
        storage = self.declare(STORAGE)
        topics = self.declare(TOPICS._replace(default=list(run_topics(scn))))
        if not topics:
            raise ConfigError('topics', 'no topic to record')
        self.path = path
        self._writer = BagWriter(path, storage)
        try:
            self._writer.open()
        except (FileExistsError, OSError) as exc:
            raise ConfigError('bag', str(exc)) from None
        self.health = health.Health(self, 'recorder', self._status)
        # the topics of this recorder's fleet, in the bag by their names at the root
        resolved = {self.resolved(topic): topic for topic in topics}
        self.recorder = TopicRecorder(self, self._writer, list(resolved),
                                      on_message=self.health.input, bag_names=resolved)
        self.get_logger().info(f'recording {len(topics)} topics to {path} ({storage})')

    def _status(self) -> tuple[bytes, str, list[tuple[str, Any]]]:
        """Level, message and values of the recorder's /diagnostics status."""
        count = self._writer.message_count
        state = 'recording' if self._writer.is_open else 'closed'
        if self._writer.failure is not None:
            return health.ERROR, self._writer.failure, [
                ('bag', self.path), ('messages', self._writer.safe_count), ('state', 'failed')]
        return health.OK, f'{state}: {count} messages in {self.path}', [
            ('bag', self.path), ('messages', count), ('state', state),
            ('topics_not_yet_found', len(self.recorder.waiting_for))]

    @property
    def pending_count(self) -> int:
        """Messages written so far (moves while queued messages are drained)."""
        return self._writer.message_count

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._writer.is_open:
            count = self._writer.message_count
            try:
                self._writer.close()
            except BagWriteError as exc:     # the disk filled up at the end: one line
                self.get_logger().error(f'recording stopped: {exc}')
                return
            if self._writer.failure is not None:
                self.get_logger().error(f'bag {self._writer.path} closed after a write error: '
                                        f'{self._writer.failure}')
            elif self.context.ok():
                self.get_logger().info(f'bag {self._writer.path} closed: {count} messages')


def main(args: list[str] | None = None) -> int:
    """Run the recorder node; return its exit status."""
    return runtime.run_node(RecorderNode, args, RECORDER_NODE, usage=lambda: parameters.usage(
        'recorder_node', RECORDER_NODE, __doc__, PARAMETERS))


if __name__ == '__main__':
    raise SystemExit(main())
