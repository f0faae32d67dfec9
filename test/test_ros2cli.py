"""The package under the real ros2 command line (ros2cli jazzy), as a ROS 2 user drives it.

Every node is started the way the README shows, ``ros2 run formation_control <node>
--ros-args --params-file FILE`` with FILE from ``formation-control params``; the README's
own ``ros2 run`` block is extracted (between its ``ros2-run-team`` markers) and run as it is
written. A running team on a path graph 1-2-3 (not complete, so that an extra edge would
show) is looked at with ``ros2 node list``, ``ros2 topic info -v``, ``ros2 topic echo
--once``, ``ros2 param get/set/dump`` and ``ros2 topic pub``.

Each behaviour issue 12 reported wrong (default-QoS ``ros2 topic pub``, /clock QoS, integer
gains, k1 = 1e9, one end of the silence window, parameters that did nothing, --help, the
spurious warning, namespaces, frames, sim time) has its test here, asserting the fix.

The ros2 command line comes from the ``ros2cli`` fixture (test/conftest.py,
test/ros2cli_support.py): ``--no-daemon`` everywhere, localhost discovery, a domain of the
test's own, every process reaped.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import pytest
import yaml
from dds_support import PAPER, graph_probe, next_domain_id, node_fqn, wait_for_endpoints
from ros2cli_support import (
    NODE_EXECUTABLES,
    PACKAGE,
    Cli,
    Result,
    Ros2,
    children_of,
    log_of,
    running_daemons,
)

pytestmark = pytest.mark.dds

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / 'README.md'
README_BEGIN = '<!-- ros2-run-team: begin -->'
README_END = '<!-- ros2-run-team: end -->'
#: Wall seconds the README's block may take (paper scenario, 30 s of sim time, lockstep).
README_TIMEOUT_S = 300.0
#: Wall seconds for the nodes of a team to be on the graph and running.
START_TIMEOUT_S = 120.0
#: Wall seconds a node started with a bad configuration has to exit.
EXIT_TIMEOUT_S = 30.0
#: Wall seconds ``<node> --help`` has to exit (today markers_node ignores it and runs on).
HELP_TIMEOUT_S = 60.0
#: Sim seconds a team runs: far more than the tests need.
TEAM_DURATION_S = 3000.0
#: The team's nodes end after this many wall seconds without progress (default 6 s):
#: beside another suite, ten ``ros2`` processes starting at once can starve them that long.
TEAM_STALL = ('-p', 'stall_timeout:=120.0')
CONTROL_PERIOD_S = 0.01                      # config/paper.yaml
FOLLOWERS = (1, 2, 3)
#: The team's graph: the path 1-2-3; only robot 1 hears the leader (as in the paper).
PATH_NEIGHBOURS = {1: (2,), 2: (1, 3), 3: (2,)}
TEAM_NODES = ('/plant', '/leader', '/markers', *(f'/robot_{i}/follower' for i in FOLLOWERS))
DEFAULT_K1 = 2.0                             # config/paper.yaml gains.kinematic.k1

#: Output topics of the nodes and their types (README topic table).
ROBOT_OUTPUTS = {
    'pose': 'geometry_msgs/msg/PoseStamped',
    'ground_truth': 'nav_msgs/msg/Odometry',
    'disturbance': 'geometry_msgs/msg/Vector3Stamped',
    'wheel_effort': 'sensor_msgs/msg/JointState',
    'leader_estimate': 'nav_msgs/msg/Odometry',
    'leader_estimate_age': 'sensor_msgs/msg/TimeReference',
    'cmd_vel': 'geometry_msgs/msg/TwistStamped',
    'state_estimate': 'nav_msgs/msg/Odometry',
    'disturbance_estimate': 'geometry_msgs/msg/Vector3Stamped',
}
OUTPUTS = {
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/formation/scenario': 'std_msgs/msg/String',
    '/leader/state': 'nav_msgs/msg/Odometry',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/formation/markers': 'visualization_msgs/msg/MarkerArray',
    **{f'/robot_{i}/{name}': kind for i in FOLLOWERS for name, kind in ROBOT_OUTPUTS.items()},
}


# -- helpers --------------------------------------------------------------------------------


def write_path_scenario(path: Path) -> Path:
    """Write the paper scenario on the path graph 1-2-3 (1 and 3 do not talk)."""
    data = yaml.safe_load(PAPER.read_text())
    data['graph']['adjacency'] = [[0, 1, 0], [1, 0, 1], [0, 1, 0]]
    data['scenario']['name'] = 'path3'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def write_solo_scenario(path: Path) -> Path:
    """Write the paper scenario with follower 1 only (it hears the leader)."""
    data = yaml.safe_load(PAPER.read_text())
    data['followers'] = data['followers'][:1]
    data['graph']['adjacency'] = [[0]]
    data['scenario']['name'] = 'solo'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def formation_control(cli: Cli, *args: str) -> Result:
    """Run the ``formation-control`` command line (the venv's console script)."""
    return cli.run_argv([str(Path(sys.executable).with_name('formation-control')), *args])


def write_params(cli: Cli, config: Path, out: Path, *options: str) -> Path:
    """Write the params file of ``config`` with ``formation-control params``."""
    result = formation_control(cli, 'params', '--config', str(config), '--out', str(out),
                               *options)
    if result.returncode != 0:
        pytest.fail(f'formation-control params failed:\n{result}')
    return out


def ros2_run(cli: Cli, name: str, executable: str, params: Path | None, *ros_args: str
             ) -> subprocess.Popen:
    """Start ``ros2 run formation_control EXECUTABLE --ros-args [--params-file P] ARGS``."""
    args = ['--params-file', str(params)] if params is not None else []
    return cli.start(name, 'run', PACKAGE, executable, '--ros-args', *args, *ros_args)


def start_team(cli: Cli, params: Path) -> dict[str, subprocess.Popen]:
    """Start plant, leader, every follower and markers with ``ros2 run``; return them by name."""
    procs = {'plant': ros2_run(cli, 'plant', 'plant_node', params, *TEAM_STALL),
             'leader': ros2_run(cli, 'leader', 'leader_node', params, *TEAM_STALL),
             'markers': ros2_run(cli, 'markers', 'markers_node', params)}
    for i in FOLLOWERS:
        procs[f'follower_{i}'] = ros2_run(cli, f'follower_{i}', 'follower_node', params,
                                          '-r', f'__ns:=/robot_{i}', *TEAM_STALL)
    return procs


def require_alive(procs: dict[str, subprocess.Popen]) -> None:
    """Fail with the log of every team process that has ended (the team runs for hours)."""
    ended = {name: proc for name, proc in procs.items() if proc.poll() is not None}
    if ended:
        pytest.fail('team process(es) ended: ' + '; '.join(
            f'{name} exit {proc.returncode}:\n{log_of(proc)[-3000:]}'
            for name, proc in ended.items()))


def team_endpoints() -> list[tuple[str, str, str]]:
    """Endpoints that show every node of the team is up (after its constructor)."""
    wanted = [('publisher', '/clock', '/plant'),
              ('publisher', '/leader/state', '/leader'),
              ('publisher', '/formation/markers', '/markers'),
              ('subscription', '/leader/state', '/robot_1/follower')]
    for i in FOLLOWERS:
        wanted.append(('subscription', f'/robot_{i}/pose', f'/robot_{i}/follower'))
        wanted.append(('publisher', f'/robot_{i}/leader_estimate', f'/robot_{i}/follower'))
    return wanted


def parameter_value(result: Result) -> tuple[str, str]:
    """Type and value printed by ``ros2 param get``: ``('Double', '2.0')``."""
    match = re.search(r'^(\w+) value is: (.*)$', result.stdout, re.MULTILINE)
    if match is None:
        pytest.fail(f'ros2 param get printed no value:\n{result}')
    return match.group(1), match.group(2)


def node_found(result: Result) -> bool:
    """Whether a ``ros2 param`` call found its node (else discovery is not complete yet)."""
    return 'Node not found' not in result.output and 'Wait for service timed out' \
        not in result.output


#: Seconds ``ros2 param set/get --timeout`` waits for the node to be discovered (its
#: default, 1 s, is short for a new participant among ten on two loaded cores).
NODE_WAIT_S = 10


def set_parameter(cli: Cli, node: str, name: str, value: str) -> Result:
    """``ros2 param set NODE NAME VALUE``, repeated while the node is not discovered yet."""
    result = cli.run_until(('param', 'set', '--timeout', str(NODE_WAIT_S), node, name, value),
                           node_found, spin_s=1.0)
    if not node_found(result):
        # what the graph held then: a node missing from the list ended or never joined
        listed = cli.run('node', 'list', spin_s=2.0)
        pytest.fail(f'ros2 param set did not find {node}:\n{result}\n'
                    f'ros2 node list then:\n{listed}')
    return result


def get_parameter(cli: Cli, node: str, name: str) -> tuple[str, str]:
    """``ros2 param get NODE NAME``: (type, value)."""
    result = cli.run_until(('param', 'get', '--timeout', str(NODE_WAIT_S), node, name),
                           node_found, spin_s=1.0)
    return parameter_value(result)


def set_failed(result: Result) -> bool:
    """Whether ``ros2 param set`` reported that the node refused the value."""
    return 'Setting parameter failed' in result.output


def set_succeeded(result: Result) -> bool:
    """Whether ``ros2 param set`` reported success (ros2 param set exits 0 either way)."""
    return 'Set parameter successful' in result.stdout


def echoed_message(result: Result) -> Any:
    """Return the message ``ros2 topic echo --once`` printed, as YAML data (None if none)."""
    text, separator, _ = result.stdout.partition('\n---')
    if not separator:
        return None
    # Fast DDS logs its own errors to stdout (colour codes, "[RTPS_TRANSPORT_SHM Error]
    # Failed init_port ..." when /dev/shm is contended): not part of the message
    lines = [line for line in text.splitlines()
             if not (line.startswith('\x1b[') and 'Error]' in line)]
    return yaml.safe_load('\n'.join(lines))


def endpoints_of(info: Result) -> dict[str, set[str]]:
    """Return ``{'PUBLISHER': {node}, 'SUBSCRIPTION': {node}}`` of ``ros2 topic info -v``."""
    found: dict[str, set[str]] = {'PUBLISHER': set(), 'SUBSCRIPTION': set()}
    name = namespace = ''
    for line in info.stdout.splitlines():
        key, _, value = line.partition(': ')
        if key == 'Node name':
            name = value
        elif key == 'Node namespace':
            namespace = value
        elif key == 'Endpoint type':
            found.setdefault(value, set()).add(f'{namespace.rstrip("/")}/{name}')
    return found


def endpoint_qos(info: Result, node: str, kind: str) -> dict[str, str]:
    """Return the QoS lines (``Reliability``, ...) of one endpoint in ``topic info -v``."""
    blocks = info.stdout.split('\n\n')
    for block in blocks:
        fields = dict(line.strip().split(': ', 1) for line in block.splitlines()
                      if ': ' in line)
        fqn = f'{fields.get("Node namespace", "").rstrip("/")}/{fields.get("Node name")}'
        if fqn == node and fields.get('Endpoint type') == kind:
            return fields
    pytest.fail(f'no {kind} of {node} in:\n{info}')


class DiagnosticsProbe:
    """A hidden rclpy node that keeps each node's latest /diagnostics values."""

    def __init__(self, domain_id: int, name: str = '_ros2cli_test_probe') -> None:
        """Join ``domain_id`` and subscribe /diagnostics (transient local: last statuses)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        # the default name is hidden (leading underscore): not in `ros2 node list`
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.latest: dict[str, dict[str, str]] = {}
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      qos)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            name = status.name.removeprefix('formation_control: ')
            self.latest[name] = {kv.key: kv.value for kv in status.values}

    def spin_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Spin until ``done()`` or ``timeout_s`` wall seconds; return ``done()``."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def wait_values(self, node: str, done: Callable[[dict[str, str]], bool],
                    timeout_s: float = 15.0) -> dict[str, str] | None:
        """Wait until ``node``'s latest values satisfy ``done``; return them (None: timeout)."""
        ok = self.spin_until(lambda: node in self.latest and done(self.latest[node]),
                             timeout_s)
        return self.latest[node] if ok else None

    def count(self, node: str, key: str) -> int:
        """Return an integer value of ``node``'s latest status (0 when not reported yet)."""
        return int(self.latest.get(node, {}).get(key, '0'))

    def close(self) -> None:
        """Leave the domain."""
        import rclpy

        self.executor.shutdown(timeout_sec=0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# -- without a running system ---------------------------------------------------------------


def test_pkg_executables_lists_every_node(ros2cli: Ros2, tmp_path: Path) -> None:
    with ros2cli.cli(tmp_path, next_domain_id()) as cli:
        result = cli.run('pkg', 'executables', PACKAGE)
    assert result.returncode == 0, result
    listed = {tuple(line.split()) for line in result.stdout.splitlines() if line.strip()}
    missing = {(PACKAGE, name) for name in NODE_EXECUTABLES} - listed
    assert not missing, f'not listed: {sorted(missing)}\n{result}'


def readme_ros2_run_block() -> str:
    """Return the shell block of README.md between the ``ros2-run-team`` markers, verbatim."""
    text = README.read_text()
    if README_BEGIN not in text or README_END not in text:
        pytest.fail(f'README.md lacks the markers {README_BEGIN} / {README_END}')
    section = text.split(README_BEGIN, 1)[1].split(README_END, 1)[0]
    match = re.fullmatch(r'\s*```sh\n(.*?)```\s*', section, re.DOTALL)
    if match is None:
        pytest.fail(f'between the README markers there must be one ```sh block:\n{section}')
    return match.group(1)


def plant_summary(text: str) -> dict | None:
    """Return the plant's JSON summary line (``FORMATION_PLANT_SUMMARY {...}``) in ``text``."""
    lines = [line for line in text.splitlines() if line.startswith('FORMATION_PLANT_SUMMARY ')]
    return json.loads(lines[-1].split(' ', 1)[1]) if lines else None


@pytest.mark.slow
def test_readme_ros2_run_block_runs_the_whole_team(ros2cli: Ros2, tmp_path: Path) -> None:
    script = tmp_path / 'readme_ros2_run.sh'
    script.write_text(readme_ros2_run_block())
    with ros2cli.cli(tmp_path, next_domain_id()) as cli:
        shell = cli.start_argv('readme', ['bash', str(script)], cwd=tmp_path)
        try:
            status = shell.wait(timeout=README_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f'the README block still runs after {README_TIMEOUT_S} s:\n'
                        f'{log_of(shell)}')
        output = log_of(shell)
    assert status == 0, output
    assert (tmp_path / 'params.yaml').is_file(), output
    assert 'plant exit status: 0' in output, output
    summary = plant_summary(output)
    assert summary is not None, f'no plant summary:\n{output}'
    assert summary['steps'] == 3001 and summary['not_waited_for'] == [], summary
    # every other node exited 0 on its SIGINT (ros2 run reports any other status)
    assert '[ros2run]' not in output, output


@dataclass
class Exited:
    """How a node started with ``ros2 run`` ended: its status, or None if it kept running."""

    status: int | None
    output: str


def run_node_briefly(cli: Cli, name: str, executable: str, *args: str,
                     params: Path | None = None) -> Exited:
    """Start a node with ``ros2 run`` and give it ``EXIT_TIMEOUT_S`` to exit by itself."""
    proc = ros2_run(cli, name, executable, params, *args)
    try:
        status: int | None = proc.wait(timeout=EXIT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        status = None
    cli.stop(proc)
    return Exited(status, log_of(proc))


#: Parameters each node executable's ``--help`` must list (a few of each).
HELP_PARAMETERS = {
    'plant_node': ('scenario', 'mode', 'duration', 'follower_timeout'),
    'leader_node': ('scenario', 'silent_from', 'silent_until'),
    'follower_node': ('scenario', 'robot_id', 'gains.kinematic.k1', 'neighbour_timeout'),
    'recorder_node': ('scenario', 'bag', 'storage'),
    'markers_node': ('publish_rate',),
}


@pytest.fixture(scope='module')
def help_runs(ros2cli: Ros2, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Exited]:
    """``ros2 run formation_control <node> --help`` of every node executable, at once."""
    from concurrent.futures import ThreadPoolExecutor

    tmp = tmp_path_factory.mktemp('help')
    with ros2cli.cli(tmp, next_domain_id()) as cli:
        procs = {name: cli.start(f'help_{name}', 'run', PACKAGE, name, '--help')
                 for name in NODE_EXECUTABLES}

        def finish(proc: subprocess.Popen) -> Exited:
            try:
                status: int | None = proc.wait(timeout=HELP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                status = None          # it ignored --help and started
            cli.stop(proc)
            return Exited(status, log_of(proc))

        with ThreadPoolExecutor(max_workers=len(procs)) as pool:
            return dict(zip(procs, pool.map(finish, procs.values()), strict=True))


@pytest.mark.slow
@pytest.mark.parametrize('executable', NODE_EXECUTABLES)
def test_node_help_lists_its_parameters(help_runs: dict[str, Exited], executable: str) -> None:
    run = help_runs[executable]
    missing = [p for p in HELP_PARAMETERS[executable] if p not in run.output]
    assert run.status == 0 and not missing, (
        f'{executable} --help: exit status {run.status}, parameters not listed {missing}:\n'
        f'{run.output}')


@pytest.mark.parametrize('executable, args, key', [
    ('plant_node', ('-p', 'scenario:=/nonexistent/paper.yaml'), '/nonexistent/paper.yaml'),
    ('follower_node', ('-r', '__ns:=/robot_1', '-p', 'gains.kinematic.k1:=-1.0'),
     'gains.kinematic.k1'),
])
def test_config_error_prints_one_line_naming_the_key(
        ros2cli: Ros2, tmp_path: Path, executable: str, args: tuple[str, ...], key: str) -> None:
    with ros2cli.cli(tmp_path, next_domain_id()) as cli:
        params = write_params(cli, PAPER, tmp_path / 'params.yaml')
        run = run_node_briefly(cli, 'bad', executable, *args, params=params)
    if run.status != 2 or key not in run.output:
        pytest.fail(f'expected exit status 2 naming {key}, got {run.status}:\n{run.output}')
    assert 'Publisher already registered' not in run.output, run.output


def wait_started_or_exited(domain_id: int, proc: subprocess.Popen, endpoint: tuple[str, str, str],
                           timeout_s: float = START_TIMEOUT_S) -> bool:
    """Wait until ``endpoint`` is on the graph (True: the node started) or ``proc`` exits."""
    kind, topic, node = endpoint
    with graph_probe(domain_id, '_ros2cli_test_graph') as probe:
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None:
            infos = (probe.get_publishers_info_by_topic(topic) if kind == 'publisher'
                     else probe.get_subscriptions_info_by_topic(topic))
            if node in {node_fqn(info) for info in infos}:
                return True
            if time.monotonic() > deadline:
                pytest.fail(f'{proc.args}: neither started nor exited in {timeout_s} s:\n'
                            f'{log_of(proc)}')
            time.sleep(0.05)        # polling the graph cache: no executor to spin here
    return False


@pytest.mark.slow
def test_follower_refuses_a_k1_that_breaks_convergence_at_start(ros2cli: Ros2, tmp_path: Path
                                                                ) -> None:
    domain_id = next_domain_id()
    with ros2cli.cli(tmp_path, domain_id) as cli:
        params = write_params(cli, PAPER, tmp_path / 'params.yaml')
        proc = ros2_run(cli, 'follower', 'follower_node', params, '-r', '__ns:=/robot_1',
                        '-p', 'gains.kinematic.k1:=1.0e9')
        started = wait_started_or_exited(domain_id, proc, ('subscription', '/robot_1/pose',
                                                           '/robot_1/follower'))
        cli.stop(proc)
        output = log_of(proc)
    if not started and 'gains.kinematic.k1' not in output:
        pytest.fail(f'the follower exited without naming gains.kinematic.k1:\n{output}')
    assert not started, f'the follower started with k1 = 1e9:\n{output}'


def test_follower_in_a_fleet_namespace_keeps_its_topics_in_it(ros2cli: Ros2, tmp_path: Path
                                                              ) -> None:
    config = write_path_scenario(tmp_path / 'path3.yaml')
    with ros2cli.cli(tmp_path, next_domain_id()) as cli:
        proc = ros2_run(cli, 'follower', 'follower_node', None, '-r', '__ns:=/fleet_a/robot_2',
                        '-p', f'scenario:={config}', '-p', 'robot_id:=2')
        info = cli.run_until(('node', 'info', '/fleet_a/robot_2/follower'),
                             lambda r: 'Publishers:' in r.stdout and proc.poll() is None
                             and '/wheel_effort' in r.stdout, timeout_s=START_TIMEOUT_S)
        if 'Publishers:' not in info.stdout or proc.poll() is not None:
            pytest.fail(f'the follower did not come up:\n{info}\n{log_of(proc)}')
    topics = set(re.findall(r'^    (/\S+): ', info.stdout, re.MULTILINE))
    # conventionally global: ROS's own, /clock (remappable per fleet) and /diagnostics
    shared = {'/rosout', '/parameter_events', '/clock', '/diagnostics'}
    outside = sorted(t for t in topics - shared if not t.startswith('/fleet_a/'))
    assert not outside, f'topics outside /fleet_a: {outside}\n{info}'


# -- idle nodes: a leader and a follower without a plant (nothing steps) ----------------------


@dataclass
class Idle:
    """A leader and follower 1 of the solo scenario on a domain of their own, no plant."""

    cli: Cli
    leader: subprocess.Popen
    follower: subprocess.Popen
    params: Path


@pytest.fixture(scope='module')
def idle(ros2cli: Ros2, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Idle]:
    tmp = tmp_path_factory.mktemp('idle')
    domain_id = next_domain_id()
    with ros2cli.cli(tmp, domain_id) as cli:
        params = write_params(cli, write_solo_scenario(tmp / 'solo.yaml'), tmp / 'params.yaml',
                              '--duration', str(TEAM_DURATION_S))
        leader = ros2_run(cli, 'leader', 'leader_node', params)
        follower = ros2_run(cli, 'follower', 'follower_node', params, '-r', '__ns:=/robot_1')
        wait_for_endpoints(domain_id, [('publisher', '/leader/state', '/leader'),
                                       ('subscription', '/robot_1/pose', '/robot_1/follower')],
                           START_TIMEOUT_S, alive=[leader, follower])
        yield Idle(cli, leader, follower, params)


@pytest.mark.slow
def test_integer_for_a_float_gain_is_converted_or_refused(idle: Idle) -> None:
    node, name = '/robot_1/follower', 'gains.kinematic.k1'
    result = set_parameter(idle.cli, node, name, '3')
    try:
        if set_failed(result):
            assert name in result.output, result   # refused, naming the parameter: fine
            return
        kind, value = get_parameter(idle.cli, node, name)
        assert (kind, value) == ('Double', '3.0'), f'{name} is now {kind} {value}'
    finally:
        set_parameter(idle.cli, node, name, repr(DEFAULT_K1))


@pytest.mark.slow
def test_a_k1_that_breaks_convergence_is_refused_at_run_time(idle: Idle) -> None:
    node, name = '/robot_1/follower', 'gains.kinematic.k1'
    result = set_parameter(idle.cli, node, name, '1.0e+9')   # (YAML 1.1: 1e9 is a string)
    if set_succeeded(result):
        set_parameter(idle.cli, node, name, repr(DEFAULT_K1))
    assert set_failed(result) and name in result.output, result


@pytest.mark.slow
def test_one_end_of_the_leader_silence_window_can_be_set(idle: Idle) -> None:
    # from the default (-1, -1: never), one end at a time, the start first
    first = set_parameter(idle.cli, '/leader', 'silent_from', '1000000.0')
    assert set_succeeded(first), first
    second = set_parameter(idle.cli, '/leader', 'silent_until', '2000000.0')
    assert set_succeeded(second), second
    window = [get_parameter(idle.cli, '/leader', name)
              for name in ('silent_from', 'silent_until')]
    assert window == [('Double', '1000000.0'), ('Double', '2000000.0')], window


@pytest.mark.slow
def test_recorder_node_runs_with_ros2_run_and_closes_its_bag(idle: Idle) -> None:
    # `formation-control params` writes no /recorder section: scenario and bag on the line
    cli = idle.cli
    scenario = yaml.safe_load(idle.params.read_text())['/leader']['ros__parameters']['scenario']
    bag = cli.tmp / 'recorder_bag'
    recorder = ros2_run(cli, 'recorder', 'recorder_node', idle.params,
                        '-p', f'scenario:={scenario}', '-p', f'bag:={bag}')
    wait_for_endpoints(cli.domain_id, [('subscription', '/leader/state', '/recorder')],
                       START_TIMEOUT_S, alive=[recorder])
    status = cli.stop(recorder)
    assert status == 0, log_of(recorder)
    assert (bag / 'metadata.yaml').is_file(), (sorted(bag.iterdir()), log_of(recorder))


#: Name of the probe node the plant waits for before its step 0 (``wait_for_clock_subscribers``).
GATE = 'ros2cli_test_gate'


@pytest.mark.slow
def test_plant_follower_timeout_is_effective_or_read_only(idle: Idle) -> None:
    from rclpy.qos import qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock

    # a lockstep plant joins the idle leader and follower; it holds step 0 until the probe
    # (the gate) subscribes /clock, so follower_timeout is set before the run begins
    cli = idle.cli
    plant = ros2_run(cli, 'plant', 'plant_node', idle.params,
                     '-p', f'wait_for_clock_subscribers:=[/{GATE}]', '-p', 'graph_timeout:=600.0')
    timeout = 30.0
    result = set_parameter(cli, '/plant', 'follower_timeout', repr(timeout))
    if set_failed(result):
        assert 'follower_timeout' in result.output, result   # refused (read-only): fine
        return
    (node_pid,) = children_of(idle.follower.pid)           # ros2 run -> follower_node
    probe = DiagnosticsProbe(cli.domain_id, GATE)
    ticks: list[Clock] = []
    probe.node.create_subscription(Clock, '/clock', ticks.append, qos_profile_sensor_data)
    try:
        if not probe.spin_until(lambda: bool(ticks), START_TIMEOUT_S):
            pytest.fail(f'the plant did not start:\n{log_of(plant)}')
        os.kill(node_pid, signal.SIGSTOP)      # follower 1 silent from (about) now on
        stopped = time.monotonic()
        watched = 5.0                          # > the default 2 s, < the 30 s just set
        try:
            gave_up = probe.wait_values('/plant', lambda v: 'given_up_at_s:robot_1' in v,
                                        timeout_s=watched)
            after = time.monotonic() - stopped
        finally:
            os.kill(node_pid, signal.SIGCONT)
    finally:
        probe.close()
        cli.stop(plant)
    assert gave_up is None, (f'follower_timeout set to {timeout} s (success), the plant gave '
                             f'up on robot 1 after {after:.1f} s')


# -- a running team on a path graph --------------------------------------------------------


@dataclass
class Team:
    """A realtime team started with ``ros2 run`` (path graph 1-2-3), a /diagnostics probe.

    Realtime (paced at 100 Hz of wall time) rather than lockstep, which takes both cores
    and slows every ros2 call of the tests down about fourfold.
    """

    cli: Cli
    procs: dict[str, subprocess.Popen]
    probe: DiagnosticsProbe
    config: Path
    params: Path
    tmp: Path


@pytest.fixture(scope='module')
def team(ros2cli: Ros2, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Team]:
    tmp = tmp_path_factory.mktemp('team')
    domain_id = next_domain_id()
    with ros2cli.cli(tmp, domain_id) as cli:
        config = write_path_scenario(tmp / 'path3.yaml')
        params = write_params(cli, config, tmp / 'params.yaml', '--mode', 'realtime',
                              '--duration', str(TEAM_DURATION_S))
        procs = start_team(cli, params)
        probe = DiagnosticsProbe(domain_id)
        try:
            wait_for_endpoints(domain_id, team_endpoints(), START_TIMEOUT_S,
                               alive=list(procs.values()))
            if probe.wait_values('/plant', lambda v: int(v.get('step', -1)) >= 0,
                                 START_TIMEOUT_S) is None:
                pytest.fail(f'the plant did not start stepping:\n{log_of(procs["plant"])}')
            yield Team(cli, procs, probe, config, params, tmp)
        finally:
            probe.close()


@pytest.mark.slow
def test_node_list_shows_every_node(team: Team) -> None:
    def listed(result: Result) -> set[str]:
        return set(result.stdout.split())

    result = team.cli.run_until(('node', 'list'), lambda r: set(TEAM_NODES) <= listed(r))
    assert result.returncode == 0, result
    assert listed(result) == set(TEAM_NODES), result


@pytest.fixture(scope='module')
def estimate_infos(team: Team) -> dict[int, Result]:
    """``ros2 topic info -v /robot_j/leader_estimate`` of every follower j, at once."""
    results = team.cli.run_many([('topic', 'info', '-v', f'/robot_{j}/leader_estimate')
                                 for j in FOLLOWERS])
    return dict(zip(FOLLOWERS, results, strict=True))


@pytest.mark.slow
@pytest.mark.parametrize('robot', FOLLOWERS)
def test_topic_info_lists_exactly_the_graph_neighbours(
        team: Team, estimate_infos: dict[int, Result], robot: int) -> None:
    topic = f'/robot_{robot}/leader_estimate'
    wanted = {f'/robot_{i}/follower' for i in PATH_NEIGHBOURS[robot]}
    publisher = f'/robot_{robot}/follower'

    def complete(result: Result) -> bool:
        """Every expected endpoint discovered (ros2cli learns them one by one)."""
        found = endpoints_of(result)
        return wanted <= found['SUBSCRIPTION'] and publisher in found['PUBLISHER']

    info = estimate_infos[robot]
    if not complete(info):                    # the call's discovery was still incomplete
        info = team.cli.run_until(('topic', 'info', '-v', topic), complete)
    found = endpoints_of(info)
    assert found['SUBSCRIPTION'] == wanted, info
    assert found['PUBLISHER'] == {publisher}, info


def echo_command(topic: str) -> tuple[str, ...]:
    """``ros2 topic echo --once`` of an output, with its type (no wait to discover the type).

    The QoS still adapts to the publisher once discovered; the latched scenario is asked
    for transient local explicitly (a volatile reader would never get it).
    """
    qos = (('--qos-reliability', 'reliable', '--qos-durability', 'transient_local')
           if topic == '/formation/scenario' else ())
    return ('topic', 'echo', '--once', '--no-lost-messages', '--timeout', '30', *qos, topic,
            OUTPUTS[topic])


def echo_once(cli: Cli, topic: str) -> Result:
    """Run :func:`echo_command`; once more if ros2 printed its message and did not exit.

    Soak (12eae99, 1 run in 5): ``ros2 topic echo --once`` printed a whole message and then
    hung for 60 s in its exit (rclpy's native teardown, in ros2cli's process: not this
    package); the module's every echo test then failed with it. What is checked, a message
    and a clean exit of one run, is unchanged; a run that hangs without the message fails.
    """
    result = cli.run(*echo_command(topic), spin_s=1.0, fail_on_timeout=False)
    if result.timed_out and echoed_message(result) is not None:
        print(f'\nros2 printed the message and hung at exit; once more:\n{result!r}')
        result = cli.run(*echo_command(topic), spin_s=1.0)
    elif result.timed_out:
        pytest.fail(f'still running after its timeout, stopped:\n{result!r}')
    return result


@pytest.fixture(scope='module')
def echoes(team: Team) -> dict[str, Result]:
    """``ros2 topic echo --once`` of every output topic, ten at a time."""
    require_alive(team.procs)
    with ThreadPoolExecutor(max_workers=10) as pool:
        results = dict(zip(OUTPUTS, pool.map(partial(echo_once, team.cli), OUTPUTS),
                           strict=True))
    require_alive(team.procs)
    return results


@pytest.mark.slow
@pytest.mark.parametrize('topic', OUTPUTS)
def test_topic_echo_once_returns_a_message(echoes: dict[str, Result], topic: str) -> None:
    result = echoes[topic]
    message = echoed_message(result)
    assert result.returncode == 0 and isinstance(message, dict), result
    kind = OUTPUTS[topic].rsplit('/', 1)[1]
    expected = {'Clock': 'clock', 'String': 'data', 'DiagnosticArray': 'status',
                'MarkerArray': 'markers'}.get(kind, 'header')
    assert expected in message, result
    if expected == 'header':
        assert set(message['header']) == {'stamp', 'frame_id'}, result
    if topic == '/formation/scenario':
        assert yaml.safe_load(message['data'])['scenario']['name'] == 'path3', result


@pytest.mark.slow
def test_cmd_vel_is_stamped_in_the_robot_body_frame(echoes: dict[str, Result]) -> None:
    message = echoed_message(echoes['/robot_2/cmd_vel'])
    if not isinstance(message, dict):
        pytest.fail(f'no cmd_vel echoed:\n{echoes["/robot_2/cmd_vel"]}')
    assert message['header']['frame_id'].endswith('base_link'), message['header']


@pytest.mark.slow
def test_param_set_of_a_good_gain_takes_effect(team: Team) -> None:
    require_alive(team.procs)
    node, name = '/robot_2/follower', 'gains.kinematic.k1'
    before = team.probe.wait_values(node, lambda v: 'gain_updates' in v)
    assert before is not None, f'no diagnostics of {node}'
    try:
        result = set_parameter(team.cli, node, name, '3.0')
        assert set_succeeded(result), result
        assert get_parameter(team.cli, node, name) == ('Double', '3.0')
        updated = team.probe.wait_values(
            node, lambda v: int(v['gain_updates']) == int(before['gain_updates']) + 1
            and int(v['step']) > int(before['step']))
        assert updated is not None, (before, team.probe.latest.get(node))
    finally:
        set_parameter(team.cli, node, name, repr(DEFAULT_K1))


@pytest.mark.slow
def test_param_set_of_a_bad_gain_is_refused_with_the_reason(team: Team) -> None:
    require_alive(team.procs)
    node, name = '/robot_2/follower', 'gains.observer.c1'
    before = team.probe.wait_values(node, lambda v: 'gain_updates' in v)
    assert before is not None, f'no diagnostics of {node}'
    result = set_parameter(team.cli, node, name, '-1.0')
    assert 'Setting parameter failed: gains.observer.c1: must be positive, got -1.0' \
        in result.stderr, result
    assert get_parameter(team.cli, node, name) == ('Double', '22.0')
    assert team.probe.count(node, 'gain_updates') == int(before['gain_updates'])


@pytest.mark.slow
def test_param_dump_round_trips_into_params_file(ros2cli: Ros2, team: Team, tmp_path: Path
                                                 ) -> None:
    node = '/robot_1/follower'

    def dumped(result: Result) -> bool:
        return result.returncode == 0 and result.stdout.startswith(f'{node}:')

    first = team.cli.run_until(('param', 'dump', node), dumped)
    assert dumped(first), first
    values = yaml.safe_load(first.stdout)
    assert values[node]['ros__parameters']['neighbour_ids'] == [2], first
    dump = tmp_path / 'dump.yaml'
    dump.write_text(first.stdout)
    # a second follower 1 from the dumped file, on a domain of its own (no name clash)
    with ros2cli.cli(tmp_path, next_domain_id()) as copy_cli:
        copy = ros2_run(copy_cli, 'follower_copy', 'follower_node', dump, '-r', '__ns:=/robot_1')
        second = copy_cli.run_until(('param', 'dump', node),
                                    lambda r: dumped(r) or copy.poll() is not None,
                                    timeout_s=START_TIMEOUT_S)
        if copy.poll() is not None:
            pytest.fail(f'the follower started from the dump exited:\n{log_of(copy)}')
    assert yaml.safe_load(second.stdout) == values, (first, second)


@dataclass(frozen=True)
class PubCase:
    """A ``ros2 topic pub`` into a node input: the message is refused and counted by cause."""

    topic: str
    msgtype: str
    message: str
    drops: dict[str, str]                  # receiving node -> cause its counter must show
    qos: tuple[str, ...] = ()


PUB_CASES = {
    # distinct (node, cause) pairs, so that each case's counters are its own
    'leader_estimate': PubCase('/robot_2/leader_estimate', 'nav_msgs/msg/Odometry',
                               '{header: {frame_id: world}, child_frame_id: leader, '
                               'pose: {pose: {position: {x: .nan}}}}',
                               {'/robot_1/follower': 'non_finite',
                                '/robot_3/follower': 'non_finite'}),
    'leader_state': PubCase('/leader/state', 'nav_msgs/msg/Odometry',
                            '{header: {frame_id: not_world}, child_frame_id: leader}',
                            {'/robot_1/follower': 'unknown_robot_id'}),
    'pose': PubCase('/robot_2/pose', 'geometry_msgs/msg/PoseStamped',
                    '{header: {frame_id: not_world}}', {'/robot_2/follower': 'unknown_robot_id'}),
    'wheel_effort': PubCase('/robot_2/wheel_effort', 'sensor_msgs/msg/JointState',
                            '{name: [left_wheel, right_wheel], effort: [1.0e+9, 1.0e+9]}',
                            {'/plant': 'out_of_range'}),
    # a time in the past: the leader ignores it (its step is not after its last one)
    'clock': PubCase('/clock', 'rosgraph_msgs/msg/Clock', '{clock: {sec: 0}}', {}),
    # /clock as rosbag2's player and rclcpp's ClockQoS publish it
    'clock_best_effort': PubCase('/clock', 'rosgraph_msgs/msg/Clock', '{clock: {sec: 0}}', {},
                                 ('--qos-reliability', 'best_effort', '--qos-depth', '1')),
}
#: Wall seconds ``ros2 topic pub -w`` waits to match every subscription of an input.
PUB_MATCH_TIMEOUT_S = 30.0  # within the call's own 60 s bound (start-up, keep-alive)


@dataclass
class Published:
    result: Result
    subscriptions: int
    before: dict[str, int]
    after: dict[str, int]


@pytest.fixture(scope='module')
def published(team: Team) -> dict[str, Published]:
    """Each PUB_CASE published with ``ros2 topic pub`` (default QoS), all at once.

    ``-w N``: the publisher waits until it matches all N subscriptions the input has on the
    graph. Then every receiving node's drop counter is awaited on /diagnostics.
    """
    require_alive(team.procs)
    node = team.probe.node
    cases = {}
    for name, case in PUB_CASES.items():
        from rclpy.qos import ReliabilityPolicy

        # a best-effort publisher matches only best-effort readers (the leader reads
        # /clock both ways: reliably for the plant's ticks, best effort for these)
        best_effort = 'best_effort' in case.qos
        count = sum(1 for info in node.get_subscriptions_info_by_topic(case.topic)
                    if not best_effort
                    or info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT)
        if count == 0:
            pytest.fail(f'nobody subscribes {case.topic}')
        before = {n: team.probe.count(n, f'dropped:{c}') for n, c in case.drops.items()}
        cases[name] = (case, count, before)
    # ten times over a second: a realtime node that fell behind keeps only its newest 10
    # inputs (qos.REALTIME_INPUT_DEPTH), so one sample slipped in may be superseded
    # before the node takes it; one of ten a tenth of a second apart is taken
    commands = [('topic', 'pub', '--times', '10', '--rate', '10', '-w', str(count),
                 '--max-wait-time-secs',
                 str(PUB_MATCH_TIMEOUT_S), '--keep-alive', '3.0', *case.qos, case.topic,
                 case.msgtype, case.message) for case, count, _ in cases.values()]
    results = dict(zip(cases, team.cli.run_many(commands, parallel=len(commands)),
                       strict=True))
    # the drops of what was published, awaited together (a node reports at 1 Hz)
    awaited = [(n, f'dropped:{cause}', cases[name][2][n]) for name, result in results.items()
               if result.returncode == 0 for n, cause in PUB_CASES[name].drops.items()]
    team.probe.spin_until(lambda: all(team.probe.count(n, key) > low
                                      for n, key, low in awaited), timeout_s=60.0)
    return {name: Published(results[name], count, before,
                            {n: team.probe.count(n, f'dropped:{c}')
                             for n, c in case.drops.items()})
            for name, (case, count, before) in cases.items()}


@pytest.mark.slow
@pytest.mark.parametrize('case', PUB_CASES)
def test_topic_pub_into_an_input_is_delivered_and_counted(published: dict[str, Published],
                                                          case: str) -> None:
    run = published[case]
    if 'Traceback' in run.result.output:
        pytest.fail(f'ros2 topic pub failed:\n{run.result}')
    counted = all(run.after[n] > run.before[n] for n in run.before)
    assert run.result.returncode == 0 and counted, (
        f'{PUB_CASES[case].topic}: matched {run.subscriptions} subscriptions: '
        f'{run.result.returncode == 0}; drops before {run.before}, after {run.after}\n'
        f'{run.result}')


@pytest.mark.slow
def test_clock_is_published_volatile(team: Team) -> None:
    info = team.cli.run_until(('topic', 'info', '-v', '/clock'),
                              lambda r: '/plant' in endpoints_of(r)['PUBLISHER'])
    qos = endpoint_qos(info, '/plant', 'PUBLISHER')
    assert qos['Durability'] == 'VOLATILE', qos


@pytest.mark.slow
def test_plant_diagnostics_report_its_sim_time(team: Team) -> None:
    result = team.cli.run(
        'topic', 'echo', '--once', '--no-lost-messages', '--timeout', '30', '--filter',
        "m.status[0].name == 'formation_control: /plant'", '/diagnostics')
    message = echoed_message(result)
    if not isinstance(message, dict):
        pytest.fail(f'no /plant diagnostics:\n{result}')
    values = {kv['key']: kv['value'] for kv in message['status'][0]['values']}
    sim_time, step = float(values['sim_time_s']), int(values['step'])
    assert abs(sim_time - step * CONTROL_PERIOD_S) < 1.0, values


@pytest.mark.slow
def test_plant_duration_is_effective_or_read_only(team: Team) -> None:
    duration = TEAM_DURATION_S - 1.0          # still beyond the tests: the run goes on
    result = set_parameter(team.cli, '/plant', 'duration', repr(duration))
    if set_failed(result):
        assert 'duration' in result.output, result       # refused (read-only): fine
        return
    steps = round(duration / CONTROL_PERIOD_S) + 1
    seen = team.probe.wait_values('/plant', lambda v: int(v['steps']) == steps, 30.0)
    assert seen is not None, (f'duration set to {duration} (success), the plant still runs '
                              f'{team.probe.latest["/plant"]["steps"]} steps, not {steps}')


@pytest.mark.slow
def test_markers_publish_rate_is_effective_or_read_only(team: Team) -> None:
    from visualization_msgs.msg import MarkerArray

    require_alive(team.procs)
    rate = 2.0
    result = set_parameter(team.cli, '/markers', 'publish_rate', repr(rate))
    try:
        if set_failed(result):
            assert 'publish_rate' in result.output, result   # refused (read-only): fine
            return
        stamps: list[int] = []

        def on_markers(msg: MarkerArray) -> None:
            if msg.markers and len(stamps) < 4:
                stamp = msg.markers[0].header.stamp
                stamps.append(stamp.sec * 1_000_000_000 + stamp.nanosec)

        # the subscription stays with the probe: destroying it between spins once hung
        # the test process for good (every thread in a futex wait, rclpy/Fast DDS)
        team.probe.node.create_subscription(MarkerArray, '/formation/markers', on_markers, 10)
        if not team.probe.spin_until(lambda: len(stamps) >= 4, 60.0):
            pytest.fail(f'fewer than 4 /formation/markers messages: {stamps}')
        # one marker array per 1/rate of sim time, at the first message of each slot (a
        # starved markers node takes a later one of its slot, not two in one; at the
        # default 10 Hz, four in a row would share 0.5 s slots)
        slot_ns = round(1e9 / rate)
        slots = [stamp // slot_ns for stamp in stamps[-4:]]
        assert all(b > a for a, b in zip(slots, slots[1:], strict=False)), (
            f'publish_rate {rate} Hz (success), markers at {stamps[-4:]} ns: slots {slots}')
    finally:
        set_parameter(team.cli, '/markers', 'publish_rate', '10.0')


def test_no_ros2_daemon_was_started(ros2cli: Ros2) -> None:
    # last of the file: every call above ran with --no-daemon or a verb without a daemon
    assert not running_daemons(ros2cli.domains), running_daemons(ros2cli.domains)

