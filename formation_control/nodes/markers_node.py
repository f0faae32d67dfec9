"""Markers node: the formation as an RViz ``MarkerArray`` on /formation/markers.

Subscribes /formation/scenario (the plant's latched YAML: reliable, transient local),
/leader/state and, once the scenario is known, /robot_<i>/ground_truth of every follower
of it; publishes /formation/markers (visualization_msgs/MarkerArray, frame ``world``)
at most once per ``1 / publish_rate`` seconds of the messages' own stamps (sim time;
default 10 Hz): at the first message stamped at or after each multiple of it, so a paused
system publishes nothing and a fast lockstep run is not drawn at every step.
What is drawn (:func:`formation_markers`, pure, no ROS graph needed):

- ``leader``: an arrow at the leader's pose;
- ``robots``: an arrow per follower at its true pose, and ``labels`` with its name;
- ``slots``: a disc at each follower's slot, the leader's position minus its offset (eq 30),
  and ``slot_errors``: a line from each follower to its slot;
- ``edges``: the communication graph (a_ij > 0) as a LINE_LIST between followers, and
  ``leader_links`` (a_i0 > 0) from the leader to the followers that hear it.

A new scenario on /formation/scenario (another run) replaces the old one. Open
``config/formation.rviz`` in RViz2 to see it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from formation_control.core import config
from formation_control.core.angles import yaw_to_quaternion
from formation_control.core.config import ConfigError, parse_yaml
from formation_control.core.inputs import all_finite
from formation_control.core.params import Scenario, scenario_from_dict
from formation_control.ros import codec, parameters, runtime
from formation_control.ros.names import (
    FRAME_ID,
    LEADER_TOPIC,
    MARKERS_NODE,
    MARKERS_TOPIC,
    NS_PER_S,
    SCENARIO_TOPIC,
)
from formation_control.ros.node import FormationNode
from formation_control.ros.parameters import ParamSpec
from formation_control.ros.qos import latest_qos, scenario_qos

#: Default publishing rate [Hz of sim time].
PUBLISH_RATE_HZ = 10.0
PUBLISH_RATE = ParamSpec('publish_rate', PUBLISH_RATE_HZ, 'markers per second of sim time '
                         '(message stamps; may be set while running)', config.positive)
#: Every parameter of the markers node (``--help``).
PARAMETERS = (PUBLISH_RATE,)
SETTABLE = {PUBLISH_RATE.name: PUBLISH_RATE}
#: A stamp this much older than the last drawn one means time went back (new run) [ns].
TIME_JUMP_NS = NS_PER_S

NS_LEADER = 'leader'
NS_ROBOTS = 'robots'
NS_LABELS = 'labels'
NS_SLOTS = 'slots'
NS_SLOT_ERRORS = 'slot_errors'
NS_EDGES = 'edges'
NS_LEADER_LINKS = 'leader_links'

ARROW_LENGTH_M = 0.8
ARROW_WIDTH_M = 0.2
SLOT_DIAMETER_M = 0.5
LINE_WIDTH_M = 0.05
LABEL_HEIGHT_M = 0.35

LEADER_COLOUR = (0.9, 0.2, 0.2, 1.0)
ROBOT_COLOUR = (0.2, 0.45, 1.0, 1.0)
SLOT_COLOUR = (0.2, 0.8, 0.3, 0.45)
SLOT_ERROR_COLOUR = (0.95, 0.8, 0.1, 0.9)
EDGE_COLOUR = (0.7, 0.7, 0.7, 0.8)
LEADER_LINK_COLOUR = (1.0, 0.55, 0.1, 0.9)
LABEL_COLOUR = (1.0, 1.0, 1.0, 1.0)

Pose2D = Sequence[float]     # x, y, theta (more values are ignored)


def parameters_of_markers(publish_rate: float = PUBLISH_RATE_HZ) -> dict[str, Any]:
    """Return the markers node's parameters as a params-file section (``ros__parameters``)."""
    return {'use_sim_time': True, 'publish_rate': float(publish_rate)}


def rate_period_ns(rate: float) -> int:
    """Sim nanoseconds between two drawings at ``rate`` [Hz]."""
    return max(1, round(NS_PER_S / rate))


def _colour(rgba: tuple[float, float, float, float]) -> ColorRGBA:
    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _stamp(stamp_ns: int) -> Time:
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def _marker(ns: str, marker_id: int, kind: int, stamp: Time, frame_id: str,
            rgba: tuple[float, float, float, float]) -> Marker:
    marker = Marker(ns=ns, id=int(marker_id), type=kind, action=Marker.ADD)
    marker.header.stamp = stamp
    marker.header.frame_id = frame_id
    marker.color = _colour(rgba)
    marker.pose.orientation.w = 1.0
    marker.frame_locked = False
    return marker


def _arrow(ns: str, marker_id: int, pose: Pose2D, stamp: Time, frame_id: str,
           rgba: tuple[float, float, float, float]) -> Marker:
    marker = _marker(ns, marker_id, Marker.ARROW, stamp, frame_id, rgba)
    marker.pose.position.x, marker.pose.position.y = float(pose[0]), float(pose[1])
    qz, qw = yaw_to_quaternion(float(pose[2]))
    marker.pose.orientation.z, marker.pose.orientation.w = float(qz), float(qw)
    marker.scale.x, marker.scale.y, marker.scale.z = ARROW_LENGTH_M, ARROW_WIDTH_M, ARROW_WIDTH_M
    return marker


def _lines(ns: str, segments: list[tuple[Pose2D, Pose2D]], stamp: Time, frame_id: str,
           rgba: tuple[float, float, float, float]) -> Marker:
    """Return a LINE_LIST of segments; a DELETE when there is none (RViz refuses empty)."""
    marker = _marker(ns, 0, Marker.LINE_LIST, stamp, frame_id, rgba)
    if not segments:
        marker.action = Marker.DELETE
        return marker
    marker.scale.x = LINE_WIDTH_M
    marker.points = [Point(x=float(p[0]), y=float(p[1]), z=0.0)
                     for segment in segments for p in segment]
    return marker


def slot_of(scn: Scenario, robot_id: int, leader: Pose2D) -> tuple[float, float]:
    """Position of follower ``robot_id``'s slot: leader position minus its offset (eq 30).

    An offset in the leader's frame (``offset_frame: leader``) turns with the leader's heading.
    """
    spec = scn.follower(robot_id)
    x, y = float(leader[0]), float(leader[1])
    dx, dy = float(spec.offset[0]), float(spec.offset[1])
    if spec.offset_frame == 'leader':
        c, s = math.cos(float(leader[2])), math.sin(float(leader[2]))
        dx, dy = c * dx - s * dy, s * dx + c * dy
    return x - dx, y - dy


def formation_markers(scn: Scenario, leader: Pose2D | None, robots: Mapping[int, Pose2D],
                      stamp_ns: int, frame_id: str = FRAME_ID) -> MarkerArray:
    """Build the formation's markers from the leader's and the robots' poses.

    ``leader`` (or None if not known yet) and ``robots`` (robot id -> pose; robots not in
    it are not drawn) are ``(x, y, theta)`` in ``frame_id``. Marker ids are the robot ids
    within the namespaces NS_*, so each marker replaces its previous version in RViz.
    """
    stamp = _stamp(stamp_ns)
    markers: list[Marker] = []
    if leader is not None:
        markers.append(_arrow(NS_LEADER, 0, leader, stamp, frame_id, LEADER_COLOUR))
    slot_errors = []
    for spec in scn.followers:
        pose = robots.get(spec.id)
        if pose is not None:
            markers.append(_arrow(NS_ROBOTS, spec.id, pose, stamp, frame_id, ROBOT_COLOUR))
            label = _marker(NS_LABELS, spec.id, Marker.TEXT_VIEW_FACING, stamp, frame_id,
                            LABEL_COLOUR)
            label.pose.position.x, label.pose.position.y = float(pose[0]), float(pose[1])
            label.pose.position.z = 0.5
            label.scale.z = LABEL_HEIGHT_M
            label.text = f'robot_{spec.id}'
            markers.append(label)
        if leader is not None:
            slot = slot_of(scn, spec.id, leader)
            disc = _marker(NS_SLOTS, spec.id, Marker.CYLINDER, stamp, frame_id, SLOT_COLOUR)
            disc.pose.position.x, disc.pose.position.y = slot
            disc.scale.x = disc.scale.y = SLOT_DIAMETER_M
            disc.scale.z = 0.02
            markers.append(disc)
            if pose is not None:
                slot_errors.append((pose, slot))
    edges = []
    ids = scn.robot_ids
    for a, i in enumerate(ids):
        neighbours = scn.neighbours_of(i)
        for j in ids[a + 1:]:
            if j in neighbours and i in robots and j in robots:
                edges.append((robots[i], robots[j]))
    links = [(leader, robots[spec.id]) for spec in scn.followers
             if leader is not None and spec.leader_link > 0 and spec.id in robots]
    markers.append(_lines(NS_EDGES, edges, stamp, frame_id, EDGE_COLOUR))
    markers.append(_lines(NS_LEADER_LINKS, links, stamp, frame_id, LEADER_LINK_COLOUR))
    markers.append(_lines(NS_SLOT_ERRORS, slot_errors, stamp, frame_id, SLOT_ERROR_COLOUR))
    return MarkerArray(markers=markers)


class MarkersNode(FormationNode):
    """Draw the formation of whatever scenario the plant announces."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the parameters; subscribe to the scenario and the leader."""
        super().__init__(MARKERS_NODE, **kwargs)
        self.default_use_sim_time(True)
        rate = self.declare(PUBLISH_RATE)
        self.period_ns = rate_period_ns(rate)
        self.scn: Scenario | None = None
        self._scenario_text: str | None = None
        self.leader: Pose2D | None = None
        self.robots: dict[int, Pose2D] = {}
        self.next_publish_ns = 0
        self.published = 0
        self._robot_subscriptions: list[Any] = []
        self._pub = self.create_publisher(MarkerArray, self.topic(MARKERS_TOPIC), 10)
        self.create_subscription(String, self.topic(SCENARIO_TOPIC), self._on_scenario,
                                 scenario_qos())
        self.create_subscription(Odometry, self.topic(LEADER_TOPIC), self._on_leader, latest_qos(),
                                 raw=True)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.get_logger().info(f'drawing the formation on {MARKERS_TOPIC} at {rate:g} Hz of '
                               f'sim time once {SCENARIO_TOPIC} arrives')

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        return parameters.verdict(lambda: parameters.check_changes(SETTABLE, params))

    def _apply_parameters(self, params: list[Parameter]) -> None:
        """Post-set: the new rate from the next drawing on (its multiples of 1 / rate)."""
        rate = parameters.check_changes(SETTABLE, params).get(PUBLISH_RATE.name)
        if rate is not None:
            self.period_ns = rate_period_ns(rate)
            if self.next_publish_ns:
                # the next multiple of the new period after the last drawing
                last = self.next_publish_ns - 1
                self.next_publish_ns = (last // self.period_ns + 1) * self.period_ns
            self.get_logger().info(f'publish_rate set to {rate:g} Hz of sim time')

    def _on_scenario(self, msg: String) -> None:
        if msg.data == self._scenario_text:
            return
        try:
            scn = scenario_from_dict(parse_yaml(msg.data, SCENARIO_TOPIC))
        except ConfigError as exc:
            self.get_logger().error(f'ignoring an invalid {SCENARIO_TOPIC}: {exc}')
            return
        for sub in self._robot_subscriptions:
            self.destroy_subscription(sub)
        self._scenario_text, self.scn = msg.data, scn
        self.robots = {}
        self.next_publish_ns = 0
        self._robot_subscriptions = [
            self.create_subscription(
                Odometry, self.robot_topic(rid, 'ground_truth'),
                lambda data, rid=rid: self._on_truth(rid, data), latest_qos(), raw=True)
            for rid in scn.robot_ids]
        self.get_logger().info(f'scenario {scn.scenario.name}: {len(scn.robot_ids)} followers')

    def _decoded(self, data: bytes) -> tuple[int, Pose2D] | None:
        decoded = codec.decode_or_none(codec.decode_odometry, data)
        if decoded is None or not all_finite(decoded[1]):
            return None
        stamp, values = decoded
        return stamp, tuple(float(v) for v in values[:3])

    def _on_leader(self, data: bytes) -> None:
        decoded = self._decoded(data)
        if decoded is not None:
            self.leader = decoded[1]
            self._maybe_publish(decoded[0])

    def _on_truth(self, robot_id: int, data: bytes) -> None:
        decoded = self._decoded(data)
        if decoded is not None:
            self.robots[robot_id] = decoded[1]
            self._maybe_publish(decoded[0])

    def _maybe_publish(self, stamp_ns: int) -> None:
        if self.scn is None:
            return
        if stamp_ns < self.next_publish_ns - max(TIME_JUMP_NS, 10 * self.period_ns):
            self.next_publish_ns = 0            # time went back (a new run, a replay loop)
        if stamp_ns < self.next_publish_ns:
            return
        self._pub.publish(formation_markers(self.scn, self.leader, self.robots, stamp_ns))
        self.published += 1
        self.next_publish_ns = (stamp_ns // self.period_ns + 1) * self.period_ns


def main(args: list[str] | None = None) -> int:
    """Run the markers node; return its exit status."""
    return runtime.run_node(MarkersNode, args, MARKERS_NODE, usage=lambda: parameters.usage(
        'markers_node', MARKERS_NODE, __doc__, PARAMETERS))


if __name__ == '__main__':
    raise SystemExit(main())
