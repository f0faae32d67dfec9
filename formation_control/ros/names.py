"""Names and constants of the ROS side, importable without rclpy.

Topics (DESIGN.md topic table): standard messages only, per-robot namespaces
``/robot_<id>``, ``header.frame_id`` :data:`FRAME_ID`, every ``header.stamp`` the sim time
``t_k = k * period_ns`` of control step k in integer nanoseconds, so that
:func:`step_of` recovers k exactly. Also the node names, the choices of the command-line
options and node parameters, and the exit statuses of nodes and commands.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from formation_control.core.params import Scenario

# -- time -------------------------------------------------------------------------------------

NS_PER_S = 1_000_000_000


def period_ns(control_period: float) -> int:
    """Control period [s] in integer nanoseconds."""
    return round(control_period * NS_PER_S)


def step_of(t_ns: Any, period: int) -> Any:
    """Control step k of a stamp ``t_k = k * period`` [ns] (rounded; also on int arrays)."""
    return (t_ns + period // 2) // period


# -- frames -----------------------------------------------------------------------------------

FRAME_ID = 'world'
#: ``child_frame_id`` of /leader/state and of every leader estimate.
LEADER_CHILD_FRAME = 'leader'
#: Joint names of /robot_i/wheel_effort, in the order of the efforts [left, right].
WHEEL_NAMES = ('left_wheel', 'right_wheel')


def robot_frame(robot_id: int) -> str:
    """``child_frame_id`` of follower ``robot_id``'s state estimate and ground truth."""
    return f'robot_{int(robot_id)}'


def body_frame(robot_id: int) -> str:
    """Body frame of follower ``robot_id`` (REP 105): ``robot_<id>/base_link``.

    ``header.frame_id`` of its body-frame command, ``cmd_vel`` (v along x, omega about z).
    """
    return f'{robot_frame(robot_id)}/base_link'


# -- topics and their types -------------------------------------------------------------------

#: The run's topics by their names in a fleet at the root namespace (bags, the engine, the
#: README). A node creates each with :meth:`~formation_control.ros.node.FormationNode.topic`:
#: relative to its namespace, so that a fleet pushed under a namespace keeps them in it, but
#: for the :data:`GLOBAL_TOPICS`.
CLOCK_TOPIC = '/clock'
LEADER_TOPIC = '/leader/state'
SCENARIO_TOPIC = '/formation/scenario'
DIAGNOSTICS_TOPIC = '/diagnostics'
MARKERS_TOPIC = '/formation/markers'
#: Topics that stay global in a namespaced fleet: /clock (rclpy's time source subscribes it;
#: a fleet of its own remaps it, ``-r /clock:=FLEET/clock``) and /diagnostics (aggregators).
GLOBAL_TOPICS = (CLOCK_TOPIC, DIAGNOSTICS_TOPIC)

CLOCK = 'rosgraph_msgs/msg/Clock'
ODOMETRY = 'nav_msgs/msg/Odometry'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'
VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
STRING = 'std_msgs/msg/String'
TIME_REFERENCE = 'sensor_msgs/msg/TimeReference'

#: Per-robot topic suffix -> message type.
ROBOT_TOPIC_TYPES: dict[str, str] = {
    'leader_estimate': ODOMETRY,
    'leader_estimate_age': TIME_REFERENCE,
    'pose': POSE_STAMPED,
    'wheel_effort': JOINT_STATE,
    'cmd_vel': TWIST_STAMPED,
    'state_estimate': ODOMETRY,
    'disturbance_estimate': VECTOR3_STAMPED,
    'ground_truth': ODOMETRY,
    'disturbance': VECTOR3_STAMPED,
}

_ROBOT_TOPIC_RE = re.compile(r'^/robot_(\d+)/([A-Za-z0-9_]+)$')


def robot_topic(robot_id: int, suffix: str) -> str:
    """Return the topic name ``/robot_<id>/<suffix>``."""
    return f'/robot_{int(robot_id)}/{suffix}'


def estimate_topic(robot_id: int) -> str:
    """Topic of follower ``robot_id``'s leader estimate."""
    return robot_topic(robot_id, 'leader_estimate')


def estimate_age_topic(robot_id: int) -> str:
    """Topic of the information age of follower ``robot_id``'s leader estimate."""
    return robot_topic(robot_id, 'leader_estimate_age')


def parse_robot_topic(topic: str) -> tuple[int, str] | None:
    """``(robot id, suffix)`` of a topic ``/robot_<id>/<suffix>``, else None."""
    match = _ROBOT_TOPIC_RE.match(topic)
    return (int(match.group(1)), match.group(2)) if match else None


def run_topics(scn: Scenario) -> dict[str, str]:
    """Every topic of a run of ``scn`` -> its message type (what a recorder records)."""
    topics = {SCENARIO_TOPIC: STRING, CLOCK_TOPIC: CLOCK, LEADER_TOPIC: ODOMETRY}
    for robot_id in scn.robot_ids:
        for suffix, msgtype in ROBOT_TOPIC_TYPES.items():
            topics[robot_topic(robot_id, suffix)] = msgtype
    return topics


# -- nodes ------------------------------------------------------------------------------------

PLANT_NODE = 'plant'
LEADER_NODE = 'leader'
RECORDER_NODE = 'recorder'
FOLLOWER_NODE = 'follower'
MARKERS_NODE = 'markers'

#: Executables that ``ros2 run formation_control <name>`` starts (setup.py's entry points).
NODE_EXECUTABLES = ('leader_node', 'follower_node', 'plant_node', 'recorder_node',
                    'markers_node')
#: Python module of a node executable (``python -m``).
NODE_MODULE = 'formation_control.nodes.{}'

_NAMESPACE_RE = re.compile(r'^(?:/[^/]+)*/robot_(\d+)$')
_FOLLOWER_RE = re.compile(r'^/robot_(\d+)/' + FOLLOWER_NODE + '$')


def fqn(node_name: str, namespace: str) -> str:
    """Fully qualified node name of a name and a namespace."""
    return f'{namespace.rstrip("/")}/{node_name}'


def follower_namespace(robot_id: int) -> str:
    """Namespace of follower ``robot_id``'s node (the robot's namespace)."""
    return f'/robot_{int(robot_id)}'


def follower_fqn(robot_id: int) -> str:
    """Fully qualified node name of follower ``robot_id``: ``/robot_<id>/follower``."""
    return fqn(FOLLOWER_NODE, follower_namespace(robot_id))


def input_publishers(robot_ids: Iterable[int]) -> dict[str, str]:
    """Every input topic of a run -> the one node (fully qualified) that publishes it.

    Any other publisher of one of these topics is foreign: the nodes report it as an
    ERROR on /diagnostics, and ``formation-control graph`` lists it.
    """
    plant = '/' + PLANT_NODE
    out = {CLOCK_TOPIC: plant, SCENARIO_TOPIC: plant, LEADER_TOPIC: '/' + LEADER_NODE}
    for robot_id in robot_ids:
        out[estimate_topic(robot_id)] = follower_fqn(robot_id)
        out[estimate_age_topic(robot_id)] = follower_fqn(robot_id)
        out[robot_topic(robot_id, 'wheel_effort')] = follower_fqn(robot_id)
        out[robot_topic(robot_id, 'pose')] = plant
    return out


def robot_id_of_namespace(namespace: str) -> int | None:
    """Robot id of a namespace ``[FLEET]/robot_<id>``, else None."""
    match = _NAMESPACE_RE.match(namespace)
    return int(match.group(1)) if match else None


def fleet_of(namespace: str, robot_namespace: bool = False) -> str:
    """Fleet namespace of a node's namespace, without a trailing ``/`` (``''``: the root).

    A fleet is one run's nodes under one namespace: the plant, leader, markers and recorder
    in ``FLEET``, follower i in ``FLEET/robot_<i>`` (``robot_namespace``).
    """
    namespace = namespace.rstrip('/')
    if robot_namespace and robot_id_of_namespace(namespace) is not None:
        namespace = namespace.rsplit('/', 1)[0]
    return namespace


def normalise_namespace(namespace: str) -> str:
    """``/NS`` of a fleet namespace option (``NS``, ``/NS/``, ``''`` -> ``''``); checked."""
    parts = [p for p in namespace.strip().split('/') if p]
    for part in parts:
        if not re.fullmatch(r'[A-Za-z][A-Za-z0-9_]*', part) or '__' in part:
            raise ValueError(f'not a valid ROS namespace: {namespace!r} (parts are letters, '
                             'digits and single underscores, starting with a letter)')
    return ''.join(f'/{p}' for p in parts)


def robot_id_of_follower(node: str) -> int | None:
    """Robot id of a fully qualified follower node name ``/robot_<id>/follower``, else None."""
    match = _FOLLOWER_RE.match(node)
    return int(match.group(1)) if match else None


# -- choices ----------------------------------------------------------------------------------

#: Pacings of a run (``--mode``, node parameter ``mode``).
MODES = ('lockstep', 'realtime')
#: Bag storages (``--storage``).
STORAGES = ('mcap', 'sqlite3')
#: Reliability choices of the leader-estimate topics (``estimate_reliability``).
RELIABILITIES = ('reliable', 'best_effort')
#: Executors of a node process (``--executor``, environment :data:`EXECUTOR_ENV`).
EXECUTORS = ('events', 'single_threaded')
EXECUTOR_ENV = 'FORMATION_CONTROL_EXECUTOR'
#: Environment variable: wall seconds a node that refuses its configuration waits for a
#: /diagnostics reader (default ``health.CONFIG_ERROR_LINGER_S``).
CONFIG_ERROR_LINGER_ENV = 'FORMATION_CONTROL_CONFIG_ERROR_LINGER'
#: Highest ROS_DOMAIN_ID that Fast DDS's port mapping allows.
MAX_DOMAIN_ID = 232

# -- exit statuses ----------------------------------------------------------------------------

#: Finished or stopped cleanly.
EXIT_OK = 0
#: Failed (a node that crashed; a run in which a process did not end cleanly).
EXIT_FAILED = 1
#: Refused its configuration (nothing started).
EXIT_CONFIG = 2
#: The plant's ROS graph never became complete.
EXIT_GRAPH_TIMEOUT = 3
#: The run could not go on: no follower left, or no progress for ``stall_timeout``.
EXIT_STALLED = 4
#: The ROS domain is taken: other ROS nodes live on it, or another run of ours holds it.
EXIT_DOMAIN_BUSY = 5
#: Before step 0, the node's graph kept an endpoint it waits for without a node name: this
#: process hears no node names (see :data:`UNKNOWN_NODE_NAME`); started again, it does.
EXIT_NAMELESS = 6
#: Stopped by SIGINT / SIGTERM (a command).
EXIT_INTERRUPTED = 130

#: Prefix of the plant's one-line JSON summary on stdout (the orchestrator reads it).
SUMMARY_PREFIX = 'FORMATION_PLANT_SUMMARY '
#: Prefix of a follower's one-line JSON summary on stdout (what it left out, who was gone).
FOLLOWER_SUMMARY_PREFIX = 'FORMATION_FOLLOWER_SUMMARY '


#: What the ROS graph names an endpoint whose participant's node list (the
#: ``ros_discovery_info`` sample of rmw) has not arrived: DDS has discovered it, ROS cannot
#: tell whose it is.
UNKNOWN_NODE_NAME = '_NODE_NAME_UNKNOWN_'
#: Said of an expected endpoint that is missing while its topic has a nameless one.
NAMELESS_NOTE = (' (an endpoint on it has no node name yet: DDS discovered it but not '
                 "its participant's ros_discovery_info)")


def has_nameless(nodes: set[str]) -> bool:
    """Whether any of these fully qualified node names is the graph's unknown name."""
    return any(name.endswith('/' + UNKNOWN_NODE_NAME) for name in nodes)
