"""Node parameters (issue 12): effective or read-only, statically typed, checked, --help.

The nodes are created in this process, each in one rclpy context on a domain of its own
(localhost only), and never spun: parameters are set with ``Node.set_parameters``, which
runs the same callbacks (pre-set, on-set, post-set) as the parameter service that ``ros2
param set`` calls.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from formation_control.core.config import ConfigError
from formation_control.core.params import gain_values, load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config' / 'paper.yaml'
SCN = load_scenario(PAPER)
TUNABLE = {'neighbour_timeout', 'stale_after', 'cutoff_after', 'future_tolerance',
           'stall_timeout'}

#: Parameters each node lets be set while it runs (rclpy's own use_sim_time included).
SETTABLE = {
    'plant': {'use_sim_time', 'graph_timeout', 'follower_timeout'},
    'leader': {'use_sim_time', 'silent_from', 'silent_until', 'stall_timeout', 'clock_jump_max'},
    'markers': {'use_sim_time', 'publish_rate'},
    'recorder': {'use_sim_time'},
    'follower': {'use_sim_time', *TUNABLE, *gain_values(SCN)},
}


@pytest.fixture(scope='module')
def context() -> Iterator[Any]:
    """Yield an rclpy context of our own, on a domain of our own, localhost only."""
    import rclpy
    from rclpy.context import Context
    from test_dds_system import next_domain_id

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id())
    yield ctx
    rclpy.try_shutdown(context=ctx)


def make(context: Any, kind: str, tmp_path: Path, **params: Any) -> Any:
    """Create a node of ``kind`` with the paper scenario and ``params`` (not spun)."""
    from rclpy.parameter import Parameter

    from formation_control.nodes import (
        follower_node,
        leader_node,
        markers_node,
        plant_node,
        recorder_node,
    )

    classes = {'plant': plant_node.PlantNode, 'leader': leader_node.LeaderNode,
               'markers': markers_node.MarkersNode, 'recorder': recorder_node.RecorderNode,
               'follower': follower_node.FollowerNode}
    given: dict[str, Any] = {} if kind == 'markers' else {'scenario': str(PAPER)}
    if kind == 'recorder':
        given['bag'] = str(tmp_path / 'bag')
    given.update(params)
    kwargs: dict[str, Any] = {'namespace': '/robot_2'} if kind == 'follower' else {}
    return classes[kind](context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in given.items()], **kwargs)


def set_one(node: Any, name: str, value: Any) -> Any:
    """Set one parameter as the parameter service would; return its SetParametersResult."""
    from rclpy.parameter import Parameter

    return node.set_parameters([Parameter(name, value=value)])[0]


def typed(node: Any, name: str) -> tuple[str, Any]:
    """Return (type name, value) of a parameter."""
    param = node.get_parameter(name)
    return param.type_.name, param.value


@pytest.mark.parametrize('kind', SETTABLE)
def test_every_parameter_is_settable_only_where_it_takes_effect(context: Any, tmp_path: Path,
                                                                kind: str) -> None:
    node = make(context, kind, tmp_path)
    try:
        names = list(node._parameters)
        settable = {d.name for d in node.describe_parameters(names) if not d.read_only}
        assert settable == SETTABLE[kind]
        for name in set(names) - settable:      # read-only: refused, naming the parameter
            result = set_one(node, name, node.get_parameter(name).value)
            assert not result.successful and name in result.reason, (name, result.reason)
    finally:
        node.close()
        node.destroy_node()


def test_plant_timeouts_take_effect_and_duration_is_read_only(context: Any, tmp_path: Path
                                                              ) -> None:
    node = make(context, 'plant', tmp_path, duration=5.0)
    try:
        assert node.steps == 501
        assert set_one(node, 'follower_timeout', 30).successful      # an integer: a double
        assert typed(node, 'follower_timeout') == ('DOUBLE', 30.0)
        assert node.follower_timeout == 30.0
        assert set_one(node, 'graph_timeout', 120.0).successful
        assert node.graph_timeout == 120.0
        refused = set_one(node, 'follower_timeout', -1.0)
        assert not refused.successful
        assert 'follower_timeout: must be positive' in refused.reason
        assert node.follower_timeout == 30.0
        assert not set_one(node, 'duration', 10.0).successful
        assert node.steps == 501
        # its diagnostics' sim time is its own step's, not its (wall) ROS clock
        node.k = 250
        values = {kv.key: kv.value for kv in node.health.build().values}
        assert float(values['sim_time_s']) == pytest.approx(2.5)
    finally:
        node.destroy_node()


def test_a_gain_given_as_an_integer_stays_a_double(context: Any, tmp_path: Path) -> None:
    node = make(context, 'follower', tmp_path, **{'gains.kinematic.k1': 3})   # at start
    try:
        assert typed(node, 'gains.kinematic.k1') == ('DOUBLE', 3.0)
        assert node.follower.scenario.gains.kinematic.k1 == 3.0
        assert set_one(node, 'gains.kinematic.k1', 4).successful           # at run time
        assert typed(node, 'gains.kinematic.k1') == ('DOUBLE', 4.0)
        assert node.follower.scenario.gains.kinematic.k1 == 4.0
        for value in ('fast', True, [1.0]):        # another type: refused, never retyped
            assert not set_one(node, 'gains.kinematic.k1', value).successful, value
            assert typed(node, 'gains.kinematic.k1') == ('DOUBLE', 4.0)
        assert not set_one(node, 'crash_at_step', 2.0).successful          # no float -> int
        assert typed(node, 'crash_at_step') == ('INTEGER', -1)
        assert set_one(node, 'neighbour_timeout', 2).successful
        assert node.neighbour_timeout == 2.0
    finally:
        node.destroy_node()


def test_a_k1_unstable_when_sampled_is_refused_at_start_and_at_run_time(
        context: Any, tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        make(context, 'follower', tmp_path, **{'gains.kinematic.k1': 1e9})
    assert info.value.key == 'gains.kinematic.k1'
    node = make(context, 'follower', tmp_path)
    try:
        result = set_one(node, 'gains.kinematic.k1', 1e9)
        assert not result.successful
        assert result.reason.startswith('gains.kinematic.k1: along-track tracking error '
                                        'unstable when sampled')
        assert node.follower.scenario.gains.kinematic.k1 == SCN.gains.kinematic.k1
        assert node.gain_updates == 0
    finally:
        node.destroy_node()


@pytest.mark.parametrize('value, key', [
    ('fast', 'gains.kinematic.k1: expected a number'),
    (True, 'gains.kinematic.k1: expected a number'),
])
def test_a_value_of_another_type_at_start_is_refused_naming_the_key(
        context: Any, tmp_path: Path, value: Any, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        make(context, 'follower', tmp_path, **{'gains.kinematic.k1': value})


def test_one_end_of_the_leader_silence_window_at_a_time(context: Any, tmp_path: Path) -> None:
    node = make(context, 'leader', tmp_path)
    try:
        assert node.silence is None
        assert set_one(node, 'silent_from', 1000).successful        # open end: for ever
        assert node.silence == (1000.0, math.inf)
        assert node.silent_at(1e9) and not node.silent_at(999.0)
        assert set_one(node, 'silent_until', 2000.0).successful
        assert node.silence == (1000.0, 2000.0)
        refused = set_one(node, 'silent_until', 500.0)               # before the start
        assert not refused.successful and 'silent_until' in refused.reason
        assert node.silence == (1000.0, 2000.0)
        assert set_one(node, 'silent_from', -1.0).successful          # from the start
        assert node.silence == (0.0, 2000.0) and node.silent_at(0.0)
        assert set_one(node, 'silent_until', -1.0).successful         # both open: never
        assert node.silence is None
    finally:
        node.destroy_node()


def test_markers_publish_rate_takes_effect(context: Any, tmp_path: Path) -> None:
    node = make(context, 'markers', tmp_path)
    try:
        assert node.period_ns == 100_000_000
        node.next_publish_ns = 3_100_000_000            # drawn last at 3.0 s
        assert set_one(node, 'publish_rate', 2).successful
        assert typed(node, 'publish_rate') == ('DOUBLE', 2.0)
        assert node.period_ns == 500_000_000
        assert node.next_publish_ns == 3_500_000_000    # the next multiple of 0.5 s
        assert not set_one(node, 'publish_rate', 0.0).successful
        assert node.period_ns == 500_000_000
    finally:
        node.destroy_node()


# -- --help ---------------------------------------------------------------------------------


def test_help_is_asked_for_before_ros_args_only() -> None:
    from formation_control.ros.parameters import wants_help

    assert wants_help(['--help']) and wants_help(['-h', '--ros-args', '-p', 'a:=1'])
    assert not wants_help([]) and not wants_help(['--ros-args', '-p', 'help:=--help'])


@pytest.mark.parametrize('module, names', [
    ('plant_node', ('scenario', 'mode', 'duration', 'follower_timeout', 'graph_timeout')),
    ('leader_node', ('scenario', 'silent_from', 'silent_until')),
    ('follower_node', ('scenario', 'robot_id', 'gains.kinematic.k1', 'neighbour_timeout',
                       'gains.observer.c5', 'estimate_reliability')),
    ('recorder_node', ('scenario', 'bag', 'storage', 'topics')),
    ('markers_node', ('publish_rate',)),
])
def test_help_prints_every_parameter_without_starting_ros(
        module: str, names: tuple[str, ...], capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    import rclpy

    def no_init(*args: Any, **kwargs: Any) -> None:
        raise AssertionError('--help started ROS')

    monkeypatch.setattr(rclpy, 'init', no_init)
    node_module = importlib.import_module(f'formation_control.nodes.{module}')
    assert node_module.main([module, '--help']) == 0
    out = capsys.readouterr().out
    assert out.startswith(f'usage: ros2 run formation_control {module} ')
    for name in names:
        assert re.search(rf'(?<![\w.]){re.escape(name)}(?![\w.])', out), name
    for spec in node_module.PARAMETERS:
        assert f'\n  {spec.name} (' in out, spec.name


def clock_subscriptions(node: Any) -> list[str]:
    """Topics of the node's own subscriptions that are /clock (its TimeSource's included)."""
    return [sub.topic_name for sub in node.subscriptions if sub.topic_name == '/clock']


def test_a_follower_takes_its_sim_time_from_its_poses_not_from_clock(context: Any,
                                                                     tmp_path: Path) -> None:
    from formation_control.ros import codec

    node = make(context, 'follower', tmp_path, robot_id=2, use_sim_time=True)
    try:
        assert clock_subscriptions(node) == []      # no TimeSource /clock reader
        assert node.get_clock().ros_time_is_active
        period_ns = node.period_ns
        node.on_pose(codec.PoseEncoder().encode(7 * period_ns, 1.0, 2.0, 0.0, 1.0))
        assert node.get_clock().now().nanoseconds == 7 * period_ns
        node.on_pose(codec.PoseEncoder().encode(3 * period_ns, 1.0, 2.0, 0.0, 1.0))  # stale
        assert node.get_clock().now().nanoseconds == 7 * period_ns
        # use_sim_time false: the wall clock, as with rclpy's TimeSource; true again: sim
        assert set_one(node, 'use_sim_time', False).successful
        assert not node.get_clock().ros_time_is_active
        assert node.get_clock().now().nanoseconds > 10**18
        assert set_one(node, 'use_sim_time', True).successful
        assert clock_subscriptions(node) == []
        assert node.get_clock().now().nanoseconds == 7 * period_ns
    finally:
        node.close()
        node.destroy_node()


def test_the_leader_takes_its_sim_time_from_the_ticks_it_accepts(context: Any,
                                                                tmp_path: Path) -> None:
    from formation_control.ros import codec

    node = make(context, 'leader', tmp_path)
    try:
        # its own /clock readers (reliable once matched, best effort now); no TimeSource
        assert len(clock_subscriptions(node)) == 1
        period_ns = node.period_ns
        node._on_clock(codec.encode_clock(5 * period_ns))
        assert node.get_clock().now().nanoseconds == 5 * period_ns
        node._on_clock(codec.encode_clock(5 * period_ns + 1000 * 10**9))   # a jump: dropped
        assert node.get_clock().now().nanoseconds == 5 * period_ns
    finally:
        node.close()
        node.destroy_node()


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_step_inputs_keep_every_step_in_lockstep_and_the_newest_in_realtime(
        context: Any, tmp_path: Path, mode: str) -> None:
    # realtime: a node that falls behind takes the newest input, not a backlog that grows
    # in its executor's queue (in front of its parameter services)
    depth = 100 if mode == 'lockstep' else 10
    for kind, topics in (('follower', {'/robot_2/pose', '/robot_1/leader_estimate',
                                       '/robot_1/leader_estimate_age'}),
                         ('plant', {'/robot_1/wheel_effort', '/robot_3/wheel_effort'}),
                         ('leader', {'/clock'})):
        params = {'robot_id': 2} if kind == 'follower' else {}
        node = make(context, kind, tmp_path, mode=mode, **params)
        try:
            if kind == 'leader':
                node._start()          # its reliable /clock reader, made once matched
            depths = {(sub.topic_name, sub.qos_profile.depth) for sub in node.subscriptions
                      if sub.topic_name in topics and sub.qos_profile.reliability.name
                      == 'RELIABLE'}
            assert {topic for topic, _ in depths} == topics, (kind, depths)
            assert {d for _, d in depths} == {depth}, (kind, depths)
        finally:
            node.close()
            node.destroy_node()
