"""Integration over DDS: the nodes as processes, started by the orchestrator.

Every run gets its own ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and
a ``ROS_LOG_DIR`` under the test's tmp dir; every process is reaped even when a test fails
(the orchestrator's children also die with it). The lockstep runs must equal the
in-process engine; the realtime run must converge.
"""

from __future__ import annotations

import ast
import copy
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import dds_support
import numpy as np
import pytest
import yaml
from dds_support import reap

from formation_control import bag
from formation_control.core import engine
from formation_control.core.angles import wrap
from formation_control.core.params import Scenario, load_scenario
from formation_control.core.recording import RunArrays

pytestmark = pytest.mark.dds

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config' / 'paper.yaml'
#: Wall seconds any one orchestrator run may take before the test gives up on it.
RUN_TIMEOUT_S = 120.0
#: Wall timeouts of a run that must equal the engine. Lockstep equals the engine as long as
#: no source is given up on (a neighbour silent for neighbour_timeout, a follower's effort
#: for follower_timeout); under load (two suites at once) a starved node can be silent for
#: the defaults' 1-2 s, so these runs wait far longer (the stall timeout above both).
EXACT_TIMEOUTS = ('--neighbour-timeout', '30', '--follower-timeout', '60', '--stall-timeout',
                  '100')
#: The DDS run equals the engine to round-off (observed ~1e-13).
TOLERANCE = 1e-9

#: The domain ids of this module's runs (the helpers in dds_support hand out 102..232).
SYSTEM_DOMAINS = (1, 101)


def next_domain_id() -> int:
    """Return a domain id in SYSTEM_DOMAINS that no other call or concurrent run has."""
    return dds_support.next_domain_id(SYSTEM_DOMAINS)


def ros_env(tmp: Path, domain_id: int | None = None) -> dict[str, str]:
    """Environment of a process a test starts: localhost only, logs under ``tmp``."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(tmp / 'ros_log')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    return env


@contextmanager
def orchestrator(tmp: Path, config: Path, *options: str, domain_id: int | None = None,
                 env: dict[str, str] | None = None, name: str = 'orchestrator'
                 ) -> Iterator[subprocess.Popen]:
    """Start ``python -m formation_control.tools.run.orchestrator``; always reap it."""
    domain_id = next_domain_id() if domain_id is None else domain_id
    out = open(tmp / f'{name}_{domain_id}.log', 'w+')   # noqa: SIM115 (closed below)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'formation_control.tools.run.orchestrator', '--config',
         str(config),
         '--domain-id', str(domain_id), *options],
        stdout=out, stderr=subprocess.STDOUT, env={**ros_env(tmp), **(env or {})}, text=True)
    proc.log_path = out.name
    try:
        yield proc
    finally:
        reap(proc)
        out.close()


def output(proc: subprocess.Popen) -> str:
    """Everything the orchestrator printed."""
    return Path(proc.log_path).read_text()


def run_recorded(tmp: Path, config: Path, name: str, *options: str,
                 domain_id: int | None = None) -> tuple[RunArrays, str]:
    """Run the orchestrator to the end with ``--record``; return the bag's run and log."""
    record = tmp / name
    with orchestrator(tmp, config, '--record', str(record), '--no-figures', *options,
                      domain_id=domain_id) as proc:
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
        assert proc.returncode == 0, log
    assert (record / 'metrics.json').is_file(), log
    return bag.read_run(record / 'bag'), log


def truth_difference(run: RunArrays, ref: RunArrays) -> float:
    """Largest difference of the true states over all steps (headings wrapped)."""
    assert run.steps == ref.steps and run.robot_ids == ref.robot_ids
    diff = run.truth - ref.truth
    diff[..., 2] = wrap(diff[..., 2])
    assert not np.isnan(diff).any(), 'ground truth missing at some steps'
    return float(np.abs(diff).max())


def path_scenario(path: Path) -> Scenario:
    """Write a 4-follower path graph 1-2-3-4 (1 and 4 hear the leader, channel noise)."""
    data = yaml.safe_load(PAPER.read_text())
    fourth = copy.deepcopy(data['followers'][2])
    fourth.update(id=4, offset=[8.0, 0.0], initial_pose=[-9.0, 3.0, 0.5], leader_link=1.0)
    data['followers'].append(fourth)
    data['graph']['adjacency'] = [[0, 1, 0, 0], [1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0]]
    data['scenario']['name'] = 'path4'
    data['variant']['comm_noise_std'] = 0.01
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return load_scenario(path)


@pytest.fixture(scope='module')
def module_tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp('dds')


@pytest.fixture(scope='module')
def path4(module_tmp: Path) -> tuple[Path, Scenario]:
    config = module_tmp / 'path4.yaml'
    return config, path_scenario(config)


@pytest.fixture(scope='module')
def path4_separate(module_tmp: Path, path4: tuple[Path, Scenario]) -> RunArrays:
    """Lockstep run of the path scenario, one process per node, recorded (MCAP)."""
    return run_recorded(module_tmp, path4[0], 'separate', '--duration', '4',
                        *EXACT_TIMEOUTS)[0]


@pytest.fixture(scope='module')
def path4_engine(path4: tuple[Path, Scenario]) -> RunArrays:
    return engine.run(path4[1], duration=4.0)


@pytest.mark.slow
def test_lockstep_run_equals_engine(path4_separate: RunArrays, path4_engine: RunArrays) -> None:
    assert truth_difference(path4_separate, path4_engine) < TOLERANCE
    # what the followers published is the engine's too (no sample lost, none extra)
    for name in ('leader_estimate', 'effort', 'cmd', 'disturbance_estimate', 'pose',
                 'info_age'):
        got, want = getattr(path4_separate, name), getattr(path4_engine, name)
        assert not np.isnan(got).any(), name
        diff = got - want
        if name in ('leader_estimate', 'pose'):
            diff[..., 2] = wrap(diff[..., 2])
        assert np.abs(diff).max() < TOLERANCE, name


@pytest.mark.slow
def test_single_process_equals_separate_processes(
        module_tmp: Path, path4: tuple[Path, Scenario], path4_separate: RunArrays,
        path4_engine: RunArrays) -> None:
    single, log = run_recorded(module_tmp, path4[0], 'single', '--duration', '4',
                               '--single-process', '--storage', 'sqlite3', *EXACT_TIMEOUTS)
    assert '1 process(es)' in log
    assert truth_difference(single, path4_separate) < TOLERANCE
    assert truth_difference(single, path4_engine) < TOLERANCE


@pytest.mark.slow
def test_two_runs_on_different_domains_do_not_interfere(tmp_path: Path) -> None:
    duration = 2.0
    ref = engine.run(load_scenario(PAPER), duration=duration)
    first, second = next_domain_id(), next_domain_id()
    assert first != second
    with orchestrator(tmp_path, PAPER, '--duration', str(duration), '--record',
                      str(tmp_path / 'a'), '--no-figures', *EXACT_TIMEOUTS,
                      domain_id=first) as a, \
            orchestrator(tmp_path, PAPER, '--duration', str(duration), '--record',
                         str(tmp_path / 'b'), '--no-figures', *EXACT_TIMEOUTS,
                         domain_id=second) as b:
        a.wait(timeout=RUN_TIMEOUT_S)
        b.wait(timeout=RUN_TIMEOUT_S)
        assert a.returncode == 0, output(a)
        assert b.returncode == 0, output(b)
    for name in ('a', 'b'):
        run = bag.read_run(tmp_path / name / 'bag')
        assert truth_difference(run, ref) < TOLERANCE, name


def _wait_for_file_text(path: Path, text: str, proc: subprocess.Popen, timeout_s: float
                        ) -> None:
    """Wait until ``text`` appears in ``path`` (a node's log) while ``proc`` runs."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.is_file() and text in path.read_text(errors='replace'):
            return
        assert proc.poll() is None, output(proc)
        time.sleep(0.05)
    pytest.fail(f'{text!r} not in {path} after {timeout_s} s\n{output(proc)}')


def _graph(domain_id: int, topics: list[str], expected_endpoints: int, timeout_s: float
           ) -> dict[str, tuple[set[str], set[str]]]:
    """Return topic -> (publisher nodes, subscriber nodes) seen from a node of our own.

    Polls until ``expected_endpoints`` endpoints in total are visible with their node
    names (discovery of this node's participant takes its own time) or the timeout.
    """
    import rclpy
    from rclpy.context import Context

    from formation_control.ros.names import has_nameless

    def names(infos: list) -> set[str]:
        return {f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos}

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('graph_probe', context=context)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            graph = {t: (names(node.get_publishers_info_by_topic(t)),
                         names(node.get_subscriptions_info_by_topic(t))) for t in topics}
            seen = sum(len(p) + len(s) for p, s in graph.values())
            # an endpoint is discovered before the node it belongs to is known
            unknown = any(has_nameless(p | s) for p, s in graph.values())
            if (seen >= expected_endpoints and not unknown) or time.monotonic() > deadline:
                return graph
            time.sleep(0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.slow
def test_graph_has_exactly_the_configured_edges_and_sigint_leaves_a_bag(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, path4: tuple[Path, Scenario]
        ) -> None:
    config, scn = path4
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_LOG_DIR', str(tmp_path / 'ros_log'))
    domain_id = next_domain_id()
    record = tmp_path / 'rec'
    ids = scn.robot_ids
    follower = {i: f'/robot_{i}/follower' for i in ids}
    estimates = [f'/robot_{j}/leader_estimate' for j in ids]
    others = ['/leader/state'] + [f'/robot_{i}/{s}' for i in ids
                                  for s in ('pose', 'ground_truth', 'wheel_effort')]
    # endpoints of those topics, the recorder's included: an estimate has its publisher,
    # its neighbours and the recorder; /leader/state the leader, the linked followers and
    # the recorder; pose 3, ground_truth 2, wheel_effort 3 per robot
    expected = (sum(2 + len(scn.neighbours_of(j)) for j in ids)
                + 2 + int((scn.leader_links > 0).sum()) + 8 * len(ids))
    with orchestrator(tmp_path, config, '--duration', '60', '--record', str(record),
                      '--no-figures', domain_id=domain_id) as proc:
        _wait_for_file_text(record / 'logs' / 'plant.err', 'graph complete', proc, 60.0)
        graph = _graph(domain_id, estimates + others, expected, 20.0)
        for j in ids:
            publishers, subscribers = graph[f'/robot_{j}/leader_estimate']
            assert publishers == {follower[j]}
            assert subscribers - {'/recorder'} == {follower[i] for i in scn.neighbours_of(j)}
        publishers, subscribers = graph['/leader/state']
        assert publishers == {'/leader'}
        linked = {follower[f.id] for f in scn.followers if f.leader_link > 0}
        assert subscribers - {'/recorder'} == linked == {follower[1], follower[4]}
        for i in ids:
            assert graph[f'/robot_{i}/pose'] == ({'/plant'}, {follower[i], '/recorder'})
            assert graph[f'/robot_{i}/wheel_effort'] == ({follower[i]}, {'/plant', '/recorder'})
            assert graph[f'/robot_{i}/ground_truth'] == ({'/plant'}, {'/recorder'})
        # Ctrl-C in the middle of the run: a clean stop, a closed, readable bag
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        log = output(proc)
        assert proc.returncode == 130, log
        assert 'stopped by SIGINT' in log
    run = bag.read_run(record / 'bag')
    assert run.steps > 1
    assert not np.isnan(run.truth[:-1]).any()      # every step but maybe the last
    ref = engine.run(scn, duration=(run.steps - 1) * scn.scenario.control_period)
    assert np.abs(run.truth[:-1, :, :2] - ref.truth[:-1, :, :2]).max() < TOLERANCE


#: Deadline misses above which a realtime run says nothing about the control law.
MAX_MISSED_FRACTION = 0.2


def realtime_pace_lost(log: str, steps: int, followers: tuple[int, ...] | None = None
                       ) -> str | None:
    """Why a realtime run's formation error says nothing (the 100 Hz pace not held), or None.

    From the orchestrator's "deadline misses per follower" (of ``followers``, default all).
    A CPU-starved machine (two suites on two cores: 96 % missed, estimates 1 s stale) runs
    the laws on stale inputs; the formation bounds hold when the pace is held.
    """
    found = re.search(r'deadline misses per follower (\{[^}]*\})', log)
    assert found, log
    misses = {int(k): v for k, v in ast.literal_eval(found.group(1)).items()}
    worst = max(v for k, v in misses.items() if followers is None or k in followers)
    if worst > MAX_MISSED_FRACTION * steps:
        return (f'this machine missed {worst} of {steps} deadlines of a follower: too loaded '
                'to hold 100 Hz realtime')
    return None


@pytest.mark.slow
def test_realtime_run_converges(tmp_path: Path) -> None:
    run, log = run_recorded(tmp_path, PAPER, 'rt', '--mode', 'realtime', '--duration', '20')
    assert 'deadline misses per follower' in log
    # measured, not assumed: the claim is tested whenever the pace was held
    lost = realtime_pace_lost(log, len(run.t))
    if lost is not None:
        pytest.skip(lost)
    scn = load_scenario(PAPER)
    offsets = np.array([f.offset for f in scn.followers])
    last = np.flatnonzero(np.isfinite(run.truth[:, 0, 0]))[-1]
    slots = run.leader[last, :2] - offsets
    errors = np.hypot(*(run.truth[last, :, :2] - slots).T)
    assert run.t[last] >= 19.9
    assert (errors < 0.1).all(), errors


def test_bad_config_is_refused_before_anything_starts(tmp_path: Path) -> None:
    data = yaml.safe_load(PAPER.read_text())
    data['gains']['kinematic']['k1'] = -1.0
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(data))
    with orchestrator(tmp_path, bad, '--record', str(tmp_path / 'rec')) as proc:
        proc.wait(timeout=60)
        log = output(proc)
    assert proc.returncode == 2, log
    assert 'gains.kinematic.k1' in log
    assert not (tmp_path / 'rec').exists()


def test_node_refuses_a_bad_parameter(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, '-m', 'formation_control.nodes.follower_node', '--ros-args',
         '-r', '__ns:=/robot_2', '-p', f'scenario:={PAPER}', '-p', 'gains.dynamic.k4:=-2.0'],
        env=ros_env(tmp_path, next_domain_id()), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'gains.dynamic.k4: must be positive' in proc.stderr
