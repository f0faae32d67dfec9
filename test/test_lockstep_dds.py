"""Lockstep over DDS under timing faults, and runs that cannot go on (issue 9.1, 9.2).

- exact: a follower stopped (SIGSTOP) again and again during the run only makes the others
  wait; the run still equals the in-process engine to round-off;
- no hangs: every follower killed, or the only follower of a one-follower team killed,
  ends the run with one clear line and a non-zero status, the bag closed and readable.
  The time from the kill to the orchestrator's exit is measured (printed with ``-s``);
- isolated: a second run on a domain in use, or a run on a domain where other nodes live,
  refuses with one line; the first run is as a lone one;
- foreign inputs: an extra publisher on an input is an ERROR naming it, a /clock jump is
  refused and counted, and the run is unchanged.

Every run has its own ``ROS_DOMAIN_ID`` and localhost discovery (test_faults_dds's
helpers); a SIGKILLed process's shared-memory files are removed afterwards.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from dds_support import graph_probe, node_fqn
from test_dds_system import (
    PAPER,
    RUN_TIMEOUT_S,
    TOLERANCE,
    next_domain_id,
    output,
    truth_difference,
)
from test_faults_dds import (
    PROBE_NODE,
    WAIT_FOR_PROBE,
    Probe,
    pid_of,
    probe,
    run_orchestrator,
    shm_leftovers,  # noqa: F401 (a fixture)
    sigkill,
    values_of,
)
from test_ros2cli import write_solo_scenario

from formation_control import bag
from formation_control.core import engine
from formation_control.core.angles import wrap
from formation_control.core.params import load_scenario
from formation_control.nodes.plant_node import FOLLOWER_TIMEOUT
from formation_control.ros.names import EXIT_DOMAIN_BUSY, EXIT_STALLED
from formation_control.ros.qos import compatible
from formation_control.ros.runtime import WIND_DOWN_TIMEOUT_S
from formation_control.ros.share import FASTDDS_PROFILE, config_file
from formation_control.tools.run.supervisor import WATCH_PERIOD_S

pytestmark = [pytest.mark.dds, pytest.mark.slow]

SCN = load_scenario(PAPER)
#: Wall seconds each SIGSTOP lasts: well below the timeouts the run is given.
STOP_S = 0.4
#: Timeouts of the stopped run [s]: generous, so that only a fault could make them fire.
TIMEOUTS = ('--neighbour-timeout', '3', '--follower-timeout', '4')
#: Timeouts of a run whose plant a test holds (SIGSTOP) while it watches: nobody gives up on
#: anybody (a hold in mid-step leaves some followers a step ahead of the others).
HELD = ('--neighbour-timeout', '120', '--follower-timeout', '120', '--stall-timeout', '120')
#: The project's Fast DDS profile (its participant lease: 3 s).
PROFILE = config_file(FASTDDS_PROFILE)
#: Participant lease of a run whose processes a test holds [s]: longer than any hold. With
#: the profile's 3 s, a process held 3 s is gone for everybody (the plant gives up on it),
#: and once let go it has lost its peers too and rediscovers them after the step's pose was
#: sent (measured: under load a 1 s hold of the torque-limit test lasted 3 s; the follower
#: then stalled for good).
HELD_LEASE_S = 600


def held_env(tmp: Path) -> dict[str, str]:
    """Environment of a run a test holds processes of: the project's profile, long lease."""
    assert PROFILE is not None, f'no {FASTDDS_PROFILE} in config/'
    text, count = re.subn(r'(<leaseDuration>\s*<sec>)\d+(</sec>)', rf'\g<1>{HELD_LEASE_S}\2',
                          PROFILE.read_text())
    assert count == 1, f'no participant lease in {PROFILE}'
    profile = tmp / 'fastdds_held.xml'
    profile.write_text(text)
    return {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)}


@contextmanager
def stopped(pid: int) -> Iterator[None]:
    """Hold process ``pid`` (SIGSTOP) for the block; always let it go on (SIGCONT)."""
    os.kill(pid, signal.SIGSTOP)
    try:
        yield
    finally:
        os.kill(pid, signal.SIGCONT)


def test_lockstep_equals_the_engine_while_a_follower_is_stopped_again_and_again(
        tmp_path: Path) -> None:
    domain_id = next_domain_id()
    record = tmp_path / 'rec'
    stopped_at = []
    with probe(domain_id) as p, run_orchestrator(
            tmp_path, PAPER, '--duration', '6', '--record', str(record), '--no-figures',
            *TIMEOUTS, *WAIT_FOR_PROBE, domain_id=domain_id) as proc:
        pid = pid_of(record / 'logs', 'follower_2', proc)
        for t in (0.5, 1.5, 2.5, 3.5, 4.5):
            p.spin_until(lambda t=t: p.clock_s >= t, f'sim time {t} s', proc)
            with stopped(pid):
                stopped_at.append(p.clock_s)
                time.sleep(STOP_S)         # the fault itself: the process does not run
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 0, log
    assert 'no longer waited for' not in log and 'left out' not in log, log
    for rid in SCN.robot_ids:
        err = (record / 'logs' / f'follower_{rid}.err').read_text()
        assert 'going on without' not in err, err
    run = bag.read_run(record / 'bag')
    difference = truth_difference(run, engine.run(SCN, duration=6.0))
    print(f'\nSIGSTOP {STOP_S} s of follower 2 at sim {stopped_at}: lockstep - engine = '
          f'{difference:.3g} m')
    assert difference < TOLERANCE


def test_lockstep_equals_the_engine_while_links_are_delayed(tmp_path: Path) -> None:
    # wall-clock delays only (core/faults.py wall_delay_s): every estimate arrives 20 ms
    # late, what 1 hears of 2 and of the leader 35 ms late
    faults_file = tmp_path / 'slow.yaml'
    faults_file.write_text(yaml.safe_dump({
        'default': {'wall_delay_s': 0.02},
        'links': {'2>1': {'wall_delay_s': 0.035}, 'leader>1': {'wall_delay_s': 0.035}}}))
    record = tmp_path / 'rec'
    with run_orchestrator(tmp_path, PAPER, '--duration', '3', '--record', str(record),
                          '--no-figures', '--faults', str(faults_file), *TIMEOUTS) as proc:
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 0, log
    assert 'no longer waited for' not in log and 'left out' not in log, log
    run = bag.read_run(record / 'bag')
    summary = json.loads((record / 'metrics.json').read_text())['dds_run']['plant']
    # the delays were real: a step took at least the 20 ms of an estimate's hop
    assert summary['wall_s'] > 0.02 * run.steps, summary
    difference = truth_difference(run, engine.run(SCN, duration=3.0))
    print(f'\nlinks delayed 20-35 ms (wall): lockstep - engine = {difference:.3g} m, '
          f'{summary["wall_s"]:.1f} s wall')
    assert difference < TOLERANCE


def kill_followers(tmp: Path, leftovers: set[Path], config: Path, ids: list[int]
                   ) -> tuple[subprocess.Popen, str, float, Path]:
    """Run ``config``; SIGKILL the followers ``ids`` at sim 1 s; wait for the orchestrator.

    Return it, its output, the wall seconds from the kill to its exit, the bag's path.
    """
    domain_id = next_domain_id()
    record = tmp / 'rec'
    with probe(domain_id) as p, run_orchestrator(
            tmp, config, '--duration', '8', '--record', str(record), '--no-figures',
            *WAIT_FOR_PROBE, domain_id=domain_id) as proc:
        pids = [pid_of(record / 'logs', f'follower_{i}', proc) for i in ids]
        p.spin_until(lambda: p.clock_s >= 1.0, 'sim time 1 s', proc)
        killed = time.monotonic()
        for pid in pids:
            sigkill(pid, leftovers)
        proc.wait(timeout=RUN_TIMEOUT_S)
        exit_s = time.monotonic() - killed
        log = output(proc)
    return proc, log, exit_s, record / 'bag'


#: What the code bounds from the kill to the orchestrator's exit: the plant's follower_timeout,
#: its wind-down, then the others' (each node's at most WIND_DOWN_TIMEOUT_S; the others are
#: stopped once the plant has exited, seen within WATCH_PERIOD_S), and 5 s for the processes'
#: exits and the orchestrator's report under load. Measured quiet: 4.0-4.2 s (README).
EXIT_BOUND_S = (FOLLOWER_TIMEOUT.default + 2 * WIND_DOWN_TIMEOUT_S + WATCH_PERIOD_S + 5.0)


def check_stalled(proc: subprocess.Popen, log: str, exit_s: float, bag_path: Path) -> None:
    """Check that the run ended soon with one clear line, non-zero, its bag closed."""
    assert proc.returncode == EXIT_STALLED, log
    lines = [line for line in log.splitlines() if 'run failed at step' in line]
    assert len(lines) == 1 and 'no follower left' in lines[0], log
    assert f'bag (closed) in {bag_path}' in lines[0], log
    assert 'Traceback' not in log, log
    run = bag.read_run(bag_path)                   # closed: readable
    assert 1.0 <= run.t[-1] < 8.0
    assert exit_s < EXIT_BOUND_S, exit_s


def test_every_follower_killed_ends_the_run_with_an_error(
        tmp_path: Path, shm_leftovers: set[Path]) -> None:  # noqa: F811
    proc, log, exit_s, bag_path = kill_followers(tmp_path, shm_leftovers, PAPER,
                                                 list(SCN.robot_ids))
    print(f'\nevery follower SIGKILLed: orchestrator exit {proc.returncode} after '
          f'{exit_s:.2f} s')
    check_stalled(proc, log, exit_s, bag_path)


def test_the_only_follower_killed_ends_the_run_with_an_error(
        tmp_path: Path, shm_leftovers: set[Path]) -> None:  # noqa: F811
    config = write_solo_scenario(tmp_path / 'alone.yaml')
    proc, log, exit_s, bag_path = kill_followers(tmp_path, shm_leftovers, config, [1])
    print(f'\nthe only follower SIGKILLed: orchestrator exit {proc.returncode} after '
          f'{exit_s:.2f} s')
    check_stalled(proc, log, exit_s, bag_path)


#: Wall seconds a follower is frozen: beyond the plant's 2 s follower_timeout (the plant
#: goes on without it, and the poses it sends meanwhile do not reach the follower in time).
FREEZE_S = 5.0


def test_a_follower_frozen_while_the_plant_goes_on_takes_the_plants_clock_again(
        tmp_path: Path) -> None:
    domain_id = next_domain_id()
    record = tmp_path / 'rec'
    # a lease longer than the freeze (held_env): with the profile's 3 s the others also see
    # follower 1 leave the graph and meet it again, and then, in 3 of 11 runs (shared
    # memory or UDP alike), no sample passed between it and them any more (Fast DDS
    # discovery, not this code: README "Failures at run time"); nobody ends the run for a
    # 5 s silence
    with probe(domain_id) as p, run_orchestrator(
            tmp_path, PAPER, '--duration', '60', '--record', str(record), '--no-figures',
            '--stall-timeout', '60', *WAIT_FOR_PROBE, domain_id=domain_id,
            env=held_env(tmp_path)) as proc:
        pid = pid_of(record / 'logs', 'follower_1', proc)
        p.spin_until(lambda: p.clock_s >= 1.0, 'sim time 1 s', proc)
        with stopped(pid):
            time.sleep(FREEZE_S)      # the fault itself: the process does not run
        assert proc.poll() is None, 'the run ended while follower 1 was frozen: too short'
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 0, log
    logs = record / 'logs'
    plant = (logs / 'plant.err').read_text()
    follower = (logs / 'follower_1.err').read_text()
    # the plant went on without it, and took it back when its effort came again
    assert 'no longer waiting for them' in plant and 'follower 1 is back at step' in plant, \
        plant
    # the poses sent while it was frozen are lost: it took the plant's clock where it was
    assert re.search(r'the plant has gone on to step \d+ without this follower|the pose of '
                     r'steps? [\d-]+ never came', follower), follower
    assert 'Traceback' not in follower and 'no progress' not in follower, follower
    run = bag.read_run(record / 'bag')
    n1 = run.robot_ids.index(1)
    stepped = np.isfinite(run.effort[:, n1, 0])
    assert stepped[run.t >= run.t[-1] - 1.0].all()      # stepping again, up to the end
    assert not stepped.all()                             # and not over the freeze


# -- isolated runs (issue 9.3) --------------------------------------------------------------


def test_a_second_run_on_the_same_domain_refuses_and_the_first_is_unchanged(
        tmp_path: Path) -> None:
    domain_id = next_domain_id()
    record = tmp_path / 'first'
    env = held_env(tmp_path)
    with run_orchestrator(tmp_path, PAPER, '--duration', '4', '--record', str(record),
                          '--no-figures', *HELD, domain_id=domain_id, name='first',
                          env=env) as first:
        # processes.json is written once the first run holds the domain; its plant is held
        # (SIGSTOP) until the second has ended, so that it cannot have ended first (a 4 s
        # run takes ~1 s wall on a quiet machine)
        plant = pid_of(record / 'logs', 'plant', first)
        with stopped(plant), run_orchestrator(tmp_path, PAPER, '--duration', '4',
                                              domain_id=domain_id, name='second',
                                              env=env) as second:
            second.wait(timeout=RUN_TIMEOUT_S)
            refusal = output(second)
        first.wait(timeout=RUN_TIMEOUT_S)
        log = output(first)
    assert second.returncode == EXIT_DOMAIN_BUSY, refusal
    lines = [line for line in refusal.splitlines() if line.strip()]
    assert len(lines) == 1, refusal
    assert (f'ROS_DOMAIN_ID={domain_id} is in use by another formation-control run (pid '
            f'{first.pid})') in lines[0], refusal
    assert first.returncode == 0, log
    # as a lone run: the engine's, to round-off
    assert truth_difference(bag.read_run(record / 'bag'), engine.run(SCN, duration=4.0)) \
        < TOLERANCE


def test_a_run_refuses_a_domain_where_other_nodes_live(tmp_path: Path) -> None:
    domain_id = next_domain_id()
    with graph_probe(domain_id, 'somebody_else'), run_orchestrator(
            tmp_path, PAPER, '--duration', '1', domain_id=domain_id) as proc:
        proc.wait(timeout=RUN_TIMEOUT_S)
        refusal = output(proc)
    assert proc.returncode == EXIT_DOMAIN_BUSY, refusal
    # refused before any node starts: the probe (Fast DDS's default timing, announcing
    # itself every 3 s, so a 1 s look alone misses it about half the time) binds the
    # domain's ports on this host, and the look lasts until it is discovered
    assert 'process(es)' not in refusal, refusal
    lines = [line for line in refusal.splitlines() if 'refused: ' in line]
    assert len(lines) == 1, refusal
    assert (f'refused: ROS_DOMAIN_ID={domain_id} is in use: other ROS nodes live on it '
            '(/somebody_else)') in lines[0], refusal
    assert 'Traceback' not in refusal, refusal


# -- foreign inputs (issue 9.4) -------------------------------------------------------------


def watch_the_stranger(p: Probe, proc: subprocess.Popen) -> None:
    """Publish as a stranger on the run's topics; wait until the nodes have reported it."""
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

    # a stranger (the probe's node) publishes a leader estimate of robot 2, and /clock
    p.node.create_publisher(Odometry, '/robot_2/leader_estimate', QoSProfile(depth=1))
    jumper = p.node.create_publisher(Clock, '/clock', QoSProfile(depth=1))
    p.spin_until(lambda: jumper.get_subscription_count() >= 2, 'the leader matches', proc)
    jumper.publish(Clock(clock=Time(sec=1000)))     # 1000 s ahead

    def reported(node: str, text: str) -> bool:
        status = p.status(node)
        return status is not None and status.level == b'\x02' and text in status.message
    p.spin_until(lambda: reported('/robot_1/follower', 'foreign publisher(s): '
                                  f'/robot_2/leader_estimate by {PROBE_NODE}'),
                 'follower 1 reports the stranger', proc)
    p.spin_until(lambda: reported('/leader', f'/clock by {PROBE_NODE}'),
                 'the leader reports the stranger', proc)
    # sent again each 0.5 s until counted: a sample published before the leader's reader
    # has matched the probe's writer (the writer side may match first) is not delivered
    # (a soak failure: the one jump never came, 60 s, with the stranger reported)
    last_sent = time.monotonic()

    def jump_dropped() -> bool:
        nonlocal last_sent
        if int(values_of(p.status('/leader'))['dropped:future_stamp']) >= 1:
            return True
        if time.monotonic() - last_sent >= 0.5:
            jumper.publish(Clock(clock=Time(sec=1000)))
            last_sent = time.monotonic()
        return False
    p.spin_until(jump_dropped, 'the leader dropped the jump', proc)
    p.spin_until(lambda: p.status('/robot_3/follower') is not None and values_of(
        p.status('/robot_3/follower')).get(
        'foreign_publishers:/robot_2/leader_estimate') == f'[{PROBE_NODE}]',
                 'follower 3 lists the stranger', proc)


def test_foreign_publishers_are_errors_and_a_clock_jump_changes_nothing(tmp_path: Path
                                                                        ) -> None:
    domain_id = next_domain_id()
    record = tmp_path / 'rec'
    # the plant is held (SIGSTOP) while the test watches the nodes' 1 Hz diagnostics: a run
    # of 4 s took 0.96 s wall on a quiet machine, over before the reports came
    with probe(domain_id) as p, run_orchestrator(
            tmp_path, PAPER, '--duration', '4', '--record', str(record), '--no-figures',
            *HELD, *WAIT_FOR_PROBE, domain_id=domain_id, env=held_env(tmp_path)) as proc:
        plant = pid_of(record / 'logs', 'plant', proc)
        p.spin_until(lambda: p.clock_s >= 0.5, 'sim time 0.5 s', proc)
        with stopped(plant):
            watch_the_stranger(p, proc)
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 0, log
    err = (record / 'logs' / 'leader.err').read_text()
    assert f'foreign publisher on /clock: {PROBE_NODE}' in err, err
    # the jump was refused: the leader went on with the plant's ticks, the run is exact (the
    # bag also recorded the stranger's tick at 1000 s: the reader makes steps up to it)
    run = bag.read_run(record / 'bag')
    ref = engine.run(SCN, duration=4.0)
    diff = run.truth[:ref.steps] - ref.truth
    diff[..., 2] = wrap(diff[..., 2])
    assert np.abs(diff).max() < TOLERANCE


def test_an_effort_above_the_torque_limit_is_saturated_and_counted(tmp_path: Path) -> None:
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    domain_id = next_domain_id()
    record = tmp_path / 'rec'
    with probe(domain_id) as p, run_orchestrator(
            tmp_path, PAPER, '--duration', '3', '--record', str(record), '--no-figures',
            *TIMEOUTS, *WAIT_FOR_PROBE, domain_id=domain_id, env=held_env(tmp_path)) as proc:
        pid = pid_of(record / 'logs', 'follower_1', proc)
        pusher = p.node.create_publisher(JointState, '/robot_1/wheel_effort',
                                         QoSProfile(depth=1))
        p.spin_until(lambda: pusher.get_subscription_count() >= 1 and p.clock_s >= 1.0,
                     'sim time 1 s, the plant matched', proc)
        # follower 1 stopped: the plant waits for its effort of the step it is at
        with stopped(pid):
            time.sleep(0.5)      # the fault: follower 1 stays stopped; the plant waits
            # the plant is held at its step (follower_timeout 4 s): take every /clock tick
            # that is on its way, until none came for 0.5 s, to know which step that is
            quiet_since, last = time.monotonic(), p.clock_s
            while time.monotonic() - quiet_since < 0.5:
                p.executor.spin_once(timeout_sec=0.05)
                if p.clock_s != last:
                    quiet_since, last = time.monotonic(), p.clock_s
            k = round(p.clock_s / SCN.scenario.control_period)      # the step it is at
            msg = JointState(name=['left_wheel', 'right_wheel'], effort=[5e5, 5e5])
            msg.header.stamp = Time(sec=k // 100, nanosec=(k % 100) * 10_000_000)
            msg.header.frame_id = 'world'
            pusher.publish(msg)                        # 5000 times the torque limit
            p.spin_until(lambda: p.clock_s > k * SCN.scenario.control_period,
                         'the plant took it and went on', proc)
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 0, log
    summary = json.loads((record / 'metrics.json').read_text())['dds_run']['plant']
    assert summary['saturated_efforts'] == {'1': 1, '2': 0, '3': 0}, summary
    run = bag.read_run(record / 'bag')
    n1 = run.robot_ids.index(1)
    # the motors delivered at most wheel_torque_max: robot 1 moved as a robot can
    step = np.hypot(*np.diff(run.truth[:, n1, :2], axis=0).T)
    top = SCN.robot.wheel_speed_max * SCN.robot.r * SCN.scenario.control_period
    assert step.max() <= top * 1.01, (step.max(), top)


def test_leader_states_and_estimates_that_teleport_are_refused(tmp_path: Path) -> None:
    """Teleported inputs are refused as implausible; the run equals the engine.

    A stranger's leader state 5 m off and robot 2's estimate 10 m off, stamped 100 steps
    ahead of the probe's clock, so they arrive before the real ones of that step even when
    the probe's view of /clock lags by its whole queue (depth 100); 100 steps (1 s) keep
    them out of reach (1.2 m for the leader, 5.8 m for an estimate). Without the check they
    would be used at that step and the real ones dropped as out of order.

    Not every teleport need reach a follower as a refusal: a sample sent before the
    follower's reader has matched the probe's writer is not delivered, a KEEP_LAST queue
    that overflows loses its oldest, and one that comes after its step's real input is
    dropped as stale (soak failure: "refused every teleport" never came). What holds for
    every teleport is that none is used: the run equals the engine. Counted: at least one
    refusal per follower, and no more than were sent (no real input is implausible).
    """
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile

    from formation_control.core.leader import leader_state

    ahead, period = 100, SCN.scenario.control_period

    def teleported(k: int, shift: float) -> Odometry:
        x, y, theta, v, w = leader_state(SCN.leader, k * period)
        msg = Odometry()
        msg.header.stamp = Time(sec=k // 100, nanosec=(k % 100) * 10_000_000)
        msg.header.frame_id, msg.child_frame_id = 'world', 'leader'
        msg.pose.pose.position.x, msg.pose.pose.position.y = x + shift, y
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = np.sin(theta / 2), np.cos(
            theta / 2)
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, w
        return msg

    domain_id = next_domain_id()
    record = tmp_path / 'rec'
    # 8 s: the teleports are stamped up to 3.9 s; then the plant is held (SIGSTOP, long
    # timeouts) while the test waits for the 1 Hz diagnostics (a 4 s run took 1.0 s wall on
    # a quiet machine and ended before the report came)
    with probe(domain_id) as p, run_orchestrator(
            tmp_path, PAPER, '--duration', '8', '--record', str(record), '--no-figures',
            *HELD, *WAIT_FOR_PROBE, domain_id=domain_id, env=held_env(tmp_path)) as proc:
        plant = pid_of(record / 'logs', 'plant', proc)
        leader = p.node.create_publisher(Odometry, '/leader/state', QoSProfile(depth=10))
        estimate = p.node.create_publisher(Odometry, '/robot_2/leader_estimate',
                                           QoSProfile(depth=10))

        def matched(publisher: Any, topic: str, followers: set[str]) -> bool:
            # a count alone is not enough: the recorder's reader may be the one (soak
            # failure: every teleport sent before follower 1 had matched, none delivered
            # to it); the recorder's transient-local readers never match this writer
            readers = [node_fqn(i) for i in p.node.get_subscriptions_info_by_topic(topic)
                       if compatible(publisher.qos_profile, i.qos_profile)]
            return (followers <= set(readers)
                    and publisher.get_subscription_count() >= len(readers))

        p.spin_until(lambda: p.clock_s >= 0.5, 'sim time 0.5 s', proc)
        with stopped(plant):   # matching may take longer than the run (soak: > 4 s)
            p.spin_until(lambda: matched(leader, '/leader/state', {'/robot_1/follower'})
                         and matched(estimate, '/robot_2/leader_estimate',
                                     {'/robot_1/follower', '/robot_3/follower'}),
                         'the followers matched the stranger\'s writers', proc)
        sent: set[int] = set()
        while len(sent) < 20 and p.clock_s < 2.9:        # stamps within the run's 400 steps
            k = round(p.clock_s / period) + ahead
            if k not in sent:
                sent.add(k)
                leader.publish(teleported(k, 5.0))
                estimate.publish(teleported(k, 10.0))
            p.executor.spin_once(timeout_sec=0.05)
        # every teleport's step is past (the probe's /clock lags, if at all)
        p.spin_until(lambda: p.clock_s >= (max(sent) + 1) * period, 'the teleports\' steps',
                     proc)

        def refused(node: str) -> int:
            status = p.status(node)
            return -1 if status is None else int(values_of(status)['dropped:implausible'])
        with stopped(plant):
            p.spin_until(lambda: refused('/robot_1/follower') >= 1
                         and refused('/robot_3/follower') >= 1,
                         'followers 1 and 3 refused teleports', proc)
            # nothing but teleports is implausible: follower 1 hears both kinds, 3 robot 2's
            counts = refused('/robot_1/follower'), refused('/robot_3/follower')
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 0, log
    assert len(sent) >= 5, sent
    assert counts[0] <= 2 * len(sent) and counts[1] <= len(sent), (counts, len(sent))
    run = bag.read_run(record / 'bag')
    ref = engine.run(SCN, duration=8.0)
    assert truth_difference(run, ref) < TOLERANCE
