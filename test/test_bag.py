"""Tests of formation_control.bag: rosbag2 write / read of a RunArrays."""

from __future__ import annotations

import sqlite3
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as T
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from formation_control import bag
from formation_control.bag import BagWriter, read_run, write_run
from formation_control.core.recording import RunArrays
from formation_control.ros import codec

TS = get_typestore(Stores.ROS2_JAZZY)
PERIOD = 0.01
ARRAY_FIELDS = ('leader', 'truth', 'pose', 'leader_estimate', 'state_estimate',
                'disturbance_estimate', 'disturbance', 'cmd', 'effort', 'info_age')
#: Columns holding a heading (they travel as quaternions, so compare to ~1e-15).
THETA_COLUMN = {'leader': 2, 'truth': 2, 'pose': 2, 'leader_estimate': 2, 'state_estimate': 2}


def make_run(steps: int = 500, ids: tuple[int, ...] = (1, 3, 2)) -> RunArrays:
    """Build a synthetic run with analytic signals and a few NaN holes."""
    scenario = {
        'scenario': {'duration': steps * PERIOD, 'control_period': PERIOD, 'name': 'synthetic'},
        'followers': [{'id': i, 'offset': [3.0 * i, (-1.0) ** i], 'leader_link': i == 1}
                      for i in ids],
        'gains': {'kinematic': {'k1': 2.0, 'k2': 4.0, 'k3': 4.0, 'A': 1.0, 'B': 1.0}},
        'graph': {'adjacency': [[0, 1, 0], [1, 0, 1], [0, 1, 0]]},
    }
    run = RunArrays.empty(steps, list(ids), scenario, PERIOD)
    t = run.t
    n = len(ids)
    run.leader[:] = np.stack([1 + t, 4 + 0.5 * np.sin(t), np.arctan2(0.5 * np.cos(t), 1.0),
                              1 - np.exp(-2 * t), 0.3 * np.cos(t)], axis=1)
    for j in range(n):
        ph = 0.7 * (j + 1)
        # headings spanning the whole (-pi, pi] range, plus the ends exactly
        theta = np.angle(np.exp(1j * (ph + 0.05 * np.arange(steps) * (j + 1))))
        theta[:2] = (np.pi, -np.pi)
        state = np.stack([np.cos(t + ph) * 5, np.sin(t * ph), theta, 1 / (1 + t), np.sin(3 * t)],
                         axis=1)
        run.truth[:, j] = state
        run.pose[:, j] = state[:, :3] + 1e-3 * np.cos(7 * t)[:, None]
        run.pose[:, j, 2] = np.angle(np.exp(1j * run.pose[:, j, 2]))
        run.leader_estimate[:, j] = run.leader + 0.1 * np.exp(-t)[:, None] * (j + 1)
        run.state_estimate[:, j] = state + 1e-2 * np.sin(11 * t + j)[:, None]
        run.state_estimate[:, j, 2] = np.angle(np.exp(1j * run.state_estimate[:, j, 2]))
        run.disturbance[:, j] = np.stack([np.sin(t), np.cos(2 * t)], axis=1) * (j + 1)
        run.disturbance_estimate[:, j] = run.disturbance[:, j] * (1 - np.exp(-3 * t))[:, None]
        run.cmd[:, j] = np.stack([np.tanh(t - j), 0.2 * np.sin(5 * t)], axis=1)
        run.effort[:, j] = np.stack([np.cos(t), -np.sin(t) * 1e-7], axis=1)
        run.info_age[:, j] = 0.01 * (j + 1) * (np.arange(steps) % 7)   # 0 at times
    # holes: a whole sample missing, and a partly-NaN sample (which must still roundtrip)
    run.cmd[10, 1] = np.nan
    run.leader_estimate[20:25, 2] = np.nan
    run.info_age[20:25, 2] = np.nan          # it travels with the leader estimate
    run.leader[30] = np.nan
    run.effort[40, 0, 1] = np.nan
    run.wall_s = 0.123456789
    return run


def assert_runs_equal(a: RunArrays, b: RunArrays) -> None:
    """Assert two runs are equal: exact, headings to 1e-15, NaNs in the same places."""
    np.testing.assert_array_equal(a.t, b.t)
    assert a.robot_ids == b.robot_ids
    assert a.scenario == b.scenario
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
        col = THETA_COLUMN.get(name)
        if col is None:
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            rest = [c for c in range(x.shape[-1]) if c != col]
            np.testing.assert_array_equal(x[..., rest], y[..., rest], err_msg=name)
            np.testing.assert_allclose(x[..., col], y[..., col], rtol=0, atol=2e-15,
                                       err_msg=name)


@pytest.fixture(scope='module')
def run() -> RunArrays:
    """Return the synthetic run shared by the tests (do not modify)."""
    return make_run()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_roundtrip_exact(tmp_path: Path, run: RunArrays, storage: str) -> None:
    """write_run then read_run gives back the same run (exact, headings 1e-15)."""
    out = write_run(tmp_path / 'bag', run, storage=storage)
    assert out == tmp_path / 'bag'
    meta = (out / 'metadata.yaml').read_text()
    assert f'storage_identifier: {storage}' in meta
    back = read_run(out)
    assert_runs_equal(run, back)
    assert back.wall_s == run.wall_s
    if storage == 'sqlite3':
        (db,) = out.glob('*.db3')
        with closing(sqlite3.connect(db)) as con:
            defs = dict(con.execute('SELECT topic_type, encoded_message_definition '
                                    'FROM message_definitions'))
        assert 'MSG: geometry_msgs/Pose' in defs['nav_msgs/msg/Odometry']
        assert set(defs) >= {t for t, _ in bag.ROBOT_TOPICS.values()}
    with Reader(out) as reader:
        (conn,) = [c for c in reader.connections if c.topic == '/formation/scenario']
        assert conn.ext.offered_qos_profiles[0].durability.name == 'TRANSIENT_LOCAL'


def test_written_topics_types_and_counts(tmp_path: Path, run: RunArrays) -> None:
    """The bag has the documented topics, types, counts, frames and stamps."""
    out = write_run(tmp_path / 'bag', run)
    with Reader(out) as reader:
        topics = {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}
        # headers: frame 'world', stamp = k * period exactly
        conn = next(c for c in reader.connections if c.topic == '/robot_3/ground_truth')
        for k, (_, stamp, data) in enumerate(reader.messages(connections=[conn])):
            msg = TS.deserialize_cdr(data, conn.msgtype)
            assert msg.header.frame_id == 'world'
            assert stamp == k * 10_000_000
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(stamp, 10**9)
    k_all = run.steps
    assert topics['/clock'] == ('rosgraph_msgs/msg/Clock', k_all)
    assert topics['/formation/scenario'] == ('std_msgs/msg/String', 1)
    assert topics['/leader/state'] == ('nav_msgs/msg/Odometry', k_all - 1)
    assert topics['/robot_3/cmd_vel'] == ('geometry_msgs/msg/TwistStamped', k_all - 1)
    assert topics['/robot_2/leader_estimate'] == ('nav_msgs/msg/Odometry', k_all - 5)
    assert topics['/robot_1/wheel_effort'] == ('sensor_msgs/msg/JointState', k_all)
    for rid in (1, 2, 3):
        for suffix, (msgtype, _) in bag.ROBOT_TOPICS.items():
            assert topics[f'/robot_{rid}/{suffix}'][0] == msgtype
    assert len(topics) == 3 + 3 * len(bag.ROBOT_TOPICS)


def test_independent_mcap_reader(tmp_path: Path, run: RunArrays) -> None:
    """The independent mcap reader sees the channels, schemas and definitions."""
    reader_mod = pytest.importorskip('mcap.reader', reason='mcap package not installed')
    out = write_run(tmp_path / 'bag', run, storage='mcap')
    files = list(out.glob('*.mcap'))
    assert len(files) == 1
    with files[0].open('rb') as stream:
        reader = reader_mod.make_reader(stream)
        summary = reader.get_summary()
        channels = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        counts = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert channel.message_encoding == 'cdr'
    assert channels['/robot_1/pose'].name == 'geometry_msgs/msg/PoseStamped'
    assert channels['/robot_2/wheel_effort'].name == 'sensor_msgs/msg/JointState'
    assert channels['/leader/state'].name == 'nav_msgs/msg/Odometry'
    assert channels['/clock'].name == 'rosgraph_msgs/msg/Clock'
    assert channels['/formation/scenario'].name == 'std_msgs/msg/String'
    assert channels['/robot_3/disturbance'].name == 'geometry_msgs/msg/Vector3Stamped'
    for schema in channels.values():
        assert schema.encoding == 'ros2msg'
        assert schema.data, 'message definition must be stored'
    assert b'MSG: geometry_msgs/Pose' in channels['/robot_1/pose'].data
    assert counts['/clock'] == run.steps
    assert counts['/robot_2/cmd_vel'] == run.steps


def _copy_live(src: Path, dst: Path, storage: str, skip: set, dup: set,
               jitter_ns: int = 0) -> None:
    """Copy a bag through write_raw like a live recorder: drop / duplicate some messages.

    The copy has no custom metadata, adds an unknown topic, jitters one robot's stamps and
    writes that robot's messages in reverse order.
    """
    with Reader(src) as reader, BagWriter(dst, storage) as out:
        out.add_topic('/rosout_like', 'std_msgs/String')
        for conn in reader.connections:
            out.add_topic(conn.topic, conn.msgtype)
        delayed = []
        for conn, stamp, data in reader.messages():
            k = stamp // 10_000_000
            if (conn.topic, k) in skip:
                continue
            if conn.topic.startswith('/robot_3/') and conn.msgtype.endswith('Odometry'):
                msg = TS.deserialize_cdr(data, conn.msgtype)
                msg.header.stamp.nanosec += jitter_ns
                delayed.append((conn.topic, stamp + jitter_ns, TS.serialize_cdr(msg,
                                                                                conn.msgtype)))
                continue
            out.write_raw(conn.topic, stamp, data)
            if (conn.topic, k) in dup:
                msg = TS.deserialize_cdr(data, conn.msgtype)
                msg.twist.linear.x = 42.0
                out.write(conn.topic, stamp, msg)
            out.write('/rosout_like', stamp, TS.types['std_msgs/msg/String']('noise'))
        for topic, stamp, data in reversed(delayed):
            out.write_raw(topic, stamp, data)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_read_live_bag_missing_duplicated_unknown(tmp_path: Path, run: RunArrays,
                                                  storage: str) -> None:
    """A live-style bag with lost, duplicated, jittered and extra messages reads."""
    src = write_run(tmp_path / 'src', run)
    skip = {('/robot_2/pose', 7), ('/leader/state', 499), ('/robot_1/ground_truth', 0)}
    dup = {('/robot_1/cmd_vel', 12)}
    _copy_live(src, tmp_path / 'live', storage, skip, dup, jitter_ns=1_000)
    back = read_run(tmp_path / 'live')
    expected = make_run()
    expected.wall_s = float('nan')
    n2, n1 = expected.robot_ids.index(2), expected.robot_ids.index(1)
    expected.pose[7, n2] = np.nan
    expected.leader[499] = np.nan
    expected.truth[0, n1] = np.nan
    expected.cmd[12, n1, 0] = 42.0   # of a duplicate the last one wins
    assert_runs_equal(expected, back)
    assert np.isnan(back.wall_s)


def test_read_run_without_scenario_uses_clock_and_orders_ids(tmp_path: Path) -> None:
    """Without a scenario the period comes from /clock and ids are sorted."""
    header = TS.types['std_msgs/msg/Header']
    stamp_t = TS.types['builtin_interfaces/msg/Time']
    vec_stamped = TS.types['geometry_msgs/msg/Vector3Stamped']
    vec = TS.types['geometry_msgs/msg/Vector3']
    clock = TS.types['rosgraph_msgs/msg/Clock']
    period_ns = 20_000_000
    with BagWriter(tmp_path / 'b', 'sqlite3') as out:
        out.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        for rid in (5, 2):
            out.add_topic(f'/robot_{rid}/disturbance', 'geometry_msgs/msg/Vector3Stamped')
        for k in range(6):
            st = stamp_t(*divmod(k * period_ns, 10**9))
            out.write('/clock', k * period_ns, clock(st))
            for rid in (5, 2):
                msg = vec_stamped(header(st, 'world'), vec(k + rid, -k, 0.0))
                out.write(f'/robot_{rid}/disturbance', k * period_ns, msg)
    back = read_run(tmp_path / 'b')
    assert back.robot_ids == [2, 5]
    assert back.steps == 6
    np.testing.assert_allclose(back.t, np.arange(6) * 0.02)
    np.testing.assert_array_equal(back.disturbance[:, 1, 0], np.arange(6) + 5)
    np.testing.assert_array_equal(back.disturbance[:, 0, 1], -np.arange(6))
    assert np.isnan(back.truth).all()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_writer_closes_bag_on_exception(tmp_path: Path, storage: str) -> None:
    """An exception inside the with-block still leaves a readable bag."""
    string = TS.types['std_msgs/msg/String']
    path = tmp_path / 'crash'
    with pytest.raises(RuntimeError, match='boom'):
        with BagWriter(path, storage) as out:
            out.add_topic('/chatter', 'std_msgs/msg/String')
            for i in range(5):
                out.write('/chatter', i * 1000, string(f'hello {i}'))
            raise RuntimeError('boom')
    assert not out.is_open
    assert (path / 'metadata.yaml').exists()
    with Reader(path) as reader:
        assert reader.message_count == 5
        texts = [TS.deserialize_cdr(d, c.msgtype).data for c, _, d in reader.messages()]
    assert texts == [f'hello {i}' for i in range(5)]


def test_write_run_partial_bag_is_readable_after_error(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """A write_run failing part way leaves the steps written so far readable."""
    run = make_run(steps=50)
    original = codec.TwistEncoder.encode

    def failing(self: codec.TwistEncoder, t_ns: int, cmd: object) -> bytes:
        if t_ns >= 300_000_000:
            raise RuntimeError('simulated failure at step 30')
        return original(self, t_ns, cmd)

    monkeypatch.setattr(codec.TwistEncoder, 'encode', failing)
    with pytest.raises(RuntimeError, match='step 30'):
        write_run(tmp_path / 'bag', run)
    back = read_run(tmp_path / 'bag')
    assert back.steps == 50      # from the custom metadata, written before the failure
    np.testing.assert_allclose(back.leader[:31], run.leader[:31], rtol=0, atol=2e-15)
    assert np.isnan(back.leader[31:]).all()
    np.testing.assert_array_equal(back.cmd[:30], run.cmd[:30])
    assert np.isnan(back.cmd[30:]).all()


def test_writer_errors(tmp_path: Path) -> None:
    """Bad storage, topic, type, QoS and use after close raise clear errors."""
    with pytest.raises(ValueError, match="unknown bag storage 'rosbag1'"):
        BagWriter(tmp_path / 'x', storage='rosbag1')
    with BagWriter(tmp_path / 'a') as out:
        handle = out.add_topic('/a', 'std_msgs/String')
        assert handle.msgtype == 'std_msgs/msg/String'
        assert out.add_topic('/a', 'std_msgs/msg/String') is handle
        with pytest.raises(ValueError, match="unknown topic '/nope'"):
            out.write('/nope', 0, TS.types['std_msgs/msg/String']('x'))
        with pytest.raises(ValueError, match="unknown topic '/nope'"):
            out.write_raw('/nope', 0, b'')
        with pytest.raises(ValueError, match="unknown message type 'foo_msgs/msg/Bar'"):
            out.add_topic('/b', 'foo_msgs/msg/Bar')
        with pytest.raises(ValueError, match="topic '/a' was added with type"):
            out.add_topic('/a', 'std_msgs/msg/Header')
        with pytest.raises(ValueError, match='invalid qos'):
            out.add_topic('/c', 'std_msgs/msg/String', qos=[{'depth': 1}])
        out.write(handle, 5, TS.types['std_msgs/msg/String']('x'))
        assert out.message_count == 1
    with pytest.raises(RuntimeError, match='closed'):
        out.write(handle, 6, TS.types['std_msgs/msg/String']('y'))
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / 'a').open()


def test_qos_profiles_are_stored(tmp_path: Path) -> None:
    """Offered QoS profiles (typed rosbags values) are stored with the topic."""
    zero = T(0, 0)
    qos = [Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL, zero, zero, QosLiveliness.AUTOMATIC, zero, False)]
    with BagWriter(tmp_path / 'q') as out:
        out.add_topic('/formation/scenario', 'std_msgs/msg/String', qos=qos)
    with Reader(tmp_path / 'q') as reader:
        (conn,) = reader.connections
        (profile,) = conn.ext.offered_qos_profiles
    assert profile.depth == 10
    assert profile.durability.name == 'TRANSIENT_LOCAL'


def test_frames_follow_rep_105(tmp_path: Path, run: RunArrays) -> None:
    """World-frame states in ``world``; the body-frame command in ``robot_<id>/base_link``."""
    out = write_run(tmp_path / 'bag', run)
    store = get_typestore(Stores.ROS2_JAZZY)
    frames: dict[str, set[str]] = {}
    with Reader(out) as reader:
        wanted = [c for c in reader.connections
                  if c.topic.endswith(('/cmd_vel', '/state_estimate', '/pose', '/leader/state'))]
        for connection, _, raw in reader.messages(connections=wanted):
            msg = store.deserialize_cdr(raw, connection.msgtype)
            frames.setdefault(connection.topic, set()).add(msg.header.frame_id)
    for i in run.robot_ids:
        assert frames[f'/robot_{i}/cmd_vel'] == {f'robot_{i}/base_link'}
        assert frames[f'/robot_{i}/state_estimate'] == {'world'}
        assert frames[f'/robot_{i}/pose'] == {'world'}
    assert frames['/leader/state'] == {'world'}
