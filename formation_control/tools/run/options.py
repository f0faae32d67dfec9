"""The options of ``formation-control run``: one frozen :class:`RunOptions`, validated once.

The command line becomes a ``RunOptions`` (:func:`add_arguments`, :meth:`RunOptions.
from_args`), with every default in the dataclass; :func:`prepare` loads the scenario and
checks what needs it (the fault file, the nodes named by ``--param``), and returns the
parameters of every node by fully qualified name, which is what the run's generated
``--params-file`` holds and what ``formation-control params`` prints. A bad option raises
one ConfigError naming it.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation_control.core import config, limits
from formation_control.core.config import ConfigError, parse_yaml
from formation_control.core.faults import load_faults
from formation_control.core.params import Scenario, load_scenario
from formation_control.ros.names import (
    EXECUTORS,
    LEADER_NODE,
    MAX_DOMAIN_ID,
    MODES,
    PLANT_NODE,
    RECORDER_NODE,
    RELIABILITIES,
    STORAGES,
    follower_fqn,
    normalise_namespace,
)
from formation_control.ros.share import default_config

#: Node parameters by fully qualified node name, each ``{'ros__parameters': {...}}``.
NodeParameters = dict[str, dict[str, Any]]


#: ``--discovery-server`` given alone: the run starts a server of its own.
START_SERVER = 'start'


def check_server_address(address: str) -> None:
    """Refuse a ``--discovery-server`` that is not HOST:PORT (ConfigError)."""
    host, _, port = config.string(address, '--discovery-server').rpartition(':')
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError('--discovery-server', f'expected HOST:PORT (PORT in 1..65535), '
                          f'got {address[:80]!r}')


@dataclass(frozen=True)
class RunOptions:
    """Every option of ``formation-control run``, with its default."""

    config: Path = field(default_factory=default_config)   # the scenario YAML
    mode: str = 'lockstep'
    duration: float | None = None            # simulated seconds (None: the scenario's)
    record: Path | None = None               # DIR: bag in DIR/bag, metrics, figures
    storage: str = 'mcap'
    domain_id: int | None = None             # None: the orchestrator picks one
    single_process: bool = False
    network: bool = False
    graph_timeout: float = 60.0              # wall seconds the plant waits before step 0
    executor: str = 'events'
    figures: bool = True                     # with record: also the figures
    log_dir: Path | None = None
    faults: Path | None = None               # network fault file
    estimate_qos: str = 'reliable'
    leader_silence: tuple[float, float] | None = None     # sim seconds [start, end)
    neighbour_timeout: float | None = None   # None: the follower's default
    follower_timeout: float | None = None    # None: the plant's default
    stall_timeout: float | None = None       # None: the nodes' default
    allow_nodes: tuple[str, ...] = ()        # foreign nodes that may share the domain
    params: tuple[tuple[str, str, Any], ...] = ()         # (node, name, value) of --param
    node_prefix: str | None = None           # command before every node's, {name} replaced
    namespace: str = ''                      # the fleet's namespace ('': the root), /NS
    secure: Path | None = None               # SROS2 keystore: security enabled, enforced
    discovery_server: str | None = None      # 'start': a server of the run's; or HOST:PORT

    def __post_init__(self) -> None:
        """Check every option that does not need the scenario (ConfigError naming it)."""
        config.choice(self.mode, MODES, '--mode')
        try:
            object.__setattr__(self, 'namespace',
                               normalise_namespace(config.string(self.namespace, '--namespace')))
        except ValueError as exc:
            raise ConfigError('--namespace', str(exc)) from None
        config.choice(self.storage, STORAGES, '--storage')
        config.choice(self.executor, EXECUTORS, '--executor')
        config.choice(self.estimate_qos, RELIABILITIES, '--estimate-qos')
        if self.duration is not None:
            config.positive(self.duration, '--duration')
        if self.domain_id is not None:
            config.integer(self.domain_id, '--domain-id', 0, MAX_DOMAIN_ID)
        for name in ('graph_timeout', 'neighbour_timeout', 'follower_timeout', 'stall_timeout'):
            value = getattr(self, name)
            if value is not None:
                config.positive(value, f'--{name.replace("_", "-")}')
                config.number(value, f'--{name.replace("_", "-")}', hi=limits.MAX_TIMEOUT_S)
        if self.discovery_server not in (None, START_SERVER):
            check_server_address(self.discovery_server)
        if self.leader_silence is not None:
            start, end = self.leader_silence
            if not 0 <= start < end < float('inf'):
                raise ConfigError('--leader-silence', f'expected 0 <= START < END, got '
                                  f'{start}:{end}')

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RunOptions:
        """Build the options from a command line parsed by :func:`add_arguments`."""
        return cls(
            config=Path(args.config) if args.config is not None else default_config(),
            mode=args.mode, duration=args.duration,
            record=Path(args.record) if args.record is not None else None,
            storage=args.storage, domain_id=args.domain_id, single_process=args.single_process,
            network=args.network, graph_timeout=args.graph_timeout, executor=args.executor,
            figures=not args.no_figures,
            log_dir=Path(args.log_dir) if args.log_dir is not None else None,
            faults=Path(args.faults) if args.faults is not None else None,
            estimate_qos=args.estimate_qos,
            leader_silence=parse_leader_silence(args.leader_silence),
            neighbour_timeout=args.neighbour_timeout, follower_timeout=args.follower_timeout,
            stall_timeout=args.stall_timeout, allow_nodes=tuple(args.allow_node),
            params=tuple(parse_param(text) for text in args.param),
            node_prefix=args.node_prefix, namespace=args.namespace or '',
            secure=Path(args.secure) if args.secure is not None else None,
            discovery_server=args.discovery_server)

    def replace(self, **changes: Any) -> RunOptions:
        """Return a copy with some options changed (checked again)."""
        return dataclasses.replace(self, **changes)

    @property
    def bag_path(self) -> Path | None:
        """Where the run's bag goes (``DIR/bag`` of ``--record DIR``), or None."""
        return self.record.resolve() / 'bag' if self.record is not None else None


_DEFAULTS = RunOptions.__dataclass_fields__


def _default(name: str) -> Any:
    return _DEFAULTS[name].default


def parse_leader_silence(text: str | None) -> tuple[float, float] | None:
    """Parse ``--leader-silence START:END`` (sim seconds); ConfigError if malformed."""
    if text is None:
        return None
    try:
        start, end = (float(x) for x in str(text).split(':'))
    except ValueError:
        raise ConfigError('--leader-silence', f'expected START:END in sim seconds, got '
                          f'{text!r}') from None
    if not (0 <= start < end) or end == float('inf'):
        raise ConfigError('--leader-silence', f'expected 0 <= START < END, got {text!r}')
    return start, end


def parse_param(text: str) -> tuple[str, str, Any]:
    """Parse one ``--param NODE:NAME=VALUE`` (VALUE in YAML, else the text itself)."""
    node, sep, rest = str(text).partition(':')
    name, eq, value = rest.partition('=')
    if not sep or not eq or not node or not name:
        raise ConfigError('--param', f'expected NODE:NAME=VALUE, got {text!r}')
    try:
        parsed = parse_yaml(value, '--param')
    except ConfigError:
        parsed = value
    return node, name, parsed


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``formation-control run`` to ``parser`` (defaults: RunOptions)."""
    parser.add_argument('--config', type=Path, default=None,
                        help='scenario YAML file (default: the paper scenario, '
                        'config/paper.yaml)')
    parser.add_argument('--mode', choices=MODES, default=_default('mode'),
                        help='lockstep: deterministic, equals the in-process engine; '
                        'realtime: paced by the wall clock (default: %(default)s)')
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated seconds to run (default: the scenario\'s duration)')
    parser.add_argument('--record', type=Path, default=None, metavar='DIR',
                        help='record every topic to DIR/bag, then write DIR/metrics.json '
                        'and DIR/figures/')
    parser.add_argument('--storage', choices=STORAGES, default=_default('storage'),
                        help='bag storage (default: %(default)s)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID of the run; refused when other ROS nodes live '
                        'on it (in its namespace) or another run uses it (default: a free '
                        'one, locked against concurrent runs)')
    parser.add_argument('--allow-node', action='append', default=[], metavar='NODE',
                        help='a node (fully qualified name, e.g. /monitor) that may already '
                        'live on the domain; repeatable (the nodes of plant:'
                        'wait_for_clock_subscribers are allowed too)')
    parser.add_argument('--namespace', default=None, metavar='NS',
                        help='run the whole fleet under the namespace NS: its nodes, topics '
                        'and /clock (NS/clock); /diagnostics stays global (default: none)')
    parser.add_argument('--secure', default=None, metavar='KEYSTORE',
                        help='DDS Security (SROS2): every node with ROS_SECURITY_KEYSTORE='
                        'KEYSTORE, ROS_SECURITY_ENABLE=true, ROS_SECURITY_STRATEGY=Enforce; '
                        'refused when the loaded Fast DDS has no security plugins')
    parser.add_argument('--discovery-server', nargs='?', const=START_SERVER, default=None,
                        metavar='HOST:PORT',
                        help='discovery through Fast DDS\'s discovery server instead of '
                        'multicast: alone, start fast-discovery-server for this run (on '
                        '127.0.0.1; every interface with --network); HOST:PORT: use that '
                        'running server (a multi-host team)')
    parser.add_argument('--single-process', action='store_true',
                        help='run all nodes in one process on one executor (for large N)')
    parser.add_argument('--network', action='store_true',
                        help='let DDS discovery leave this host (default: localhost only)')
    parser.add_argument('--graph-timeout', type=float, default=_default('graph_timeout'),
                        help='wall seconds the plant waits for every node before step 0 '
                        '(default: %(default)s)')
    parser.add_argument('--executor', choices=EXECUTORS, default=_default('executor'),
                        help='rclpy executor of every process (default: %(default)s)')
    parser.add_argument('--no-figures', action='store_true',
                        help='with --record: skip the figures (metrics only)')
    parser.add_argument('--log-dir', type=Path, default=None,
                        help='where process output and ROS logs go (default: DIR/logs with '
                        '--record, else a new directory under $ROS_LOG_DIR or /tmp)')
    faults = parser.add_argument_group('faults and robustness')
    faults.add_argument('--faults', type=Path, default=None, metavar='FILE',
                        help='network faults applied to what each follower receives: per '
                        'link drop, delay, noise, partitions (YAML; see README "Faults and '
                        'diagnostics")')
    faults.add_argument('--estimate-qos', choices=RELIABILITIES,
                        default=_default('estimate_qos'),
                        help='QoS reliability of the /robot_i/leader_estimate topics '
                        '(default: %(default)s)')
    faults.add_argument('--leader-silence', default=None, metavar='START:END',
                        help='fault injection: the leader publishes nothing from START to '
                        'END (sim seconds)')
    faults.add_argument('--neighbour-timeout', type=float, default=None, metavar='S',
                        help='lockstep: wall seconds after which a follower stops waiting '
                        'for a silent neighbour or leader (default: the node\'s, 1.0)')
    faults.add_argument('--follower-timeout', type=float, default=None, metavar='S',
                        help='lockstep: wall seconds after which the plant stops waiting '
                        'for a silent follower (default: the node\'s, 2.0)')
    faults.add_argument('--stall-timeout', type=float, default=None, metavar='S',
                        help='wall seconds without a step after which every node ends the '
                        'run with an error (default: the nodes\', 6.0)')
    faults.add_argument('--param', action='append', default=[], metavar='NODE:NAME=VALUE',
                        help='set a node parameter (NODE: plant, leader, recorder, '
                        'follower_<id> or a node name such as /robot_2/follower; VALUE in '
                        'YAML); repeatable')
    faults.add_argument('--node-prefix', default=None, metavar='CMD',
                        help='command prefix of every node process, {name} replaced by the '
                        'process name (e.g. "taskset -c 1", "ip netns exec ns_{name}")')


# -- what the options make ----------------------------------------------------------------


def run_scenario(options: RunOptions) -> Scenario:
    """Load and validate the scenario with the run's duration (ConfigError if bad)."""
    scn = load_scenario(options.config)
    if options.duration is not None:
        scn = scn.replace(scenario=dataclasses.replace(scn.scenario,
                                                       duration=options.duration))
    return scn


def _node_key(name: str, scn: Scenario) -> str:
    """Fully qualified node name of a ``--param`` target (process or node name)."""
    aliases = {name: f'/{name}' for name in (PLANT_NODE, LEADER_NODE, RECORDER_NODE)}
    aliases.update({f'follower_{i}': follower_fqn(i) for i in scn.robot_ids})
    known = set(aliases.values())
    key = aliases.get(name, name if name.startswith('/') else '/' + name)
    if key not in known:
        raise ConfigError('--param', f'no node {name!r} in this run; nodes are '
                          f'{sorted(aliases)} or {sorted(known)}')
    return key


def node_parameters(options: RunOptions, scn: Scenario) -> NodeParameters:
    """Parameters of every node of the run, by fully qualified node name (a params file)."""
    common = {'scenario': str(Path(options.config).resolve()), 'mode': options.mode}
    bag_path = options.bag_path
    params: dict[str, dict[str, Any]] = {
        f'/{PLANT_NODE}': {**common, 'duration': float(scn.scenario.duration),
                           'wait_for_recorder': bag_path is not None,
                           'graph_timeout': float(options.graph_timeout)},
        f'/{LEADER_NODE}': {**common, 'use_sim_time': True},
    }
    follower: dict[str, Any] = {}
    if options.faults is not None:
        follower['faults'] = str(Path(options.faults).resolve())
    if options.estimate_qos != _default('estimate_qos'):
        follower['estimate_reliability'] = options.estimate_qos
    if options.neighbour_timeout is not None:
        follower['neighbour_timeout'] = float(options.neighbour_timeout)
    if options.follower_timeout is not None:
        params[f'/{PLANT_NODE}']['follower_timeout'] = float(options.follower_timeout)
    if options.stall_timeout is not None:
        follower['stall_timeout'] = float(options.stall_timeout)
        for node in (PLANT_NODE, LEADER_NODE):
            params[f'/{node}']['stall_timeout'] = float(options.stall_timeout)
    if options.leader_silence is not None:
        start, end = options.leader_silence
        params[f'/{LEADER_NODE}'].update(silent_from=start, silent_until=end)
    for robot_id in scn.robot_ids:
        params[follower_fqn(robot_id)] = {**common, 'robot_id': robot_id,
                                          'use_sim_time': True, **follower}
    if bag_path is not None:
        params[f'/{RECORDER_NODE}'] = {**common, 'bag': str(bag_path),
                                       'storage': options.storage, 'use_sim_time': True}
    for node, name, value in options.params:
        key = _node_key(node, scn)
        if key not in params:
            raise ConfigError('--param', f'node {key} is not started in this run')
        params[key][name] = value
    return {options.namespace + name: {'ros__parameters': values}
            for name, values in params.items()}


def prepare(options: RunOptions, starting: bool = True) -> tuple[Scenario, NodeParameters]:
    """Check everything the run needs; return its scenario and its nodes' parameters.

    ``starting``: the processes are to be started here and now, so their number is checked
    against what this machine can start (``params`` only writes their parameters).
    """
    scn = run_scenario(options)
    if starting and not options.single_process:    # plant, leader, followers, recorder
        processes = 2 + len(scn.followers) + (options.record is not None)
        limits.check_processes(processes, len(scn.followers))
    if options.faults is not None:
        load_faults(options.faults, scn)
    return scn, node_parameters(options, scn)
