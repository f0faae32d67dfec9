"""Bad messages and the network fault model, without DDS traffic.

- ``core.inputs.check_input`` names the cause of every kind of bad message;
- a hypothesis test throws random field values (NaN, inf, huge, random stamps, wrong frame
  ids, random bytes) at a follower node's message callbacks, encoded with the nodes' own
  codec, and checks that its core ``Follower.step`` only ever sees finite, in-order inputs
  (lockstep and realtime); a fixed sequence of valid messages with bad ones among them
  makes it step through every step;
- ``core.faults`` and ``core.inbox.Link``: reproducible fates, drop rate, delay,
  partitions, and the fault file's validation (one ConfigError naming the key).

The nodes are created in this process, each in its own rclpy context on its own domain
(localhost only), and never spun: the test calls their callbacks itself.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_control.core import faults, inputs
from formation_control.core.config import ConfigError
from formation_control.core.inbox import Link
from formation_control.core.inputs import MAX_ABS_VALUE
from formation_control.core.params import load_scenario
from formation_control.ros import codec
from formation_control.ros.names import NS_PER_S, period_ns

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config' / 'paper.yaml'
SCN = load_scenario(PAPER)
PERIOD_NS = period_ns(SCN.scenario.control_period)


# -- check_input --------------------------------------------------------------------------

def _odometry(t_ns: int, state: list[float], frame: str = 'world', child: str = 'leader'
              ) -> bytes:
    with np.errstate(invalid='ignore'):          # a non-finite yaw is the point, at times
        return codec.OdometryEncoder(child, frame_id=frame).encode(t_ns, state)


def _age(t_ns: int, info: float = 0.0) -> bytes:
    """Return the leader_estimate_age a follower sends with its estimate of ``t_ns``."""
    return codec.AgeEncoder().encode(t_ns, info)


def _neighbour(j: int, t_ns: int, state: list[float], info: float = 0.0,
               **frames: str) -> list[tuple[str, bytes]]:
    """Return a neighbour's estimate as a follower sends it: its age, then itself."""
    return [(f'age_{j}', _age(t_ns, info)), (f'neighbour_{j}', _odometry(t_ns, state, **frames))]


def _check(data: bytes, newest: int = -1, reference: int = 0, info: float = 0.0) -> Any:
    message = codec.decode_odometry_input(data, PERIOD_NS)
    if message is not None:
        message = message._replace(info=info)    # (the age travels on its own topic)
    verdict = inputs.check_input(message, newest=newest,
                                 reference=reference, future_steps=100, frame='world',
                                 child='leader')
    return verdict.cause if isinstance(verdict, inputs.Dropped) else verdict


GOOD = [1.0, 2.0, 0.5, 1.0, 0.1]


@pytest.mark.parametrize('data, newest, cause, info', [
    (_odometry(0, GOOD), -1, 'non_finite', math.nan),
    (_odometry(0, GOOD), -1, 'out_of_range', -0.5),
])
def test_check_input_refuses_a_bad_information_age(data: bytes, newest: int, cause: str,
                                                   info: float) -> None:
    assert _check(data, newest, info=info) == cause


@pytest.mark.parametrize('data, newest, cause', [
    (b'\x00\x01\x00\x00\x01', -1, 'malformed'),
    (b'', -1, 'malformed'),
    (_odometry(0, [math.nan, 0, 0, 0, 0]), -1, 'non_finite'),
    (_odometry(0, [0, 0, 0, math.inf, 0]), -1, 'non_finite'),
    (_odometry(0, [1e300, 0, 0, 0, 0]), -1, 'out_of_range'),
    (_odometry(0, GOOD, frame='map'), -1, 'unknown_robot_id'),
    (_odometry(0, GOOD, child='robot_7'), -1, 'unknown_robot_id'),
    (_odometry(5 * PERIOD_NS, GOOD), 5, 'out_of_order'),
    (_odometry(4 * PERIOD_NS, GOOD), 5, 'out_of_order'),
    (_odometry(-PERIOD_NS, GOOD), -1, 'out_of_order'),
    (_odometry(101 * PERIOD_NS, GOOD), -1, 'future_stamp'),
])
def test_check_input_names_the_cause(data: bytes, newest: int, cause: str) -> None:
    assert _check(data, newest) == cause


def test_check_input_accepts_a_good_message() -> None:
    k, values, info = _check(_odometry(7 * PERIOD_NS, GOOD), newest=6, info=0.02)
    assert k == 7 and info == 0.02
    assert np.allclose(values, GOOD)


# -- the node's message handling ------------------------------------------------------------

@pytest.fixture(scope='module')
def rclpy_context() -> Iterator[Any]:
    """Yield an rclpy context of our own, on a domain of our own, localhost only."""
    import rclpy
    from rclpy.context import Context
    from test_dds_system import next_domain_id

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = Context()
    rclpy.init(context=context, domain_id=next_domain_id())
    yield context
    rclpy.try_shutdown(context=context)


def make_follower(context: Any, robot_id: int, mode: str, **params: Any) -> Any:
    """Create a follower node in ``context`` (not spun)."""
    from rclpy.parameter import Parameter

    from formation_control.nodes.follower_node import FollowerNode

    overrides = [Parameter('scenario', value=str(PAPER)), Parameter('mode', value=mode)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return FollowerNode(context=context, namespace=f'/robot_{robot_id}',
                        parameter_overrides=overrides)


class StepSpy:
    """Wraps ``Follower.step``: checks that every input is finite and steps increase."""

    def __init__(self, follower: Any) -> None:
        self.follower = follower
        self.inner = follower.step
        self.steps: list[int] = []
        follower.step = self

    def __call__(self, k: int, pose: np.ndarray, leader: np.ndarray | None,
                 estimates: dict[int, np.ndarray], neighbour_ages: dict[int, float] | None = None
                 ) -> Any:
        assert not self.steps or k > self.steps[-1], (k, self.steps[-5:])
        assert k >= 0
        assert np.isfinite(pose).all() and np.abs(pose).max() <= MAX_ABS_VALUE
        if leader is not None:
            assert np.isfinite(leader).all() and np.abs(leader).max() <= MAX_ABS_VALUE
        for j, value in estimates.items():
            assert j in self.follower.neighbours
            assert np.isfinite(value).all() and np.abs(value).max() <= MAX_ABS_VALUE
        for age in (neighbour_ages or {}).values():
            assert math.isfinite(age) and age > 0
        self.steps.append(k)
        return self.inner(k, pose, leader, estimates, neighbour_ages=neighbour_ages)


FRAMES = ['world', 'world', 'world', 'map', 'robot_7', '']
CHILDREN = ['leader', 'leader', 'leader', 'robot_1', 'robot_9', '']
BAD_FLOATS = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e7, 0.0, 1.0])
STAMPS = st.one_of(st.integers(-5, 80).map(lambda k: k * PERIOD_NS),
                   st.integers(-2**31 * NS_PER_S, (2**31 - 1) * NS_PER_S),
                   st.sampled_from([0, 10**18, -1, 2**31 * NS_PER_S - 1]))


@st.composite
def bad_message(draw: st.DrawFn) -> tuple[str, bytes]:
    """One message for a random input of robot 1, with random (often bad) fields."""
    kind = draw(st.sampled_from(['pose', 'leader', 'neighbour_2', 'neighbour_3', 'bytes']))
    if kind == 'bytes':
        target = draw(st.sampled_from(['pose', 'leader', 'neighbour_2', 'neighbour_3']))
        return target, draw(st.binary(max_size=400))
    t_ns = draw(STAMPS)
    frame = draw(st.sampled_from(FRAMES))
    values = draw(st.lists(st.one_of(BAD_FLOATS, st.floats(allow_nan=True, allow_infinity=True)),
                           min_size=5, max_size=5))
    if kind == 'pose':       # (x, y, qz, qw) as the plant sends them
        return kind, codec.PoseEncoder(frame).encode(t_ns, *values[:4])
    child = draw(st.sampled_from(CHILDREN))
    if (kind.startswith('neighbour') and abs(t_ns) < 2**30 * NS_PER_S
            and draw(st.booleans())):                       # its age (maybe negative)
        return 'age' + kind[len('neighbour'):], _age(t_ns, draw(st.sampled_from(
            [0.0, 0.02, -1.0, 1e6])))
    return kind, _odometry(t_ns, values, frame, child)


def good_messages(k: int) -> list[tuple[str, bytes]]:
    """Every input of robot 1 for step k, valid."""
    t_ns = k * PERIOD_NS
    theta = 0.01 * k
    pose = codec.PoseEncoder().encode(t_ns, -3.0 + 0.01 * k, 4.0, math.sin(theta / 2),
                                       math.cos(theta / 2))
    state = [1.0 + 0.01 * k, 4.0, theta, 1.0, 0.0]
    return [('pose', pose), ('leader', _odometry(t_ns, state)),
            *_neighbour(2, t_ns, state, 0.01), *_neighbour(3, t_ns, state, 0.01)]


@st.composite
def message_sequence(draw: st.DrawFn) -> list[tuple[str, bytes]]:
    """Draw valid inputs of steps 0..n, shuffled a little, bad messages in between."""
    n = draw(st.integers(1, 25))
    out: list[tuple[str, bytes]] = []
    for k in range(n):
        good = good_messages(k)
        if draw(st.booleans()):
            good = draw(st.permutations(good))
        for item in good:
            if draw(st.integers(0, 9)) == 0:
                continue                                   # lost
            out.append(item)
            for _ in range(draw(st.integers(0, 2))):
                out.append(draw(bad_message()))
    return out


def deliver(node: Any, sequence: list[tuple[str, bytes]]) -> None:
    """Call the node's callback of each message's input."""
    for kind, data in sequence:
        if kind == 'pose':
            node.on_pose(data)
        elif kind == 'leader':
            node.on_leader(data)
        elif kind.startswith('age_'):
            node.on_neighbour_age(int(kind.rsplit('_', 1)[1]), data)
        else:
            node.on_neighbour(int(kind.rsplit('_', 1)[1]), data)


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_random_messages_never_reach_the_math(rclpy_context: Any, mode: str) -> None:
    @settings(max_examples=40, deadline=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(message_sequence())
    def run(sequence: list[tuple[str, bytes]]) -> None:
        node = make_follower(rclpy_context, 1, mode)
        try:
            StepSpy(node.follower)          # it asserts on every step the math is given
            deliver(node, sequence)
        finally:
            node.destroy_node()

    run()


#: One bad message of each kind, for every input of robot 1 (none of them valid).
BAD_MESSAGES = [
    ('pose', b'\x00\x01\x00\x00\x07'),
    ('pose', codec.PoseEncoder('map').encode(0, 0.0, 0.0, 0.0, 1.0)),
    ('leader', _odometry(PERIOD_NS, [math.nan, 0, 0, 0, 0])),
    ('leader', _odometry(PERIOD_NS, [1e300, 0, 0, 0, 0])),
    *_neighbour(2, PERIOD_NS, GOOD, child='robot_7'),
    ('age_3', _age(PERIOD_NS, -1.0)),                   # an age after its stamp: malformed
    *_neighbour(3, -PERIOD_NS, GOOD),
    *_neighbour(2, 10**6 * PERIOD_NS, GOOD),
]
#: How many of them are dropped (a valid age that goes with a bad estimate is not).
BAD_DROPS = sum(1 for kind, data in BAD_MESSAGES if not kind.startswith('age_')
                or codec.decode_or_none(codec.decode_age, data) is None)


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_valid_messages_among_bad_ones_make_the_follower_step(rclpy_context: Any,
                                                              mode: str) -> None:
    node = make_follower(rclpy_context, 1, mode)
    try:
        spy = StepSpy(node.follower)
        for k in range(10):
            deliver(node, BAD_MESSAGES)
            deliver(node, good_messages(k))
        assert spy.steps == list(range(10))
        assert sum(node.health.drops.values()) == 10 * BAD_DROPS
    finally:
        node.destroy_node()


def test_each_drop_is_counted_by_cause(rclpy_context: Any) -> None:
    node = make_follower(rclpy_context, 1, 'lockstep')
    try:
        spy = StepSpy(node.follower)
        deliver(node, good_messages(0))
        assert spy.steps == [0]
        deliver(node, _neighbour(2, PERIOD_NS, [math.nan] * 5))               # non_finite
        deliver(node, _neighbour(2, PERIOD_NS, GOOD, child='robot_4'))        # unknown id
        deliver(node, _neighbour(2, 0, GOOD))                                 # out_of_order
        node.on_leader(_odometry(10**6 * PERIOD_NS, GOOD))                    # future
        node.on_pose(b'\x00\x01\x00\x00')                                     # malformed
        node.on_leader(_odometry(PERIOD_NS, [1e9, 0, 0, 0, 0]))               # out_of_range
        drops = node.health.drops
        assert {c: n for c, n in drops.items() if n} == {
            'non_finite': 1, 'unknown_robot_id': 1, 'out_of_order': 1, 'future_stamp': 1,
            'malformed': 1, 'out_of_range': 1}
        status = node.health.build()
        values = {kv.key: kv.value for kv in status.values}
        assert values['dropped:non_finite'] == '1' and values['dropped:stale'] == '0'
        # still stepping on the good ones
        deliver(node, good_messages(1))
        assert spy.steps == [0, 1]
    finally:
        node.destroy_node()


def test_a_message_too_old_to_use_is_dropped_as_stale(rclpy_context: Any) -> None:
    node = make_follower(rclpy_context, 1, 'realtime', stale_after=0.05)
    try:
        for k in range(20):
            node.on_pose(good_messages(k)[0][1])
        deliver(node, _neighbour(2, 3 * PERIOD_NS, GOOD))
        assert node.health.drops['stale'] == 1
    finally:
        node.destroy_node()


def test_realtime_skips_ahead_over_lost_poses(rclpy_context: Any) -> None:
    node = make_follower(rclpy_context, 1, 'realtime')
    try:
        spy = StepSpy(node.follower)
        for k in (0, 1, 5, 6):
            for kind, data in good_messages(k):
                deliver(node, [(kind, data)])
        assert spy.steps == [0, 1, 5, 6]
        assert node.step_gaps == 3
    finally:
        node.destroy_node()


# -- the fault model ------------------------------------------------------------------------

def model(data: dict) -> faults.FaultModel:
    return faults.fault_model_from_dict(data, SCN)


def link(data: dict, sender: int, receiver: int, lag: int) -> Link:
    """Return the receiving end of link ``sender > receiver`` under the fault file ``data``."""
    return Link(model(data).fates(sender, receiver), lag)


def test_no_faults_is_the_lockstep_rule() -> None:
    neighbour = link({}, 2, 1, lag=1)
    assert neighbour.trivial
    assert [neighbour.wanted(k, 50) for k in range(3)] == [None, 0, 1]
    assert link({}, faults.LEADER, 1, lag=0).wanted(0, 0) == 0


def test_drops_are_reproducible_and_at_the_configured_rate() -> None:
    data = {'seed': 5, 'default': {'drop': 0.3}}
    a = link(data, 2, 1, lag=1)
    b = link(data, 2, 1, lag=1)
    other = link(data, 3, 1, lag=1)
    fates = [a.fates.dropped(m) for m in range(20000)]
    assert fates == [b.fates.dropped(m) for m in range(20000)]
    assert fates != [other.fates.dropped(m) for m in range(20000)]
    assert abs(np.mean(fates) - 0.3) < 0.015
    # the fate of a step does not depend on the order of the questions
    assert [a.fates.dropped(m) for m in range(19999, -1, -1)] == fates[::-1]


def test_a_dropped_estimate_falls_back_to_the_newest_usable_one() -> None:
    lossy = link({'seed': 1, 'default': {'drop': 0.5}}, 2, 1, lag=1)
    for k in range(1, 200):
        m = lossy.wanted(k, 50)
        if m is None:                       # everything since the start was dropped
            assert all(lossy.fates.dropped(x) for x in range(k))
            continue
        assert m <= k - 1 and not lossy.fates.dropped(m)
        assert all(lossy.fates.dropped(x) for x in range(m + 1, k))


def test_delay_and_jitter() -> None:
    delayed = link({'default': {'delay_steps': 5}}, 2, 1, lag=1)
    assert delayed.wanted(10, 50) == 4 and delayed.wanted(5, 50) is None
    assert delayed.wanted(10, 3) is None           # older than max_age: left out
    jitter = link({'default': {'delay_s': 0.02, 'jitter_steps': 3}}, 2, 1, lag=1)
    delays = {jitter.usable_from(m) - m - 1 for m in range(1000)}
    assert delays == {2, 3, 4, 5}
    delayed.receive(3, np.ones(5))
    delayed.receive(4, 2 * np.ones(5))
    m, value, _ = delayed.take(10, 50)
    assert m == 4 and value.tolist() == [2.0] * 5


def test_noise_is_added_per_message() -> None:
    noisy = link({'seed': 2, 'default': {'noise_std': 0.1}}, 3, 2, lag=1)
    noisy.receive(7, np.zeros(5))
    value, _ = noisy.get(7)
    assert value.tolist() == noisy.get(7)[0].tolist() != [0.0] * 5
    assert 0 < np.abs(value).max() < 1.0


def test_partitions_cut_across_groups_only() -> None:
    m = model({'partitions': [{'start': 1.0, 'end': 2.0, 'groups': [['leader', 1], [2, 3]]}]})
    across, within = m.fates(1, 2), m.fates(2, 3)
    leader = m.fates(faults.LEADER, 1)
    assert [across.dropped(k) for k in (99, 100, 199, 200)] == [False, True, True, False]
    assert not any(within.dropped(k) for k in range(300))
    assert not any(leader.dropped(k) for k in range(300))


@pytest.mark.parametrize('data, key', [
    ({'drop': 0.1}, 'faults.drop'),
    ({'default': {'drop': 1.5}}, 'faults.default.drop'),
    ({'default': {'drop': math.nan}}, 'faults.default.drop'),
    ({'default': {'delay_steps': -1}}, 'faults.default.delay_steps'),
    ({'default': {'delay_steps': 1, 'delay_s': 0.1}}, 'faults.default.delay_s'),
    ({'default': {'lag': 1}}, 'faults.default.lag'),
    ({'leader': {'delay_steps': 2}}, 'faults.leader.delay_steps'),
    ({'links': {'1>7': {'drop': 0.1}}}, 'faults.links.1>7'),
    ({'links': {'leader>2': {'drop': 0.1}}}, 'faults.links.leader>2'),
    ({'links': {'1~2': {'drop': 0.1}}}, 'faults.links.1~2'),
    ({'partitions': [{'start': 2.0, 'end': 1.0, 'groups': [[1], [2]]}]},
     'faults.partitions[0].end'),
    ({'partitions': [{'start': 0, 'end': 1, 'groups': [[1, 2], [2]]}]},
     'faults.partitions[0].groups[1]'),
    ({'partitions': [{'start': 0, 'end': 1}]}, 'faults.partitions[0].groups'),
    ({'seed': -3}, 'faults.seed'),
])
def test_a_bad_fault_file_names_the_key(data: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        model(data)
    assert info.value.key == key, str(info.value)


def test_load_faults_reads_yaml(tmp_path: Path) -> None:
    path = tmp_path / 'f.yaml'
    path.write_text(yaml.safe_dump({'default': {'drop': 0.2}, 'links': {'2-3': {'drop': 0.0}}}))
    m = faults.load_faults(path, SCN)
    assert m.links[(1, 2)].drop == 0.2 and m.links[(2, 3)].drop == 0.0
    assert m.links[(3, 2)].drop == 0.0 and m.active
    with pytest.raises(ConfigError):
        faults.load_faults(tmp_path / 'missing.yaml', SCN)


def test_a_realtime_step_finished_after_its_deadline_is_an_overrun(
        rclpy_context: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from formation_control.nodes import follower_node

    node = make_follower(rclpy_context, 1, 'realtime')
    try:
        now = [100.0]
        monkeypatch.setattr(follower_node.time, 'monotonic', lambda: now[0])
        step = node.follower.step

        def slow_step(*args: Any, **kwargs: Any) -> Any:
            now[0] += lateness[0]           # the step takes this long (wall)
            return step(*args, **kwargs)

        node.follower.step = slow_step
        lateness = [0.002]
        for k in range(3):                  # on time: pose k at 100 + k T, 2 ms per step
            now[0] = 100.0 + 0.01 * k
            node.on_pose(good_messages(k)[0][1])
        assert node.overruns == 0 and node.step_index == 2
        lateness = [0.015]                  # longer than the period: misses its deadline
        now[0] = 100.03
        node.on_pose(good_messages(3)[0][1])
        assert node.overruns == 1
        # pose 4 arrives 2 periods late (the plant fell behind wall time), computed fast:
        # the follower met its deadline
        now[0] = 100.06
        lateness = [0.001]
        node.on_pose(good_messages(4)[0][1])
        assert node.overruns == 1
        for k in range(5, 100):             # a plant 3 periods late from now on, on time
            now[0] = 100.03 + 0.01 * k
            node.on_pose(good_messages(k)[0][1])
        assert node.overruns == 1 and node.step_index == 99
        lateness = [0.011]                  # then one step too slow again
        now[0] = 101.03
        node.on_pose(good_messages(100)[0][1])
        assert node.overruns == 2
        values = {kv.key: kv.value for kv in node.health.build().values}
        assert values['overruns'] == '2'
    finally:
        node.destroy_node()
