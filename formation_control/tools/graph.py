"""``formation-control graph``: check the live ROS graph against the configured topology.

The communication graph of a scenario is who hears whom: follower i subscribes
/robot_j/leader_estimate and /robot_j/leader_estimate_age (both: an edge) of each graph
neighbour j (a_ij > 0) and /leader/state only if a_i0 > 0; the two /robot_j topics are
published by /robot_j/follower only, /leader/state by
/leader only. This command reads the live graph (the subscriptions and publishers of
/leader/state and of every /robot_<j>/leader_estimate), prints it as a table, one row per
follower node and one column per source of a leader estimate, and compares it with the
scenario: exit status 0 when they match, 1 when they do not.

Discovery takes its time, so the graph is read again until nothing configured is missing
(then the answer is final: an extra edge cannot go away by waiting) or ``--timeout`` wall
seconds have passed. Subscribers that are not followers (a recorder, ``markers``, a bag
recorder, ``ros2 topic echo``) are listed but are not part of the topology. A publisher of
any other input of the run (/clock, /formation/scenario, /robot_i/wheel_effort,
/robot_i/pose) that is not the node publishing it in a run is listed as ``unexpected``
and counts as a difference.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from formation_control.core import config
from formation_control.core.params import Scenario, load_scenario
from formation_control.ros.names import (
    LEADER_NODE,
    LEADER_TOPIC,
    UNKNOWN_NODE_NAME,
    estimate_age_topic,
    estimate_topic,
    follower_fqn,
    fqn,
    input_publishers,
    parse_robot_topic,
    robot_id_of_follower,
)
from formation_control.ros.session import add_ros_arguments, effective_domain_id

LEADER_SOURCE = 'leader'
#: Default of ``--timeout`` [s].
TIMEOUT_S = 10.0
#: How often the graph is read again [s].
POLL_PERIOD_S = 0.1

DEFAULT_NODE_NAME = 'graph_check'

#: Cell values of the table.
OK_YES, OK_NO, EXTRA, MISSING = 'x', '.', 'EXTRA', 'MISSING'

Source = str | int          # 'leader' or the robot id whose estimate is heard


def _estimate_source(topic: str) -> int | None:
    """Robot id of a leader-estimate topic (or of its age), else None."""
    parsed = parse_robot_topic(topic)
    return (parsed[0] if parsed is not None
            and parsed[1] in ('leader_estimate', 'leader_estimate_age') else None)


def source_topic(source: Source) -> str:
    """Return the topic a source of leader estimates publishes on."""
    return LEADER_TOPIC if source == LEADER_SOURCE else estimate_topic(int(source))


def source_topics(source: Source) -> tuple[str, ...]:
    """Return the topics an edge from a source is: a neighbour's estimate and its age."""
    if source == LEADER_SOURCE:
        return (LEADER_TOPIC,)
    return (estimate_topic(int(source)), estimate_age_topic(int(source)))


def source_label(source: Source) -> str:
    """Column title of a source: ``leader`` or ``robot_<j>``."""
    return LEADER_SOURCE if source == LEADER_SOURCE else f'robot_{source}'


@dataclasses.dataclass
class LiveGraph:
    """What the ROS graph shows: endpoints of the leader-estimate topics, by node name."""

    subscribers: dict[str, set[str]] = dataclasses.field(default_factory=dict)
    publishers: dict[str, set[str]] = dataclasses.field(default_factory=dict)
    nodes: set[str] = dataclasses.field(default_factory=set)


def configured_sources(scn: Scenario) -> dict[int, set[Source]]:
    """Follower id -> the sources it must hear: ``'leader'`` if a_i0 > 0, its neighbours."""
    sources: dict[int, set[Source]] = {}
    for spec in scn.followers:
        heard: set[Source] = set(scn.neighbours_of(spec.id))
        if spec.leader_link > 0:
            heard.add(LEADER_SOURCE)
        sources[spec.id] = heard
    return sources


@dataclasses.dataclass
class TopologyReport:
    """The live graph against the configuration: table cells, publishers, other listeners."""

    columns: list[Source]
    rows: dict[int, dict[Source, str]]          # follower id -> column -> cell
    row_status: dict[int, str]
    publisher_status: dict[str, tuple[list[str], str]]   # topic -> (publishers, status)
    others: dict[str, list[Source]]             # non-follower node -> sources it hears

    @property
    def missing(self) -> bool:
        """Whether something configured is not (yet) on the graph (waiting may help)."""
        return (any(MISSING in row.values() for row in self.rows.values())
                or any(status.startswith('missing') for _, status in
                       self.publisher_status.values())
                or any(status == 'not running' for status in self.row_status.values()))

    @property
    def differences(self) -> int:
        """Number of table cells, rows and topics that differ from the configuration."""
        cells = sum(cell in (EXTRA, MISSING) for row in self.rows.values()
                    for cell in row.values())
        rows = sum(status == 'not configured' for status in self.row_status.values())
        topics = sum(status != 'ok' for _, status in self.publisher_status.values())
        return cells + rows + topics

    @property
    def matches(self) -> bool:
        """Whether the live graph is exactly the configured topology."""
        return self.differences == 0


def compare(scn: Scenario, live: LiveGraph) -> TopologyReport:
    """Compare a live graph with the scenario's communication graph (pure, no ROS)."""
    wanted = configured_sources(scn)
    live_ids = set()
    for topic in (*live.subscribers, *live.publishers):
        source = _estimate_source(topic)
        if source is not None:
            live_ids.add(source)
    columns: list[Source] = [LEADER_SOURCE, *scn.robot_ids,
                             *sorted(live_ids - set(scn.robot_ids))]
    # follower -> source -> how many of the source's topics it subscribes (all: an edge)
    heard: dict[int, dict[Source, int]] = {}
    others: dict[str, list[Source]] = {}
    for source in columns:
        for topic in source_topics(source):
            for node in sorted(live.subscribers.get(topic, ())):
                follower = robot_id_of_follower(node)
                if follower is not None:
                    count = heard.setdefault(follower, {})
                    count[source] = count.get(source, 0) + 1
                elif source not in others.setdefault(node, []):
                    others[node].append(source)
    publishing = {node for nodes in live.publishers.values() for node in nodes}
    live_followers = {rid for rid in map(robot_id_of_follower, live.nodes | publishing)
                      if rid is not None}
    row_ids = [*scn.robot_ids, *sorted((set(heard) | live_followers) - set(scn.robot_ids))]
    rows: dict[int, dict[Source, str]] = {}
    row_status: dict[int, str] = {}
    for rid in row_ids:
        want = wanted.get(rid, set())
        have = heard.get(rid, {})
        row = {}
        for source in columns:
            if source in want:
                complete = have.get(source, 0) == len(source_topics(source))
                row[source] = OK_YES if complete else MISSING
            else:
                row[source] = EXTRA if source in have else OK_NO
        rows[rid] = row
        present = rid in live_followers or rid in heard
        if rid not in wanted:
            row_status[rid] = 'not configured'
        elif not present:
            row_status[rid] = 'not running'
        elif any(cell in (EXTRA, MISSING) for cell in row.values()):
            row_status[rid] = 'mismatch'
        else:
            row_status[rid] = 'ok'
    publisher_status: dict[str, tuple[list[str], str]] = {}
    for source, topic in ((c, t) for c in columns for t in source_topics(c)):
        found = sorted(live.publishers.get(topic, ()))
        configured = source == LEADER_SOURCE or source in wanted
        expected = f'/{LEADER_NODE}' if source == LEADER_SOURCE else follower_fqn(int(source))
        unexpected = [n for n in found if n != expected]
        if not configured:
            status = 'not configured' if found else 'ok'
        elif expected not in found:
            status = f'missing {expected}'
        elif unexpected:
            status = f'unexpected {", ".join(unexpected)}'
        else:
            status = 'ok'
        if configured or found:
            publisher_status[topic] = (found, status)
    for topic, expected in input_publishers(scn.robot_ids).items():
        unexpected = sorted(live.publishers.get(topic, set()) - {expected})
        if unexpected and topic not in publisher_status:
            publisher_status[topic] = (sorted(live.publishers[topic]),
                                       f'unexpected {", ".join(unexpected)}')
    return TopologyReport(columns, rows, row_status, publisher_status, others)


def format_report(scn: Scenario, report: TopologyReport) -> str:
    """Return the report as a table and a few lines of text."""
    header = ['subscriber', *(source_label(c) for c in report.columns), 'status']
    lines = [header]
    for rid, row in report.rows.items():
        lines.append([follower_fqn(rid), *(row[c] for c in report.columns),
                      report.row_status[rid]])
    widths = [max(len(line[k]) for line in lines) for k in range(len(header))]
    text = ['  '.join(cell.ljust(w) for cell, w in zip(line, widths, strict=True)).rstrip()
            for line in lines]
    text.insert(1, '  '.join('-' * w for w in widths))
    text.append('')
    text.append(f'({OK_YES}: hears it as configured, {OK_NO}: does not and should not, '
                f'{EXTRA}: hears it but should not, {MISSING}: should hear it but does not)')
    listed = {topic: ', '.join(found) or '(none)'
              for topic, (found, _) in report.publisher_status.items()}
    width = max(map(len, listed), default=0)
    names = max(map(len, listed.values()), default=0)
    text.append('')
    text.append('publishers:')
    for topic, (_, status) in report.publisher_status.items():
        text.append(f'  {topic:<{width}}  {listed[topic]:<{names}}  {status}')
    if report.others:
        text.append('other subscribers (not part of the topology):')
        for node, sources in sorted(report.others.items()):
            text.append(f'  {node}: {", ".join(source_label(s) for s in sources)}')
    text.append('')
    name = scn.scenario.name
    if report.matches:
        text.append(f'the live graph matches the configured topology ({name}, '
                    f'{len(scn.followers)} followers)')
    else:
        text.append(f'MISMATCH: {report.differences} difference(s) from the configured '
                    f'topology ({name}, {len(scn.followers)} followers)')
    return '\n'.join(text)


def read_graph(node: Any, scn: Scenario) -> LiveGraph:
    """Read the endpoints of every leader-estimate topic from an rclpy node's graph."""
    topics = {LEADER_TOPIC, *input_publishers(scn.robot_ids)}
    topics.update(name for name, _ in node.get_topic_names_and_types()
                  if _estimate_source(name) is not None)

    def names(infos: Iterable) -> set[str]:
        # an endpoint whose node is not discovered yet has a placeholder name: not counted
        return {fqn(i.node_name, i.node_namespace) for i in infos
                if i.node_name != UNKNOWN_NODE_NAME}

    live = LiveGraph()
    for topic in sorted(topics):
        subs = names(node.get_subscriptions_info_by_topic(topic))
        pubs = names(node.get_publishers_info_by_topic(topic))
        if subs:
            live.subscribers[topic] = subs
        if pubs:
            live.publishers[topic] = pubs
    live.nodes = {fqn(name, ns) for name, ns in node.get_node_names_and_namespaces()}
    return live


def wait_for_topology(node: Any, executor: Any, scn: Scenario, timeout_s: float,
                      stop: Any = None) -> TopologyReport:
    """Read the graph until nothing configured is missing, the timeout or a stop."""
    deadline = time.monotonic() + timeout_s
    while True:
        report = compare(scn, read_graph(node, scn))
        if not report.missing or time.monotonic() >= deadline or (
                stop is not None and stop.is_set()):
            return report
        executor.spin_once(timeout_sec=POLL_PERIOD_S)


# -- the command ----------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser, default_config: str) -> None:
    """Add the options of ``formation-control graph`` to ``parser``."""
    parser.add_argument('--config', default=default_config,
                        help='scenario YAML whose topology is expected (default: the paper '
                        'scenario)')
    parser.add_argument('--timeout', type=float, default=TIMEOUT_S,
                        help='wall seconds to wait for the configured edges to show up '
                        '(default: %(default)s)')
    add_ros_arguments(parser, DEFAULT_NODE_NAME)


def check(args: argparse.Namespace, out: Any = None) -> int:
    """Print the live topology against ``args.config``; 0 if it matches, else 1."""
    from rclpy.node import Node

    from formation_control.ros.runtime import make_executor
    from formation_control.ros.session import ros_session

    out = out or sys.stdout
    config.positive(args.timeout, '--timeout')
    scn = load_scenario(Path(args.config))
    with ros_session(args) as (context, stop):
        executor = make_executor(context=context)
        node = Node(args.node_name, context=context)
        executor.add_node(node)
        try:
            report = wait_for_topology(node, executor, scn, args.timeout, stop)
        finally:
            node.destroy_node()
            executor.shutdown(timeout_sec=0)
    print(f'ROS graph of ROS_DOMAIN_ID={effective_domain_id(args.domain_id)} against '
          f'{args.config}:', file=out)
    print(format_report(scn, report), file=out, flush=True)
    return 0 if report.matches else 1


def live_graph_from_mapping(subscribers: Mapping[str, Iterable[str]],
                            publishers: Mapping[str, Iterable[str]],
                            nodes: Iterable[str] = ()) -> LiveGraph:
    """Build a :class:`LiveGraph` from plain mappings (for tests and scripts)."""
    return LiveGraph({t: set(n) for t, n in subscribers.items()},
                     {t: set(n) for t, n in publishers.items()}, set(nodes))
