"""The base class of the package's nodes: parameters, raw topics, an exit status, wind-down."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.time import Time
from rclpy.timer import Timer

from formation_control.core.params import Scenario
from formation_control.ros import names, parameters, shm_ports
from formation_control.ros.names import (
    EXIT_NAMELESS,
    EXIT_STALLED,
    GLOBAL_TOPICS,
    NAMELESS_NOTE,
    NS_PER_S,
    fleet_of,
    fqn,
    has_nameless,
)
from formation_control.ros.parameters import ParamSpec
from formation_control.ros.qos import STREAM_DEPTH, compatible, input_qos, stream_qos

#: ``(publisher, nodes)``: the nodes (fully qualified names) expected to read a publisher.
Reader = tuple[Publisher, list[str]]
#: Wall seconds an endpoint a node waits for before step 0 may stay missing while its topic
#: has endpoints without a node name. rmw names an endpoint from its participant's
#: ``ros_discovery_info``, which comes within milliseconds of the endpoint; one still
#: nameless after this long means this process's reader of those names hears nothing
#: (README "Failures at run time": a shared-memory port lost to another process), and only
#: a new participant, a new process, gets them: the node ends with EXIT_NAMELESS and the
#: orchestrator starts it again.
NAMELESS_TIMEOUT_S = 10.0


class FormationNode(Node):
    """Base of the package's nodes: checked parameters, an exit status, clean wind-down.

    ``exit_code`` stays None while the node runs; a node that finishes by itself (the
    plant at the end of the run) sets it, and the spin loop then stops. A node with
    ``drains_input`` (a recorder) takes what is still queued before it is closed.
    """

    drains_input = False
    #: Whether the node runs in a robot's namespace ``FLEET/robot_<id>`` (a follower).
    robot_namespace = False
    #: Every node constructed in this process, also one whose constructor then raised
    #: (:func:`~.runtime.run_nodes` destroys those, after reporting their ConfigError).
    created: list[FormationNode] = []

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        """Create the node (``kwargs`` go to ``rclpy.node.Node``)."""
        super().__init__(node_name, **kwargs)
        FormationNode.created.append(self)
        self.add_pre_set_parameters_callback(parameters.integers_as_doubles(self))
        self.exit_code: int | None = None
        self._flush_publishers: list[Publisher] = []
        self._progressed: float | None = None   # wall time of the last progress
        self._nameless_since: float | None = None  # wall time names began to be missing

    def destroy_node(self) -> None:
        """Destroy the node (and forget it in :attr:`created`)."""
        if self in FormationNode.created:
            FormationNode.created.remove(self)
        super().destroy_node()

    # -- parameters ---------------------------------------------------------------------------
    def declare(self, spec: ParamSpec) -> Any:
        """Declare a parameter and return its checked value (ConfigError if it is bad)."""
        return parameters.declare(self, spec)

    def declare_scenario(self) -> Scenario:
        """Declare ``scenario`` (required path); return the loaded, validated scenario."""
        return parameters.load_scenario_cached(self.declare(parameters.SCENARIO))

    def default_use_sim_time(self, enabled: bool) -> None:
        """Make ``enabled`` the default of ``use_sim_time`` unless it was given explicitly."""
        # rclpy declares use_sim_time itself (default false) before a subclass can; the
        # overrides from the command line, params file and constructor are kept here.
        overrides = getattr(self, '_parameter_overrides', {})
        if 'use_sim_time' not in overrides:
            self.set_parameters([Parameter('use_sim_time', value=enabled)])

    def clock_from_steps(self) -> None:
        """Let the steps this node takes set its sim time, not a /clock subscription of its own.

        With ``use_sim_time`` (true or false, as given) the node's ROS clock reads what it
        reads with rclpy's TimeSource, but :meth:`advance_clock` sets it from each step's
        stamp: the plant's /clock tick and the step input (a pose, a tick) carry the same
        time, and the TimeSource's /clock callback cost one more rclpy callback per step
        (0.2-0.5 ms of CPU). Also, a stranger's /clock can no longer move this node's time.
        """
        # the TimeSource keeps its use_sim_time parameter callback and its clock; detached,
        # it makes no /clock subscription (and drops one made from the overrides)
        self._time_source.detach_node()

    def advance_clock(self, t_ns: int) -> None:
        """Set the node's sim time to ``t_ns`` (see :meth:`clock_from_steps`)."""
        self.get_clock().set_ros_time_override(Time(nanoseconds=t_ns,
                                                    clock_type=ClockType.ROS_TIME))

    # -- names --------------------------------------------------------------------------------
    @property
    def fleet(self) -> str:
        """The fleet namespace this node belongs to (``''``: the root); see ``names.fleet_of``."""
        return fleet_of(self.get_namespace(), self.robot_namespace)

    def topic(self, name: str) -> str:
        """Return the name to create run topic ``name`` (as ``names`` has it) with.

        Relative to the node's namespace (``leader/state``; a follower's own topics by their
        suffix, ``pose``), so a fleet under a namespace keeps its topics in it; another
        robot's topics seen from a follower's robot namespace: under its fleet. The
        :data:`~.names.GLOBAL_TOPICS` as they are.
        """
        if name in GLOBAL_TOPICS:
            return name
        relative = name.lstrip('/')
        namespace = self.get_namespace().rstrip('/')
        if self.fleet == namespace:
            return relative
        own = namespace.rsplit('/', 1)[1] + '/'
        return relative[len(own):] if relative.startswith(own) else self.fleet + name

    def robot_topic(self, robot_id: int, suffix: str) -> str:
        """Return :meth:`topic` of robot ``robot_id``'s topic ``suffix`` (e.g. ``pose``)."""
        return self.topic(names.robot_topic(robot_id, suffix))

    def resolved(self, name: str) -> str:
        """Return the fully qualified name of run topic ``name`` in this fleet (remaps applied)."""
        return self.resolve_topic_name(self.topic(name))

    # -- entities -----------------------------------------------------------------------------
    def stream_publisher(self, msg_type: type, topic: str, qos: QoSProfile | None = None
                         ) -> Publisher:
        """Create a publisher with :func:`~.qos.stream_qos` (or ``qos``), flushed at the end."""
        # no QoS event handlers (incompatible-QoS warnings): each is one more entity for
        # the executor, measured 15% of a step with the SingleThreadedExecutor; every
        # endpoint of a run has the same QoS anyway
        pub = self.create_publisher(msg_type, topic, qos or stream_qos(STREAM_DEPTH),
                                    event_callbacks=PublisherEventCallbacks(
                                        use_default_callbacks=False))
        self._flush_publishers.append(pub)
        return pub

    def stream_subscription(self, msg_type: type, topic: str, callback: Callable[[bytes], None],
                            qos: QoSProfile | None = None) -> Subscription:
        """Create a raw subscription (the callback gets CDR bytes) with ``input_qos``."""
        return self.create_subscription(msg_type, topic, callback,
                                        qos or input_qos(STREAM_DEPTH), raw=True,
                                        event_callbacks=SubscriptionEventCallbacks(
                                            use_default_callbacks=False))

    # -- matching (before step 0) ------------------------------------------------------------
    def readers_present(self, topic: str, nodes: list[str], reliable: bool = False
                        ) -> list[str]:
        """Return those of ``nodes`` (fully qualified) without a subscription on ``topic``.

        ``reliable``: only a reliable subscription counts (not rclpy's best-effort
        TimeSource on /clock).
        """
        present = self._subscribers(topic, reliable)
        return [node for node in nodes if node not in present]

    def _subscribers(self, topic: str, reliable: bool = False) -> set[str]:
        """Fully qualified names of the nodes subscribed to ``topic`` (maybe nameless)."""
        return {fqn(info.node_name, info.node_namespace)
                for info in self.get_subscriptions_info_by_topic(topic)
                if not reliable or info.qos_profile.reliability == ReliabilityPolicy.RELIABLE}

    def unmatched(self, pub: Publisher) -> int:
        """Readers on the graph that ``pub`` serves (compatible QoS) but has not matched yet.

        A reliable volatile writer delivers a sample to the readers it has matched when it
        is written; so before step 0 every node waits until this is 0 for its step
        publishers (after the readers it expects are on the graph).
        """
        infos = self.get_subscriptions_info_by_topic(pub.topic_name)
        wanted = sum(1 for info in infos if compatible(pub.qos_profile, info.qos_profile))
        return max(0, wanted - pub.get_subscription_count())

    def unmatched_readers(self, readers: list[Reader]) -> list[str]:
        """Describe what is not matched yet of ``readers`` (publisher, nodes expected)."""
        missing = []
        for pub, nodes in readers:
            present = self._subscribers(pub.topic_name)
            absent = [node for node in nodes if node not in present]
            if absent:
                missing.append(f'{pub.topic_name} not subscribed by {", ".join(absent)}'
                               + (NAMELESS_NOTE if has_nameless(present) else ''))
            elif self.unmatched(pub):
                missing.append(f'{pub.topic_name}: {self.unmatched(pub)} reader(s) not matched')
        return missing

    def when_matched(self, readers: list[Reader], then: Callable[[], None],
                     period_s: float = 0.02) -> None:
        """Call ``then`` once, when every reader of ``readers`` is on the graph and matched."""
        def check() -> None:
            missing = self.unmatched_readers(readers)
            self.watch_names(missing)
            if not missing:
                timer.cancel()
                then()
            elif self.exit_code is not None:
                timer.cancel()
        timer = self.steady_timer(period_s, check)

    def watch_names(self, missing: list[str], now: float | None = None) -> None:
        """End the node with EXIT_NAMELESS once its graph has lacked node names too long.

        ``missing``: what it still waits for before step 0; those ending in
        ``NAMELESS_NOTE`` are missing while their topic has nameless endpoints. Once there
        have been such for :data:`NAMELESS_TIMEOUT_S` on end (wall time), one ERROR line.
        """
        nameless = [m for m in missing if m.endswith(NAMELESS_NOTE)]
        now = time.monotonic() if now is None else now
        if not nameless or self.exit_code is not None:
            self._nameless_since = None
        elif self._nameless_since is None:
            self._nameless_since = now
        elif now - self._nameless_since >= NAMELESS_TIMEOUT_S:
            self.get_logger().error(
                f'this process has heard no node names for {NAMELESS_TIMEOUT_S:g} s: '
                + '; '.join(m.removesuffix(NAMELESS_NOTE) for m in nameless)
                + ' (on the graph only without a node name: its reader of rmw\'s '
                'ros_discovery_info hears nothing, a new process would)'
                + shm_ports.lost_ports_note() + '; ending it so that it is started again')
            self.exit_code = EXIT_NAMELESS

    # -- progress -----------------------------------------------------------------------------
    def progressed(self) -> None:
        """Note progress (a step, a tick): the stall watch (:meth:`check_stall`) restarts."""
        self._progressed = time.monotonic()

    def check_stall(self, timeout: float, what: str) -> None:
        """End the node after ``timeout`` wall seconds without progress (once it has made some).

        One ERROR line (``what`` did not happen), exit status EXIT_STALLED.
        """
        if (self._progressed is not None and self.exit_code is None
                and time.monotonic() - self._progressed > timeout):
            self.get_logger().error(f'no progress: {what} for {timeout} s; ending the run')
            self.exit_code = EXIT_STALLED

    @staticmethod
    def read_at(pub: Publisher, k: int) -> bool:
        """Whether an inspection topic is published at step k.

        Over the first STREAM_DEPTH steps (the history a late transient-local reader gets),
        then only while something reads it (its matched count).
        """
        return k < STREAM_DEPTH or pub.get_subscription_count() > 0

    def steady_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        """Create a timer on the steady wall clock (not sim time)."""
        return self.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))

    # -- wind-down ----------------------------------------------------------------------------
    @property
    def pending_count(self) -> int:
        """A counter that still moves while a node drains its input (a recorder)."""
        return 0

    def flush(self, deadline: float) -> None:
        """Wait (until ``time.monotonic()`` reaches ``deadline``) until readers acked all."""
        if not self.context.ok():
            return
        for pub in self._flush_publishers:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            pub.wait_for_all_acked(Duration(nanoseconds=int(remaining * NS_PER_S)))

    def close(self) -> None:
        """Release what must be released before the process exits (e.g. close a bag)."""
