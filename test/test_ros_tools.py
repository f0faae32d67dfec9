"""The ROS tool commands' logic without DDS: graph comparison, QoS, types, markers, params."""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import pytest
import yaml
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as T
from rosgraph_msgs.msg import Clock

from formation_control import bag, cli
from formation_control.core.config import ConfigError
from formation_control.core.params import Scenario, load_scenario
from formation_control.nodes import markers_node
from formation_control.ros import codec, interfaces, qos
from formation_control.ros.names import estimate_age_topic, estimate_topic
from formation_control.ros.recorder import is_hidden_topic
from formation_control.tools import graph, params_file, replay

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config' / 'paper.yaml'
INFINITE = T(9223372036, 854775807)


@pytest.fixture(scope='module')
def paper() -> Scenario:
    return load_scenario(PAPER)


# -- graph --------------------------------------------------------------------------------


def _paper_graph(**changes: object) -> graph.LiveGraph:
    """Return the paper system's live graph (a recorder hears all), with changes."""
    est = estimate_topic
    subscribers = {
        '/leader/state': {'/robot_1/follower', '/recorder'},
        est(1): {'/robot_2/follower', '/robot_3/follower', '/recorder'},
        est(2): {'/robot_1/follower', '/robot_3/follower', '/recorder'},
        est(3): {'/robot_1/follower', '/robot_2/follower', '/recorder'},
    }
    publishers = {'/leader/state': {'/leader'},
                  **{est(i): {f'/robot_{i}/follower'} for i in (1, 2, 3)}}
    nodes = {'/leader', '/plant', '/recorder', *(f'/robot_{i}/follower' for i in (1, 2, 3))}
    subscribers.update(changes.get('subscribers', {}))
    publishers.update(changes.get('publishers', {}))
    for endpoints in (subscribers, publishers):     # each estimate's age goes the same way
        for topic in [t for t in endpoints if graph._estimate_source(t) is not None]:
            if not topic.endswith('_age'):
                endpoints.setdefault(topic + '_age', set(endpoints[topic]))
    return graph.live_graph_from_mapping(subscribers, publishers,
                                               changes.get('nodes', nodes))


def test_graph_of_the_configured_system_matches(paper: Scenario) -> None:
    report = graph.compare(paper, _paper_graph())
    assert report.matches and not report.missing
    assert report.rows[1] == {'leader': 'x', 1: '.', 2: 'x', 3: 'x'}
    assert report.rows[2] == {'leader': '.', 1: 'x', 2: '.', 3: 'x'}
    assert report.others == {'/recorder': ['leader', 1, 2, 3]}
    text = graph.format_report(paper, report)
    assert 'matches the configured topology (paper, 3 followers)' in text
    assert '/recorder: leader, robot_1, robot_2, robot_3' in text


def test_graph_edge_is_the_estimate_and_its_age(paper: Scenario) -> None:
    # robot 1 does not hear robot 2's age (half an edge: missing); robot 3 hears its own
    # age (not an edge of the graph: extra)
    live = _paper_graph(subscribers={
        estimate_age_topic(2): {'/robot_3/follower', '/recorder'},
        estimate_age_topic(3): {'/robot_1/follower', '/robot_2/follower', '/robot_3/follower'}})
    report = graph.compare(paper, live)
    assert report.rows[1][2] == graph.MISSING and report.missing
    assert report.rows[3][3] == graph.EXTRA and report.row_status[3] == 'mismatch'
    assert report.rows[2] == {'leader': '.', 1: 'x', 2: '.', 3: 'x'}


def test_graph_extra_edge_is_a_final_mismatch(paper: Scenario) -> None:
    live = _paper_graph(subscribers={'/leader/state': {'/robot_1/follower',
                                                       '/robot_2/follower'}})
    report = graph.compare(paper, live)
    assert not report.matches and not report.missing      # nothing to wait for
    assert report.rows[2]['leader'] == graph.EXTRA
    assert report.row_status[2] == 'mismatch' and report.differences == 1
    assert 'MISMATCH: 1 difference(s)' in graph.format_report(paper, report)


def test_graph_missing_edge_and_missing_node(paper: Scenario) -> None:
    est = estimate_topic
    live = _paper_graph(subscribers={est(3): {'/robot_1/follower'}})
    report = graph.compare(paper, live)
    assert report.missing and report.rows[2][3] == graph.MISSING
    gone = _paper_graph(
        subscribers={est(1): {'/robot_2/follower'}, est(2): {'/robot_1/follower'},
                     est(3): {'/robot_1/follower', '/robot_2/follower'}},
        publishers={est(3): set()},
        nodes={'/leader', '/robot_1/follower', '/robot_2/follower'})
    report = graph.compare(paper, gone)
    assert report.row_status[3] == 'not running'
    assert report.publisher_status[est(3)] == ([], 'missing /robot_3/follower')


def test_graph_unknown_follower_and_foreign_publisher(paper: Scenario) -> None:
    est = estimate_topic
    live = _paper_graph(subscribers={est(9): {'/robot_1/follower'}},
                        publishers={est(9): {'/robot_9/follower'},
                                    '/leader/state': {'/leader', '/rosbag2_player'}})
    report = graph.compare(paper, live)
    assert 9 in report.columns and report.rows[1][9] == graph.EXTRA
    assert report.row_status[9] == 'not configured'
    assert report.publisher_status['/leader/state'][1] == 'unexpected /rosbag2_player'
    assert report.publisher_status[est(9)][1] == 'not configured'
    assert not report.matches


def test_graph_lists_foreign_publishers_of_every_input(paper: Scenario) -> None:
    clean = _paper_graph(publishers={'/clock': {'/plant'}, '/robot_2/wheel_effort':
                                     {'/robot_2/follower'}})
    assert graph.compare(paper, clean).matches
    live = _paper_graph(publishers={
        '/clock': {'/plant', '/clock_jumper'}, '/formation/scenario': {'/plant', '/evil'},
        '/robot_2/wheel_effort': {'/robot_2/follower', '/pusher'}})
    report = graph.compare(paper, live)
    assert report.publisher_status['/clock'] == (['/clock_jumper', '/plant'],
                                                 'unexpected /clock_jumper')
    assert report.publisher_status['/formation/scenario'][1] == 'unexpected /evil'
    assert report.publisher_status['/robot_2/wheel_effort'][1] == 'unexpected /pusher'
    assert report.differences == 3 and not report.missing
    text = graph.format_report(paper, report)
    assert '/robot_2/wheel_effort' in text and 'unexpected /pusher' in text


# -- record -------------------------------------------------------------------------------


def test_offered_qos_is_the_typed_rosbags_value() -> None:
    profile = QoSProfile(depth=7, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    profile.deadline = Duration(seconds=1, nanoseconds=5)
    parsed = qos.bag_qos(profile)
    assert isinstance(parsed, Qos)
    assert parsed.history == QosHistory.KEEP_LAST and parsed.depth == 7
    assert parsed.reliability == QosReliability.RELIABLE
    assert parsed.durability == QosDurability.TRANSIENT_LOCAL
    assert parsed.deadline == T(1, 5)
    assert parsed.liveliness == QosLiveliness.SYSTEM_DEFAULT
    # an infinite duration (as discovered endpoints report it) is stored as rosbag2 does
    profile.lifespan = Duration(nanoseconds=2**63 - 1)
    assert qos.bag_qos(profile).lifespan == INFINITE


def test_offered_qos_is_stored_in_the_bag(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Reader

    offered = QoSProfile(depth=3, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with bag.BagWriter(tmp_path / 'q') as writer:
        writer.add_topic('/latched', 'std_msgs/msg/String', [qos.bag_qos(offered)])
    with Reader(tmp_path / 'q') as reader:
        (conn,) = reader.connections
    assert conn.ext.offered_qos_profiles == [qos.bag_qos(offered)]


def test_subscription_qos_matches_every_offer() -> None:
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    volatile_best_effort = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    matched = qos.subscription_qos([latched])
    assert (matched.reliability, matched.durability) == (ReliabilityPolicy.RELIABLE,
                                                         DurabilityPolicy.TRANSIENT_LOCAL)
    matched = qos.subscription_qos([latched, volatile_best_effort])
    assert (matched.reliability, matched.durability) == (ReliabilityPolicy.BEST_EFFORT,
                                                         DurabilityPolicy.VOLATILE)
    assert matched.depth == qos.RECORDER_DEPTH


def test_hidden_topics() -> None:
    assert is_hidden_topic('/_private/x') and is_hidden_topic('/a/_b')
    assert not is_hidden_topic('/robot_1/pose')


def test_unknown_message_type_is_read_from_share_msg(tmp_path: Path) -> None:
    msg_dir = tmp_path / 'share' / 'fc_test_msgs' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Inner.msg').write_text('float64 value\n')
    (msg_dir / 'Outer.msg').write_text('# a comment\nint32 LIMIT=3\ngeometry_msgs/Point at\n'
                                       'Inner[] inner\nfc_test_msgs/Inner[2] pair\n')
    interfaces.ensure_message_type('fc_test_msgs/msg/Outer', [tmp_path])
    assert {'fc_test_msgs/msg/Outer', 'fc_test_msgs/msg/Inner'} <= set(bag.TYPESTORE.types)
    with bag.BagWriter(tmp_path / 'b') as writer:      # the bag stores its definition
        writer.add_topic('/outer', 'fc_test_msgs/msg/Outer')
    with pytest.raises(ValueError, match='no definition of fc_test_msgs/msg/Missing'):
        interfaces.ensure_message_type('fc_test_msgs/msg/Missing', [tmp_path])
    interfaces.ensure_message_type('nav_msgs/msg/Odometry', [])      # known: nothing to read


# -- replay -------------------------------------------------------------------------------


def _qos(reliability: QosReliability, durability: QosDurability, depth: int = 0) -> Qos:
    return Qos(QosHistory.UNKNOWN, depth, reliability, durability, INFINITE, INFINITE,
               QosLiveliness.AUTOMATIC, INFINITE, False)


def test_merged_qos_serves_every_recorded_reader() -> None:
    assert qos.replay_qos([]) == qos.TopicQos(True, False, qos.REPLAY_MIN_DEPTH)
    latched = _qos(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)
    best_effort = _qos(QosReliability.BEST_EFFORT, QosDurability.VOLATILE, depth=500)
    assert qos.replay_qos([latched]) == qos.TopicQos(True, True, qos.REPLAY_MIN_DEPTH)
    assert qos.replay_qos([best_effort]) == qos.TopicQos(False, False, 500)
    assert qos.replay_qos([latched, best_effort]) == qos.TopicQos(True, True, 500)
    profile = qos.TopicQos(False, True, 7).profile()
    assert (profile.reliability, profile.durability, profile.depth) == (
        ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL, 7)


def test_playback_offset_scales_with_the_rate() -> None:
    assert replay.playback_offset(3_000_000_000, 1_000_000_000, 1.0) == 2.0
    assert replay.playback_offset(3_000_000_000, 1_000_000_000, 4.0) == 0.5
    assert replay.playback_offset(0, 1_000_000_000, 1.0) == 0.0


@pytest.mark.parametrize('t_ns', [0, 1, 1_234_567_890_123, 2**31 * 10**9 - 1])
def test_clock_cdr_is_what_rclpy_reads(t_ns: int) -> None:
    msg = deserialize_message(codec.encode_clock(t_ns), Clock)
    assert msg.clock.sec * 10**9 + msg.clock.nanosec == t_ns


def test_select_connections(tmp_path: Path) -> None:
    class Conn:
        def __init__(self, topic: str) -> None:
            self.topic = topic

    conns = [Conn('/clock'), Conn('/leader/state'), Conn('/robot_1/pose')]
    assert [c.topic for c in replay.select_connections(conns, None, False)] == [
        '/clock', '/leader/state', '/robot_1/pose']
    assert [c.topic for c in replay.select_connections(conns, None, True)] == [
        '/leader/state', '/robot_1/pose']
    assert replay.select_connections(conns, ['/clock'], True) == []      # clock only
    with pytest.raises(ConfigError, match='not in the bag: /nope'):
        replay.select_connections(conns, ['/leader/state', '/nope'], False)


# -- markers ------------------------------------------------------------------------------


def test_formation_markers(paper: Scenario) -> None:
    from visualization_msgs.msg import Marker

    leader = (10.0, 4.0, 0.0)
    robots = {1: (7.5, 4.0, 0.1), 2: (5.0, 0.0, -0.2), 3: (5.0, 8.0, 3.0)}
    array = markers_node.formation_markers(paper, leader, robots, 1_500_000_000)
    by_key = {(m.ns, m.id): m for m in array.markers}
    assert all(m.header.frame_id == 'world' for m in array.markers)
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) == (1, 500_000_000)
               for m in array.markers)
    arrow = by_key[('robots', 3)]
    assert arrow.type == Marker.ARROW and (arrow.pose.position.x, arrow.pose.position.y) == (
        5.0, 8.0)
    assert arrow.pose.orientation.z == pytest.approx(0.997494986604054)   # sin(1.5)
    for spec in paper.followers:             # slot = leader position - offset (eq 30)
        slot = by_key[('slots', spec.id)].pose.position
        assert (slot.x, slot.y) == (10.0 - spec.offset[0], 4.0 - spec.offset[1])
    assert by_key[('leader', 0)].type == Marker.ARROW
    assert by_key[('labels', 2)].text == 'robot_2'
    edges = by_key[('edges', 0)]
    assert edges.type == Marker.LINE_LIST and len(edges.points) == 6      # K3: 3 edges
    links = by_key[('leader_links', 0)]
    assert [(p.x, p.y) for p in links.points] == [(10.0, 4.0), (7.5, 4.0)]   # a_10 only
    assert len(by_key[('slot_errors', 0)].points) == 6


def test_formation_markers_before_everything_is_known(paper: Scenario) -> None:
    from visualization_msgs.msg import Marker

    array = markers_node.formation_markers(paper, None, {2: (0.0, 0.0, 0.0)}, 0)
    by_key = {(m.ns, m.id): m for m in array.markers}
    assert ('leader', 0) not in by_key and ('slots', 2) not in by_key
    assert ('robots', 2) in by_key and ('robots', 1) not in by_key
    for ns in ('edges', 'leader_links', 'slot_errors'):
        assert by_key[(ns, 0)].action == Marker.DELETE      # no empty LINE_LIST


# -- params and the command line ------------------------------------------------------------


def test_params_file_has_the_orchestrators_sections(tmp_path: Path) -> None:
    out = tmp_path / 'params.yaml'
    assert cli.main(['params', '--config', str(PAPER), '--out', str(out)]) == 0
    params = yaml.safe_load(out.read_text())
    assert list(params) == ['/plant', '/leader', '/robot_1/follower', '/robot_2/follower',
                            '/robot_3/follower', '/markers']
    assert all(set(section) == {'ros__parameters'} for section in params.values())
    follower = params['/robot_2/follower']['ros__parameters']
    assert follower['robot_id'] == 2 and follower['use_sim_time'] is True
    assert follower['scenario'] == str(PAPER.resolve())
    assert params['/plant']['ros__parameters']['duration'] == 30.0
    realtime = params_file.run_parameters(PAPER, 'realtime', 5.0)
    assert realtime['/plant']['ros__parameters']['mode'] == 'realtime'
    assert realtime['/plant']['ros__parameters']['duration'] == 5.0


def test_params_file_of_a_namespaced_fleet(tmp_path: Path) -> None:
    out = tmp_path / 'params.yaml'
    assert cli.main(['params', '--config', str(PAPER), '--out', str(out),
                     '--namespace', 'fleet_a']) == 0
    text = out.read_text()
    assert '-r /clock:=/fleet_a/clock' in text and '-r __ns:=/fleet_a/robot_1' in text
    assert list(yaml.safe_load(text)) == [
        '/fleet_a/plant', '/fleet_a/leader', '/fleet_a/robot_1/follower',
        '/fleet_a/robot_2/follower', '/fleet_a/robot_3/follower', '/fleet_a/markers']


def test_params_refuses_a_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = yaml.safe_load(PAPER.read_text())
    data['gains']['kinematic']['k1'] = -1.0
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(data))
    assert cli.main(['params', '--config', str(bad)]) == 2
    assert 'gains.kinematic.k1' in capsys.readouterr().err


def test_ros_args_only_for_the_ros_tools(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        cli.main(['report', 'x', '--out', 'y', '--ros-args', '-p', 'a:=1'])
    assert '--ros-args is only accepted by' in capsys.readouterr().err
    args = cli.build_parser().parse_args(['replay', 'bag', '--wait-for-subscribers'])
    assert args.wait_for_subscribers == [] and args.node_name == replay.DEFAULT_NODE_NAME


def test_tool_options_are_checked_before_ros_starts(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'exists'
    bag_dir.mkdir()
    for argv in (['record', '--out', str(bag_dir)],
                 ['record', '--out', str(tmp_path / 'new'), '--duration', '0'],
                 ['replay', str(tmp_path), '--rate', '1'],
                 ['replay', str(tmp_path), '--rate', '0'],
                 ['graph', '--timeout', '0'],
                 ['graph', '--domain-id', '500']):
        assert cli.main(argv) == 2, argv
    assert not (tmp_path / 'new').exists()


def test_graph_timeout_argument_default() -> None:
    parser = argparse.ArgumentParser()
    graph.add_arguments(parser, str(PAPER))
    assert parser.parse_args([]).timeout == graph.TIMEOUT_S


def test_replay_waits_for_as_many_subscriptions_as_it_is_told(capsys: pytest.CaptureFixture
                                                                ) -> None:
    """--min-subscribers: what the replay's own graph does not show yet is waited for too."""

    class Publisher:
        def __init__(self, matched: int) -> None:
            self.matched = matched

        def get_subscription_count(self) -> int:
            return self.matched

    class Graph:
        def __init__(self, shown: int) -> None:
            self.shown = shown

        def count_subscribers(self, topic: str) -> int:
            return self.shown

    player = object.__new__(replay.Player)
    for matched, shown, at_least, waiting in [(0, 0, 1, True), (1, 1, 1, False),
                                              (1, 2, 1, True), (1, 1, 2, True),
                                              (2, 1, 2, False), (3, 3, 2, False)]:
        player.all_publishers = lambda m=matched: [('/leader/state', Publisher(m))]
        player.node = Graph(shown)
        assert player.unmatched(['/leader/state'], at_least) == (
            ['/leader/state'] if waiting else []), (matched, shown, at_least)
    assert cli.main(['replay', 'bag', '--min-subscribers', '0']) == 2
    assert '--min-subscribers: must be in 1..1000, got 0\n' in capsys.readouterr().err


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_draws_on_a_terminal_only() -> None:
    from formation_control.tools.study import ProgressBar

    piped, terminal = io.StringIO(), _Terminal()
    for stream in (piped, terminal):
        bar = ProgressBar('run', stream=stream)
        bar.started -= 2.0          # as if the run had taken more than a second already
        for done in range(0, 101, 10):
            bar(done, 100)
    assert piped.getvalue() == ''
    assert terminal.getvalue().endswith('run [##############################] 100%\n')
