"""The ROS tool commands on live systems over DDS: record, replay, graph, markers, params.

Each system runs on its own ROS_DOMAIN_ID (test/dds_support.py), every process is reaped
even when a test fails, and every wait is on the ROS graph or on a process. Runs are a few
seconds of sim time of a scenario whose followers start about a metre from their slots, so
the formation converges within the run.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from dds_support import (
    PAPER,
    Processes,
    graph_probe,
    log_of,
    next_domain_id,
    wait_exit,
    wait_for_endpoints,
)
from rosbags.rosbag2 import Reader

from formation_control import bag
from formation_control.core import engine
from formation_control.core.angles import wrap
from formation_control.core.params import Scenario, load_scenario
from formation_control.core.recording import RunArrays
from formation_control.ros.names import STRING

pytestmark = pytest.mark.dds

DURATION_S = 3.0
#: Wall seconds any one system may take to run its few seconds of sim time.
RUN_TIMEOUT_S = 120.0
#: A lockstep DDS run equals the engine to round-off.
TOLERANCE = 1e-9
REPLAY_RATE = 2.0


def near_scenario(path: Path) -> Scenario:
    """Write the paper scenario with followers 2 and 3 starting ~1.1 m from their slots."""
    data = yaml.safe_load(PAPER.read_text())
    data['followers'][1]['initial_pose'] = [-5.0, -0.5, 0.0]
    data['followers'][2]['initial_pose'] = [-5.0, 8.5, 0.0]
    data['scenario']['name'] = 'near'
    data['scenario']['duration'] = DURATION_S
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return load_scenario(path)


def formation_errors(run: RunArrays, scn: Scenario, leader: np.ndarray) -> np.ndarray:
    """Distance of every follower to its slot (leader position - offset), per step."""
    offsets = np.array([f.offset for f in scn.followers])
    slots = leader[:, None, :2] - offsets[None, :, :]
    return np.hypot(*(run.truth[..., :2] - slots).transpose(2, 0, 1))


def truth_difference(run: RunArrays, ref: RunArrays) -> float:
    """Largest difference of the true states over all steps (headings wrapped)."""
    assert run.steps == ref.steps and run.robot_ids == ref.robot_ids
    diff = run.truth - ref.truth
    diff[..., 2] = wrap(diff[..., 2])
    assert not np.isnan(diff).any(), 'ground truth missing at some steps'
    return float(np.abs(diff).max())


def record_args(out: Path, domain_id: int, *extra: str) -> list[str]:
    """Command line of ``formation-control record`` standing in for the run's recorder."""
    return ['record', '--out', str(out), '--domain-id', str(domain_id), '--use-sim-time',
            '--node-name', 'recorder', *extra]


def stop_recorder(proc: object) -> str:
    """SIGINT a ``record`` process (its normal stop), wait, return its output."""
    import signal

    proc.send_signal(signal.SIGINT)
    assert wait_exit(proc, 30.0) == 0, log_of(proc)
    return log_of(proc)


@pytest.fixture(scope='module')
def module_tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp('tools')


@pytest.fixture(scope='module')
def near(module_tmp: Path) -> tuple[Path, Scenario]:
    config = module_tmp / 'near.yaml'
    return config, near_scenario(config)


@pytest.fixture(scope='module')
def near_engine(near: tuple[Path, Scenario]) -> RunArrays:
    return engine.run(near[1])


@pytest.fixture(scope='module')
def original(module_tmp: Path, near: tuple[Path, Scenario]) -> tuple[Path, str]:
    """Record a lockstep run live with ``formation-control record``: (bag, its output).

    The plant waits for a node named ``recorder`` subscribed to every topic of the run
    (as with ``run --record``), which ``record`` becomes once it has discovered them all.
    """
    out = module_tmp / 'original'
    domain_id = next_domain_id()
    with Processes(module_tmp, domain_id) as procs:
        recorder = procs.cli('record_original', *record_args(out, domain_id))
        nodes = procs.start_nodes(near[0], wait_for_recorder=True, exact=True)
        plant = nodes['plant'].process
        plant.wait(timeout=RUN_TIMEOUT_S)
        assert plant.returncode == 0, nodes['plant'].stderr_tail()
        procs.stop_nodes()
        log = stop_recorder(recorder)
    return out, log


@pytest.mark.slow
def test_record_captures_a_live_run_exactly(original: tuple[Path, str],
                                            near_engine: RunArrays) -> None:
    path, log = original
    assert 'stopped by SIGINT' in log and 'closed' in log
    run = bag.read_run(path)
    assert truth_difference(run, near_engine) < TOLERANCE
    for name in ('leader', 'leader_estimate', 'effort', 'cmd', 'pose'):
        assert not np.isnan(getattr(run, name)).any(), name
    with Reader(path) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
    # discovered from the graph, not from a list: the run's topics and the ROS ones
    assert topics['/robot_2/wheel_effort'] == 'sensor_msgs/msg/JointState'
    assert topics['/rosout'] == 'rcl_interfaces/msg/Log'
    assert counts['/clock'] == counts['/robot_3/ground_truth'] == near_engine.steps


@pytest.mark.slow
def test_recorded_metadata_has_the_offered_qos(original: tuple[Path, str]) -> None:
    text = (original[0] / 'metadata.yaml').read_text()
    metadata = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert metadata['version'] == 9 and metadata['storage_identifier'] == 'mcap'
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in metadata['topics_with_message_count']}
    for name in ('/leader/state', '/formation/scenario', '/robot_1/pose'):
        (profile,) = topics[name]['offered_qos_profiles']     # one publisher each
        assert profile['reliability'] == 'reliable', name
        assert profile['durability'] == 'transient_local', name
        assert profile['liveliness'] == 'automatic', name
    assert all(t['serialization_format'] == 'cdr' for t in topics.values())


@pytest.mark.slow
def test_live_bag_opens_in_the_independent_mcap_reader(original: tuple[Path, str],
                                                       near_engine: RunArrays) -> None:
    reader_mod = pytest.importorskip('mcap.reader', reason='mcap package not installed')
    (file,) = original[0].glob('*.mcap')
    with file.open('rb') as stream:
        reader = reader_mod.make_reader(stream)
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        counts: dict[str, int] = {}
        for _, channel, message in reader.iter_messages():
            assert channel.message_encoding == 'cdr'
            assert message.data[:2] == b'\x00\x01'      # CDR little endian, as DDS sent it
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    for schema in schemas.values():
        assert schema.encoding == 'ros2msg' and schema.data
    assert schemas['/leader/state'].name == 'nav_msgs/msg/Odometry'
    assert b'MSG: geometry_msgs/Pose' in schemas['/leader/state'].data
    assert schemas['/formation/scenario'].name == 'std_msgs/msg/String'
    assert counts['/clock'] == counts['/leader/state'] == near_engine.steps
    assert counts['/robot_2/cmd_vel'] == near_engine.steps
    assert counts['/formation/scenario'] == 1
    # the same counts rosbags (and ros2 bag info) read from the bag's metadata
    with Reader(original[0]) as rosbags_reader:
        assert counts == {c.topic: c.msgcount for c in rosbags_reader.connections
                          if c.msgcount}


@pytest.mark.slow
def test_replayed_leader_drives_live_followers_and_plant(
        module_tmp: Path, near: tuple[Path, Scenario], original: tuple[Path, str]) -> None:
    """Lockstep plant and followers, and a replay of the recorded /leader/state as leader.

    In lockstep the plant and followers need no clock from the replay: the followers take
    the leader state of step k by its stamp, whenever it arrives, so the replay (paced at
    --rate by the wall clock) paces the whole system. Named ``leader`` and a sim-time node
    (it then subscribes /clock like the leader), the replay is what the plant waits for on
    the graph. Given the same leader states, the run is the original run, to round-off.
    """
    config, scn = near
    source, _ = original
    out = module_tmp / 'replayed'
    domain_id = next_domain_id()
    with Processes(module_tmp, domain_id) as procs:
        recorder = procs.cli('record_replayed', *record_args(out, domain_id))
        # the replay starts when its publisher has matched, which under load may be seconds
        # after the plant's step 0; a source given up on changes the run by design, so the
        # wall-clock timeouts are made longer than the test's own bounds: exactness needs
        # nothing given up on
        patient = {'neighbour_timeout': 60.0, 'stall_timeout': 120.0}
        overrides = {f'/robot_{f.id}/follower': patient for f in scn.followers}
        overrides['/plant'] = {'follower_timeout': 90.0, 'stall_timeout': 120.0}
        nodes = procs.start_nodes(config, leader=False, wait_for_recorder=True,
                                  overrides=overrides)
        linked = [f'/robot_{f.id}/follower' for f in scn.followers if f.leader_link > 0]
        # every follower matched on its edges (cmd_vel advertised): the plant starts as soon
        # as the stand-in leader is on the graph, before the replay (paced by the wall
        # clock) runs more than future_tolerance ahead of it
        wait_for_endpoints(domain_id, [('subscription', '/leader/state', n) for n in linked]
                           + [('publisher', f'/robot_{f.id}/cmd_vel', f'/robot_{f.id}/follower')
                              for f in scn.followers], 60.0, alive=[recorder])
        player = procs.cli('replay', 'replay', str(source), '--topics', '/leader/state',
                           '--rate', str(REPLAY_RATE), '--wait-for-subscribers',
                           # the recorder and the linked followers: the replay's own graph,
                           # fresh, may not show them all yet, and what one misses of the
                           # (volatile) start it never gets
                           '--min-subscribers', str(len(linked) + 1),
                           '--domain-id', str(domain_id), '--node-name', 'leader',
                           '--ros-args', '-p', 'use_sim_time:=true')
        plant = nodes['plant'].process
        plant.wait(timeout=RUN_TIMEOUT_S)
        assert plant.returncode == 0, nodes['plant'].stderr_tail()
        assert wait_exit(player, 30.0) == 0, log_of(player)
        procs.stop_nodes()
        stop_recorder(recorder)
    played = log_of(player)
    assert f'{scn.steps} messages on 1 topics' in played, played
    wall_s = float(re.search(r' in ([0-9.]+) s wall', played).group(1))
    assert wall_s >= 0.9 * DURATION_S / REPLAY_RATE, played     # paced, not flooded
    replayed = bag.read_run(out)
    reference = bag.read_run(source)
    assert truth_difference(replayed, reference) < TOLERANCE
    errors = formation_errors(replayed, scn, reference.leader)
    assert (errors[-1] < 0.2).all() and (errors[-1] < 0.2 * errors[0]).all(), errors[[0, -1]]


@pytest.mark.slow
def test_replay_clock_drives_a_sim_time_leader(module_tmp: Path, near: tuple[Path, Scenario],
                                               original: tuple[Path, str]) -> None:
    """``replay --clock`` of the recorded run drives a live leader node on sim time.

    The clock ticks at each distinct timestamp of the bag (when the recorder received
    something, in its sim time), the leader publishes the state of each tick's step.
    """
    config, scn = near
    source, _ = original
    out = module_tmp / 'leader_on_replayed_clock'
    domain_id = next_domain_id()
    with Processes(module_tmp, domain_id) as procs:
        leader = procs.start('leader', [
            sys.executable, '-m', 'formation_control.nodes.leader_node', '--ros-args',
            '-p', f'scenario:={config}', '-p', 'use_sim_time:=true'])
        recorder = procs.cli('record_leader', 'record', '--out', str(out), '--topics',
                             '/leader/state', '--domain-id', str(domain_id))
        wait_for_endpoints(domain_id, [('subscription', '/clock', '/leader'),
                                       ('subscription', '/leader/state', '/bag_recorder')],
                           60.0, alive=[leader, recorder])
        player = procs.cli('replay_clock', 'replay', str(source), '--clock', '--topics',
                           '/clock', '--rate', '4', '--wait-for-subscribers', '--domain-id',
                           str(domain_id))
        assert wait_exit(player, 60.0) == 0, log_of(player)
        procs.reap_all()       # the leader's last messages are acknowledged: stop all
    with Reader(source) as reader:                  # the bag's time line
        timeline = sorted({t for _, t, _ in reader.messages()})
    clocks = int(re.search(r'and (\d+) /clock', log_of(player)).group(1))
    assert clocks == len(timeline), log_of(player)

    def leader_messages(path: Path) -> dict[int, bytes]:
        """Return the serialised /leader/state messages of a bag by header stamp."""
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic == '/leader/state']
            return {bag.stamp_ns(bag.TYPESTORE.deserialize_cdr(data, c.msgtype).header.stamp):
                    bytes(data) for c, _, data in reader.messages(connections=conns)}

    # the leader stepped on the ticks of the replayed clock, to the end, with the original
    # values; at 400 ticks per wall second its keep-last-100 /clock reader may drop a few
    # while it is busy at its start, so not every tick is required
    period_ns = round(scn.scenario.control_period * 1e9)
    ticks = {(t + period_ns // 2) // period_ns * period_ns for t in timeline}
    followed, recorded = leader_messages(out), leader_messages(source)
    assert set(followed) <= ticks
    assert max(followed) == max(ticks)
    assert len(followed) >= 0.95 * len(ticks), sorted(ticks - set(followed))
    assert all(followed[t] == recorded[t] for t in followed)


# -- a running lockstep system: graph, markers -------------------------------------------


@pytest.fixture(scope='module')
def running_system(module_tmp: Path) -> tuple[int, Processes]:
    """Run the paper scenario over DDS, lockstep, long enough to outlive its tests."""
    domain_id = next_domain_id()
    with Processes(module_tmp, domain_id) as procs:
        nodes = procs.start_nodes(PAPER, duration=600.0)
        wait_for_endpoints(domain_id, [('publisher', '/robot_3/leader_estimate',
                                        '/robot_3/follower'),
                                       ('subscription', '/leader/state', '/robot_1/follower')],
                           60.0, alive=[nodes['plant'].process])
        yield domain_id, procs


def _different_topology(path: Path, change: str) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    if change == 'path_graph':          # robots 1 and 3 no longer talk
        data['graph']['adjacency'] = [[0, 1, 0], [1, 0, 1], [0, 1, 0]]
    else:                               # robot 2 hears the leader too
        data['followers'][1]['leader_link'] = 1.0
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.slow
def test_graph_matches_the_running_lockstep_system(running_system: tuple[int, Processes]
                                                   ) -> None:
    domain_id, procs = running_system
    check = procs.cli('graph_match', 'graph', '--config', str(PAPER), '--domain-id',
                      str(domain_id), '--timeout', '30')
    assert wait_exit(check, 60.0) == 0, log_of(check)
    text = log_of(check)
    assert 'the live graph matches the configured topology (paper, 3 followers)' in text
    assert re.search(r'/robot_1/follower +x +\. +x +x +ok', text), text
    assert re.search(r'/robot_2/follower +\. +x +\. +x +ok', text), text


@pytest.mark.slow
@pytest.mark.parametrize('change, cell', [('path_graph', 'EXTRA'), ('leader_link', 'MISSING')])
def test_graph_of_a_different_topology_is_a_mismatch(
        module_tmp: Path, running_system: tuple[int, Processes], change: str, cell: str
        ) -> None:
    domain_id, procs = running_system
    config = _different_topology(module_tmp / f'{change}.yaml', change)
    check = procs.cli(f'graph_{change}', 'graph', '--config', str(config), '--domain-id',
                      str(domain_id), '--timeout', '3')
    assert wait_exit(check, 60.0) == 1, log_of(check)
    text = log_of(check)
    assert 'MISMATCH' in text and cell in text, text


@pytest.mark.slow
def test_markers_node_draws_the_running_formation(running_system: tuple[int, Processes]
                                                  ) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from visualization_msgs.msg import Marker, MarkerArray

    domain_id, procs = running_system
    markers = procs.start('markers', [sys.executable, '-m',
                                      'formation_control.nodes.markers_node'])
    received: list[MarkerArray] = []
    with graph_probe(domain_id, 'markers_probe') as node:
        node.create_subscription(MarkerArray, '/formation/markers', received.append, 10)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        deadline = time.monotonic() + 60.0

        def complete() -> bool:
            # the first arrays may come before the first /leader/state, or before the
            # subscription to a robot's ground truth has matched (each is discovered on its
            # own; under load seconds apart): wait until the leader and every robot are drawn
            if len(received) < 3:
                return False
            drawn = {(m.ns, m.id) for m in received[-1].markers}
            return ('leader', 0) in drawn and all(('robots', i) in drawn for i in (1, 2, 3))
        while not complete() and time.monotonic() < deadline:
            assert markers.poll() is None, log_of(markers)
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown(timeout_sec=0)
    assert complete(), log_of(markers)
    latest = received[-1].markers
    by_ns: dict[str, list[Marker]] = {}
    for marker in latest:
        by_ns.setdefault(marker.ns, []).append(marker)
        assert marker.header.frame_id == 'world'
    assert sorted(m.id for m in by_ns['robots']) == [1, 2, 3]
    assert all(m.type == Marker.ARROW for m in by_ns['robots'] + by_ns['leader'])
    (edges,) = by_ns['edges']
    assert edges.type == Marker.LINE_LIST and len(edges.points) == 6     # complete graph K3
    (links,) = by_ns['leader_links']
    assert len(links.points) == 2                                        # only robot 1
    stamps = [m.markers[0].header.stamp.sec * 10**9 + m.markers[0].header.stamp.nanosec
              for m in received]
    # at most one drawing per 0.1 s of sim time (10 Hz), in order: each at the first
    # message at or after the next multiple of 0.1 s (the latest-only subscriptions may
    # skip messages when the node is slow, so not always at the multiple itself)
    slots = [stamp // 100_000_000 for stamp in stamps]
    assert all(a < b for a, b in zip(slots[:-1], slots[1:], strict=True)), stamps


@pytest.mark.slow
def test_record_ends_by_duration_and_by_sigterm_with_a_readable_bag(
        module_tmp: Path, running_system: tuple[int, Processes]) -> None:
    import signal

    domain_id, procs = running_system
    timed_out, terminated = module_tmp / 'by_duration', module_tmp / 'by_sigterm'
    # --duration counts from the command's start: under load, start-up and discovery can
    # take seconds of it before the first message
    timed = procs.cli('record_duration', 'record', '--out', str(timed_out), '--duration',
                      '8', '--topics', '/clock', '/leader/state', '--domain-id', str(domain_id),
                      '--storage', 'sqlite3')
    stopped = procs.cli('record_sigterm', 'record', '--out', str(terminated), '--domain-id',
                        str(domain_id), '--node-name', 'stopped_by_sigterm')
    # a topic of someone else's, with a type that is not in rosbags' typestore (Jazzy's
    # nav_msgs/Goals): its definition comes from share/nav_msgs/msg/Goals.msg
    from nav_msgs.msg import Goals
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, QoSProfile

    with graph_probe(domain_id, 'goals_publisher') as node:
        goals = node.create_publisher(Goals, '/planner/goals', QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        wait_for_endpoints(domain_id, [
            ('subscription', '/robot_3/ground_truth', '/stopped_by_sigterm'),
            ('subscription', '/planner/goals', '/stopped_by_sigterm')], 60.0, alive=[stopped])
        # the recorder on the graph is not yet the recorder matched by this writer: with no
        # reader matched, "all acked" is true at once and the message left with the probe
        deadline = time.monotonic() + 60.0
        while goals.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)           # matching happens in Fast DDS's own threads
        assert goals.get_subscription_count() >= 1, 'the recorder never matched'
        goals.publish(Goals())
        assert goals.wait_for_all_acked(Duration(seconds=10))
    stopped.send_signal(signal.SIGTERM)
    assert wait_exit(stopped, 30.0) == 0, log_of(stopped)
    assert wait_exit(timed, 60.0) == 0, log_of(timed)
    assert 'stopped by SIGTERM' in log_of(stopped)
    assert 'stopped by the end of --duration' in log_of(timed)
    with Reader(timed_out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert set(counts) == {'/clock', '/leader/state'} and min(counts.values()) > 10, counts
    with Reader(terminated) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert {'/clock', '/robot_3/ground_truth', '/formation/scenario'} <= set(topics)
        assert topics['/planner/goals'].msgtype == 'nav_msgs/msg/Goals'
        assert topics['/planner/goals'].msgcount == 1
        assert 'MSG: geometry_msgs/PoseStamped' in topics['/planner/goals'].msgdef.data


@pytest.mark.slow
def test_replay_loops_until_sigterm(module_tmp: Path) -> None:
    import signal

    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    source = module_tmp / 'five_strings'
    with bag.BagWriter(source) as writer:
        writer.add_topic('/chatter', STRING)
        for k in range(5):
            writer.write('/chatter', 1_000 + k * 50_000_000,
                         bag.TYPESTORE.types[STRING](f'hello {k}'))
    domain_id = next_domain_id()
    received: list[str] = []
    with Processes(module_tmp, domain_id) as procs, graph_probe(domain_id) as node:
        node.create_subscription(String, '/chatter', lambda m: received.append(m.data), 50)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        player = procs.cli('replay_loop', 'replay', str(source), '--loop',
                           '--wait-for-subscribers', '--domain-id', str(domain_id))
        deadline = time.monotonic() + 60.0
        while len(received) < 12 and time.monotonic() < deadline:     # over two passes
            assert player.poll() is None, log_of(player)
            executor.spin_once(timeout_sec=0.1)
        player.send_signal(signal.SIGTERM)
        assert wait_exit(player, 30.0) == 0, log_of(player)
        executor.shutdown(timeout_sec=0)
    assert received[:7] == [f'hello {k}' for k in (0, 1, 2, 3, 4, 0, 1)], received
    assert 'stopped by SIGTERM' in log_of(player)
    assert re.search(r'\(([2-9]|\d\d+) complete pass', log_of(player)), log_of(player)


# -- params --------------------------------------------------------------------------------


def test_every_node_accepts_the_generated_params_file(
        module_tmp: Path, near: tuple[Path, Scenario], monkeypatch: pytest.MonkeyPatch
        ) -> None:
    """Each node, given ``formation-control params``'s file, declares every key in it.

    rclpy silently ignores a params-file key that its node does not declare, so a wrong
    name would go unnoticed: every key must be a declared parameter with the file's value.
    """
    import rclpy
    from rclpy.context import Context

    from formation_control import cli
    from formation_control.nodes.follower_node import FollowerNode
    from formation_control.nodes.leader_node import LeaderNode
    from formation_control.nodes.markers_node import MarkersNode
    from formation_control.nodes.plant_node import PlantNode

    config, scn = near
    params_path = module_tmp / 'params.yaml'
    assert cli.main(['params', '--config', str(config), '--out', str(params_path)]) == 0
    sections = yaml.safe_load(params_path.read_text())
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_LOG_DIR', str(module_tmp / 'ros_log'))
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(params_path)], context=context,
               domain_id=next_domain_id())
    factories = {'/plant': lambda: PlantNode(context=context),
                 '/leader': lambda: LeaderNode(context=context),
                 '/markers': lambda: MarkersNode(context=context)}
    for rid in scn.robot_ids:
        factories[f'/robot_{rid}/follower'] = lambda rid=rid: FollowerNode(
            namespace=f'/robot_{rid}', context=context)
    assert set(sections) == set(factories)
    try:
        for name, factory in factories.items():
            node = factory()
            try:
                assert node.get_fully_qualified_name() == name
                for key, value in sections[name]['ros__parameters'].items():
                    assert node.has_parameter(key), f'{name} does not declare {key}'
                    assert node.get_parameter(key).value == value, (name, key)
            finally:
                node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
