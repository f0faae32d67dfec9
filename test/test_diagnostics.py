"""Health on /diagnostics, and gains set while a follower runs.

- A running system: every node's status shows up with its keys; a follower whose
  neighbour is killed turns WARN (and says which), and so does the plant.
- A node that refuses its configuration publishes ERROR naming the key, then exits 2.
- The follower's gains are parameters that can be set while it runs, through rclpy's
  parameter client over DDS: a valid value is accepted, visible, and used from the next
  step with the follower's state kept; an invalid one is refused with a reason that names
  the key.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_dds_system import PAPER, next_domain_id, ros_env
from test_faults_dds import (
    PROBE_NODE,
    SCN,
    pid_of,
    probe,
    remove_unused_shm,
    run_orchestrator,
    sigkill,
    values_of,
)

from formation_control.core.follower import Follower
from formation_control.ros import codec
from formation_control.ros.names import CONFIG_ERROR_LINGER_ENV, period_ns

pytestmark = pytest.mark.dds

FOLLOWER_KEYS = {
    'robot_id', 'mode', 'step', 'linked', 'neighbours', 'silent_neighbours', 'leader_silent',
    'cut_off', 'leader_info_age_s', 'overruns', 'skipped_steps', 'step_time_ms_max',
    'sim_time_s', 'rate_hz:/robot_1/pose', 'received:/robot_1/pose',
    'age_s:/leader/state', 'wall_age_s:/leader/state', 'age_s:/robot_2/leader_estimate',
    'age_s:/robot_3/leader_estimate', 'left_out_steps:/robot_3/leader_estimate',
    'injected_drops:/robot_2/leader_estimate', 'rate_hz:/robot_2/leader_estimate',
    *(f'dropped:{c}' for c in ('malformed', 'non_finite', 'out_of_range', 'unknown_robot_id',
                               'out_of_order', 'future_stamp', 'stale')),
}
PLANT_KEYS = {'step', 'steps', 'mode', 'state', 'not_waited_for', 'deadline_misses:robot_1',
              'rate_hz:/robot_3/wheel_effort', 'dropped:non_finite', 'sim_time_s'}
LEADER_KEYS = {'step', 'silent', 'silence_window_s', 'published', 'rate_hz:/clock'}
RECORDER_KEYS = {'bag', 'messages', 'state', 'rate_hz:/robot_1/ground_truth'}
OK, WARN, ERROR = b'\x00', b'\x01', b'\x02'


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Keep this process's own DDS participants on this host."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_LOG_DIR', str(tmp_path / 'ros_log'))


@pytest.mark.slow
def test_every_node_reports_and_a_dead_neighbour_turns_followers_to_warn(
        tmp_path: Path) -> None:
    leftovers: set[Path] = set()
    try:
        _every_node_reports(tmp_path, leftovers)
    finally:
        remove_unused_shm(leftovers)       # what the SIGKILL left in /dev/shm


def _every_node_reports(tmp_path: Path, shm_leftovers: set[Path]) -> None:
    domain_id = next_domain_id()
    record = tmp_path / 'rec'
    nodes = ['/plant', '/leader', '/recorder',
             *(f'/robot_{i}/follower' for i in SCN.robot_ids)]
    with probe(domain_id) as p, run_orchestrator(
            tmp_path, PAPER, '--duration', '120', '--record', str(record), '--no-figures',
            '--allow-node', PROBE_NODE, domain_id=domain_id) as proc:
        def running() -> bool:
            if not all(p.status(n) is not None and p.status(n).level == OK for n in nodes):
                return False
            follower = values_of(p.status('/robot_1/follower'))
            # statuses come at 1 Hz: the recorder's may predate the topics it then took
            reported = all(keys <= set(values_of(p.status(name))) for name, keys in (
                ('/plant', PLANT_KEYS), ('/leader', LEADER_KEYS), ('/recorder', RECORDER_KEYS)))
            return int(values_of(p.status('/plant'))['step']) > 100 and reported \
                and int(follower['step']) > 100 and float(follower['rate_hz:/robot_1/pose']) > 0

        p.spin_until(running, 'every node OK and running', proc)
        follower = values_of(p.status('/robot_1/follower'))
        assert FOLLOWER_KEYS <= set(follower), FOLLOWER_KEYS - set(follower)
        assert follower['linked'] == 'true' and follower['neighbours'] == '[2, 3]'
        assert float(follower['age_s:/robot_2/leader_estimate']) <= 0.05
        assert 'age_s:/leader/state' not in values_of(p.status('/robot_2/follower'))
        for name, keys in (('/plant', PLANT_KEYS), ('/leader', LEADER_KEYS),
                           ('/recorder', RECORDER_KEYS)):
            got = set(values_of(p.status(name)))
            assert keys <= got, (name, keys - got)
        assert p.status('/robot_2/follower').hardware_id == 'robot_2'

        sigkill(pid_of(record / 'logs', 'follower_3', proc), shm_leftovers)

        def warned(node: str) -> bool:
            status = p.status(node)
            return status.level == WARN and 'neighbour(s) [3] silent' in status.message

        def plant_waits_for_all_but_3() -> bool:
            status = p.status('/plant')
            return status.level == WARN and values_of(status)['not_waited_for'] == '[3]'

        # under load the plant (follower_timeout 2 s) may also give up for a moment on a
        # follower still waiting out neighbour 3 (neighbour_timeout 1 s); it waits for it
        # again when its effort comes, so the end state is awaited, not the first warning
        p.spin_until(lambda: warned('/robot_1/follower') and warned('/robot_2/follower')
                     and plant_waits_for_all_but_3(),
                     'followers 1 and 2 report neighbour 3 silent, the plant waits for all '
                     'but 3', proc)
        plant = p.status('/plant')
        assert 'no longer waiting for follower(s) [3]' in plant.message
        assert values_of(plant)['not_waited_for'] == '[3]'
        assert values_of(p.status('/robot_1/follower'))['silent_neighbours'] == '[3]'
        # 1 still hears the leader: degraded, not cut off
        assert values_of(p.status('/robot_1/follower'))['cut_off'] == 'false'
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)


def test_a_refused_configuration_is_an_error_on_diagnostics(tmp_path: Path) -> None:
    domain_id = next_domain_id()
    # the node waits up to this long for this probe's reader, then until it has the status:
    # 3 s by default, which the discovery under two test suites at once once exceeded
    env = {**ros_env(tmp_path, domain_id), CONFIG_ERROR_LINGER_ENV: '30'}
    with probe(domain_id) as p:
        node = subprocess.Popen(
            [sys.executable, '-m', 'formation_control.nodes.follower_node', '--ros-args',
             '-r', '__ns:=/robot_2', '-p', f'scenario:={PAPER}', '-p', 'gains.dynamic.k4:=-2.0'],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            status = p.spin_until(lambda: p.status('/robot_2/follower'), 'an ERROR status',
                                  timeout_s=45)
        finally:
            _, err = node.communicate(timeout=45)
    assert node.returncode == 2, err
    assert status.level == ERROR
    assert 'gains.dynamic.k4: must be positive' in status.message
    assert values_of(status)['config_error'].startswith('gains.dynamic.k4')


# -- parameters at run time ---------------------------------------------------------------

class InProcess:
    """Follower 2 in this process, and a parameter client in another context (over DDS)."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        from formation_control.nodes.follower_node import FollowerNode

        self.contexts = [Context(), Context()]
        for context in self.contexts:
            rclpy.init(context=context, domain_id=domain_id)
        self.node = FollowerNode(context=self.contexts[0], namespace='/robot_2',
                                 parameter_overrides=[Parameter('scenario', value=str(PAPER))])
        self.client_node = rclpy.create_node('param_test_client', context=self.contexts[1])
        self.client = AsyncParameterClient(self.client_node, '/robot_2/follower')
        self.executors = [SingleThreadedExecutor(context=c) for c in self.contexts]
        self.executors[0].add_node(self.node)
        self.executors[1].add_node(self.client_node)

    def spin_until_done(self, future: Any, timeout_s: float = 20.0) -> Any:
        """Spin both sides in this thread until ``future`` is done; return its result."""
        deadline = time.monotonic() + timeout_s
        while not future.done():
            assert time.monotonic() < deadline, 'no answer from the parameter service'
            for executor in self.executors:
                executor.spin_once(timeout_sec=0.01)
        return future.result()

    def set(self, name: str, value: Any) -> Any:
        """Set one parameter through the service; return its SetParametersResult."""
        from rclpy.parameter import Parameter

        response = self.spin_until_done(self.client.set_parameters(
            [Parameter(name, value=value)]))
        return response.results[0]

    def get(self, name: str) -> Any:
        """Return a parameter's value as the service reports it."""
        response = self.spin_until_done(self.client.get_parameters([name]))
        return response.values[0].double_value

    def close(self) -> None:
        import rclpy
        for executor in self.executors:
            executor.shutdown(timeout_sec=0)
        self.node.destroy_node()
        self.client_node.destroy_node()
        for context in self.contexts:
            rclpy.try_shutdown(context=context)


def _pose_bytes(k: int) -> bytes:
    """Pose k of follower 2 (moving along x), as the plant would send it."""
    x, y, theta = SCN.follower(2).initial_pose
    return codec.PoseEncoder().encode(k * period_ns(SCN.scenario.control_period), x + 0.01 * k, y,
                                       math.sin(theta / 2), math.cos(theta / 2))


def _estimate_bytes(k: int, state: list[float]) -> bytes:
    """Encode a neighbour's leader estimate of step k."""
    return codec.OdometryEncoder('leader').encode(k * period_ns(SCN.scenario.control_period),
                                                  state)


def _ready(ends: InProcess) -> Any:
    """Return a future done once the follower's parameter services are discovered."""
    from rclpy.task import Future

    future = Future()
    deadline = time.monotonic() + 20.0

    def poll() -> None:
        if ends.client.services_are_ready():
            future.set_result(True)
        elif time.monotonic() > deadline:
            future.set_result(False)

    ends.timer = ends.client_node.create_timer(0.02, poll)
    return future


def test_gains_are_set_while_running_and_bad_values_refused() -> None:
    ends = InProcess(next_domain_id())
    try:
        assert ends.spin_until_done(_ready(ends)), 'parameter services not found'
        node = ends.node
        follower = node.follower
        outputs: list[Any] = []
        step = follower.step
        follower.step = lambda *a, **kw: outputs.append(step(*a, **kw)) or outputs[-1]
        node.on_pose(_pose_bytes(0))
        state = follower._state
        assert len(outputs) == 1

        result = ends.set('gains.kinematic.k1', 3.0)
        assert result.successful, result.reason
        assert ends.get('gains.kinematic.k1') == 3.0
        assert follower.scenario.gains.kinematic.k1 == 3.0
        assert node.follower is follower and follower._state is state   # state kept

        # from the next step on: the same as a Follower given the new gain after step 0
        estimates = {1: [1.0, 4.0, 0.0, 0.1, 0.0], 3: [1.1, 3.9, 0.01, 0.1, 0.0]}
        for j, value in estimates.items():
            node.on_neighbour_age(j, codec.AgeEncoder().encode(0, 0.0))
            node.on_neighbour(j, _estimate_bytes(0, value))
        node.on_pose(_pose_bytes(1))
        assert len(outputs) == 2
        heard = {j: codec.decode_odometry(_estimate_bytes(0, v))[1]
                 for j, v in estimates.items()}
        poses = [codec.decode_pose(_pose_bytes(k))[1] for k in range(2)]
        for scenario, same in ((follower.scenario, True), (SCN, False)):
            ref = Follower(SCN, 2)
            ref.step(0, poses[0], None, {})
            ref.scenario = scenario
            want = ref.step(1, poses[1], None, heard)
            assert np.array_equal(outputs[1].effort, want.effort) == same

        # refused, with the reason naming the key; nothing changes
        for name, value, text in [
                ('gains.observer.c1', -1.0, 'gains.observer.c1: must be positive'),
                ('gains.estimator.kb1', 0.01, 'gains.estimator.kb1: must be >= sup|dv0/dt|'),
                # statically typed: rclpy refuses another type before the node's check
                ('gains.kinematic.k2', 'fast', "Wrong parameter type, expected 'Type.DOUBLE'"),
                ('gains.kinematic.k1', 1e9, 'gains.kinematic.k1: along-track tracking error'),
                ('gains.dynamic.k4', math.nan, 'gains.dynamic.k4: must be finite'),
                ('robot_id', 3, 'robot_id'),
        ]:
            result = ends.set(name, value)
            assert not result.successful, name
            assert text in result.reason, (name, result.reason)
        assert ends.get('gains.observer.c1') == SCN.gains.observer.c1
        assert follower.scenario.gains.observer.c1 == SCN.gains.observer.c1
        assert follower.scenario.gains.kinematic.k1 == 3.0
        assert node.gain_updates == 1
    finally:
        ends.close()
