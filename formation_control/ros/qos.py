"""Every QoS profile of the package, and the rules that derive one from what is offered.

- :func:`stream_qos`: the publishers of the per-step topics (poses, efforts, estimates, ...);
- :func:`input_qos`: every node's input subscriptions (volatile: any publisher matches),
  keep last :func:`step_input_depth` (every step in lockstep, the newest in realtime);
- :func:`clock_qos`: the plant's /clock publisher; :func:`clock_best_effort_qos`: a /clock
  reader as rclpy's TimeSource (best effort, depth 1);
- :func:`estimate_qos`: the leader estimates (``stream_qos``, or best effort);
  :func:`estimate_input_qos` their readers;
- :func:`compatible`: whether a writer's and a reader's profiles match (what the run's
  nodes check before step 0: every compatible reader on the graph matched);
- :func:`scenario_qos`: /formation/scenario (latched);
- :func:`diagnostics_qos`: /diagnostics;
- :func:`latest_qos`: a reader that only wants the newest sample (the markers node);
- :func:`subscription_qos`: a recorder's subscription matching every offered profile
  (rosbag2's rule); :func:`replay_qos`: a replayed topic's publisher serving every reader
  its recorded publishers served;
- :func:`bag_qos`: an rclpy profile as the typed ``rosbags`` value a bag stores.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from formation_control.ros.names import NS_PER_S

#: History depth of the per-step topics: enough for a reader a hundred steps behind.
STREAM_DEPTH = 100
#: Keep-last depth of a realtime node's step inputs: the newest 0.1 s at 100 Hz. A node that
#: falls behind then works through at most this many old samples per input, not a second
#: of them: with 100, an overloaded follower's executor queue grew until `ros2 param get`
#: took 21-32 s (eight CPU hogs beside a realtime run; 9-10 s with 10 or 1, which is the
#: CLI's own start-up under that load). 10, not 1: a sample another publisher slips in
#: (`ros2 topic pub`) is still taken, and counted, by a node that is a few steps behind.
REALTIME_INPUT_DEPTH = 10
#: History depth of a recorder's readers: nobody waits for a recorder, so it may lag more.
RECORDER_DEPTH = 2000
#: Keep-last depth of a replay publisher unless the bag recorded a deeper one.
REPLAY_MIN_DEPTH = 100


def stream_qos(depth: int = STREAM_DEPTH) -> QoSProfile:
    """QoS of every per-step publisher: reliable, keep last ``depth``, transient local.

    Transient local for late readers that want history (a recorder, ``ros2 topic echo
    --qos-durability transient_local``); the run's own inputs are volatile
    (:func:`input_qos`): step 0 is guaranteed by waiting until every writer has matched
    its readers, not by history.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def input_qos(depth: int = STREAM_DEPTH) -> QoSProfile:
    """QoS of every input subscription: reliable, keep last ``depth``, volatile.

    Volatile so that any reliable publisher matches (``ros2 topic pub`` with its default
    QoS, a transient-local one too); reliable so that nothing of the run is lost.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def step_input_depth(mode: str) -> int:
    """Return the keep-last depth of a node's step inputs in ``mode``.

    Lockstep: every step (:data:`STREAM_DEPTH`); realtime: the newest
    (:data:`REALTIME_INPUT_DEPTH`).
    """
    return STREAM_DEPTH if mode == 'lockstep' else REALTIME_INPUT_DEPTH


def clock_qos() -> QoSProfile:
    """QoS of the plant's /clock publisher: reliable, keep last 100, volatile.

    Volatile like rosbag2's player and rclcpp's ``ClockQoS`` (a late reader gets no stale
    ticks); reliable, which also serves their best-effort readers (rclpy's TimeSource
    subscribes best effort, depth 1), because the leader's lockstep needs every tick.
    """
    return input_qos()


def clock_best_effort_qos(depth: int = 1) -> QoSProfile:
    """QoS of a /clock reader as rclpy's TimeSource's: best effort, volatile, keep last 1.

    It also matches a best-effort /clock publisher (``ros2 bag play --clock``).
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def compatible(writer: Any, reader: Any) -> bool:
    """Whether a writer's and a reader's profiles match (reliability and durability).

    A best-effort writer serves no reliable reader, a volatile writer no transient-local
    reader; every other pair matches (the other policies are left at their defaults).
    """
    if (reader.reliability == ReliabilityPolicy.RELIABLE
            and writer.reliability != ReliabilityPolicy.RELIABLE):
        return False
    return not (reader.durability == DurabilityPolicy.TRANSIENT_LOCAL
                and writer.durability != DurabilityPolicy.TRANSIENT_LOCAL)


def estimate_qos(reliability: str = 'reliable', depth: int = STREAM_DEPTH) -> QoSProfile:
    """QoS of the /robot_i/leader_estimate topics: :func:`stream_qos`, or best effort.

    Best effort (a user's choice for a lossy radio link) is volatile as well: a
    best-effort writer does not repair, so there is no history worth keeping.
    """
    if reliability == 'reliable':
        return stream_qos(depth)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def estimate_input_qos(reliability: str = 'reliable', depth: int = STREAM_DEPTH
                       ) -> QoSProfile:
    """QoS of a follower's subscriptions to its neighbours' leader estimates."""
    if reliability == 'reliable':
        return input_qos(depth)
    return estimate_qos(reliability, depth)


def scenario_qos() -> QoSProfile:
    """QoS of /formation/scenario: latched (reliable, transient local, depth 1)."""
    return stream_qos(depth=1)


def diagnostics_qos() -> QoSProfile:
    """QoS of /diagnostics: reliable, keep last 5, transient local.

    Transient local so that a monitor that joins late still gets each node's last status
    (a node that refused its configuration has exited by then); it also matches the usual
    volatile readers (diagnostic_aggregator, rqt_robot_monitor).
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def latest_qos() -> QoSProfile:
    """QoS of a reader that only wants the newest sample: best effort, volatile, depth 1."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def subscription_qos(offered: Sequence[Any], depth: int = RECORDER_DEPTH) -> QoSProfile:
    """Return the QoS that matches every offered profile and loses the least (rosbag2's).

    Reliable if every publisher offers reliable (else best effort), transient local if
    every one offers it (else volatile), keep last ``depth``.
    """
    reliable = bool(offered) and all(
        q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


@dataclass(frozen=True)
class TopicQos:
    """The QoS a replay publisher offers: what the recorded publishers offered, merged."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = REPLAY_MIN_DEPTH

    def profile(self) -> QoSProfile:
        """Return the rclpy profile of these choices (keep last ``depth``)."""
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.depth,
            reliability=(ReliabilityPolicy.RELIABLE if self.reliable
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if self.transient_local
                        else DurabilityPolicy.VOLATILE))


def replay_qos(offered: Iterable[Qos]) -> TopicQos:
    """Merge recorded ``rosbags`` Qos profiles into one that every recorded reader matches.

    Reliable if any recorded publisher was (a reliable writer also serves best-effort
    readers), transient local likewise, depth the deepest recorded (at least
    REPLAY_MIN_DEPTH: discovered profiles record depth 0). No profile: reliable, volatile.
    """
    offered = list(offered)
    if not offered:
        return TopicQos()
    return TopicQos(
        reliable=any(q.reliability == QosReliability.RELIABLE for q in offered),
        transient_local=any(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered),
        depth=max([REPLAY_MIN_DEPTH, *(int(q.depth) for q in offered)]))


def _bag_time(duration: Duration) -> QosTime:
    """``{sec, nsec}`` of an rclpy Duration (infinite: INT64_MAX ns, as rosbag2 writes)."""
    sec, nsec = divmod(int(duration.nanoseconds), NS_PER_S)
    return QosTime(sec, nsec)


def bag_qos(qos: QoSProfile) -> Qos:
    """Return one rclpy QoS profile as the ``rosbags`` Qos a bag's metadata stores.

    Discovered endpoints do not carry history and depth over DDS: rclpy reports
    ``unknown``/0 for them and rosbag2 stores exactly that, so this does too.
    """
    return Qos(
        history=QosHistory[HistoryPolicy(qos.history).name],
        depth=int(qos.depth),
        reliability=QosReliability[ReliabilityPolicy(qos.reliability).name],
        durability=QosDurability[DurabilityPolicy(qos.durability).name],
        deadline=_bag_time(qos.deadline),
        lifespan=_bag_time(qos.lifespan),
        liveliness=QosLiveliness[LivelinessPolicy(qos.liveliness).name],
        liveliness_lease_duration=_bag_time(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))
