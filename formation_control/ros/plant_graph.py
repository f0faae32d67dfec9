"""What the plant waits for on the ROS graph before step 0 (``self``: the plant node).

- :func:`expected_endpoints`: every endpoint the run needs, the scenario's edges only; a
  follower advertises cmd_vel once its step publishers have matched their readers;
- :func:`missing_endpoints`: those not on the graph yet, then the leader's reliable /clock
  reader (made once /leader/state has matched every linked follower), then the plant's own
  step publishers' readers not matched yet (the inputs are volatile: matching, not
  history, keeps step 0);
- :func:`run_nodes`: the nodes of the run (others on its fleet's graph are foreign).
"""

from __future__ import annotations

from typing import Any

from formation_control.ros.names import (
    CLOCK_TOPIC,
    LEADER_NODE,
    LEADER_TOPIC,
    NAMELESS_NOTE,
    PLANT_NODE,
    RECORDER_NODE,
    follower_fqn,
    fqn,
    has_nameless,
    robot_topic,
    run_topics,
)


def expected_endpoints(self: Any) -> list[tuple[str, str, str]]:
    """Return the endpoints the run needs: (``'publisher'``/``'subscription'``, topic, node).

    Nodes by fully qualified name (in this plant's fleet), topics as ``names`` has
    them (resolved in ``missing_endpoints``). The follower edges are the scenario's: follower i
    subscribes /robot_j/leader_estimate of each graph neighbour j, and /leader/state
    only if a_i0 > 0.
    """
    scn = self.scn
    fleet = self.fleet
    leader, recorder = f'{fleet}/{LEADER_NODE}', f'{fleet}/{RECORDER_NODE}'
    want: list[tuple[str, str, str]] = [
        ('subscription', CLOCK_TOPIC, leader),
        ('publisher', LEADER_TOPIC, leader),
    ]
    for rid in self.ids:
        me = fleet + follower_fqn(rid)
        want.append(('subscription', robot_topic(rid, 'pose'), me))
        # advertised once its effort and estimate publishers have matched their readers
        want.append(('publisher', robot_topic(rid, 'cmd_vel'), me))
        want.append(('publisher', robot_topic(rid, 'wheel_effort'), me))
        for suffix in ('leader_estimate', 'leader_estimate_age'):
            want.append(('publisher', robot_topic(rid, suffix), me))
            for j in scn.neighbours_of(rid):
                want.append(('subscription', robot_topic(j, suffix), me))
        if scn.follower(rid).leader_link > 0:
            want.append(('subscription', LEADER_TOPIC, me))
    for node in self.clock_subscribers:
        want.append(('subscription', CLOCK_TOPIC, node))
    if self.wait_for_recorder:
        for topic in run_topics(scn):
            want.append(('subscription', topic, recorder))
    return want


def run_nodes(self: Any) -> list[str]:
    """Fully qualified names of the run's nodes and of the guests it waits for."""
    fleet = self.fleet
    return [f'{fleet}/{PLANT_NODE}', f'{fleet}/{LEADER_NODE}', f'{fleet}/{RECORDER_NODE}',
            *(fleet + follower_fqn(i) for i in self.ids), *self.clock_subscribers]


def missing_endpoints(self: Any) -> list[str]:
    """Describe the expected endpoints not (yet) in the ROS graph."""
    seen: dict[tuple[str, str], set[str]] = {}
    missing = []
    for kind, topic, node in self.expected_endpoints():
        topic = self.resolved(topic)
        key = (kind, topic)
        if key not in seen:
            infos = (self.get_subscriptions_info_by_topic(topic) if kind == 'subscription'
                     else self.get_publishers_info_by_topic(topic))
            seen[key] = {fqn(info.node_name, info.node_namespace) for info in infos}
        if node not in seen[key]:
            missing.append(f'{kind} of node {node!r} on {topic}'
                           + (NAMELESS_NOTE if has_nameless(seen[key]) else ''))
    # the leader's reliable /clock reader (not its best-effort ones) says it has matched
    leader = f'{self.fleet}/{LEADER_NODE}'
    if not missing and self.wait_for_leader_match and self.readers_present(
            self.resolved(CLOCK_TOPIC), [leader], reliable=True):
        missing.append(f'reliable subscription of node {leader!r} on {CLOCK_TOPIC}')
    if not missing:
        pubs = [self._clock_pub, *self._pose_pubs]
        if self.wait_for_recorder:
            pubs += [*self._truth_pubs, *self._disturbance_pubs]
        missing += [f'{pub.topic_name}: {n} reader(s) not matched yet'
                    for pub in pubs if (n := self.unmatched(pub))]
    return missing
