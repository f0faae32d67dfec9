"""Lockstep over DDS under timing faults, and runs that cannot go on (issue 9.1, 9.2).

- exact: a follower stopped (SIGSTOP) again and again during the run only makes the others
  wait; the run still equals the in-process engine to round-off;
- no hangs: every follower killed, or the only follower of a one-follower team killed,
  ends the run with one clear line and a non-zero status, the bag closed and readable.
  The time from the kill to the orchestrator's exit is measured (printed with ``-s``).

Every run has its own ``ROS_DOMAIN_ID`` and localhost discovery (test_faults_dds's
helpers); a SIGKILLed process's shared-memory files are removed afterwards.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from test_dds_system import (
    PAPER,
    RUN_TIMEOUT_S,
    TOLERANCE,
    next_domain_id,
    output,
    truth_difference,
)
from test_faults_dds import (
    WAIT_FOR_PROBE,
    pid_of,
    probe,
    run_orchestrator,
    shm_leftovers,  # noqa: F401 (a fixture)
    sigkill,
)

from formation_control import bag
from formation_control.core import engine
from formation_control.core.params import load_scenario
from formation_control.ros.names import EXIT_STALLED

pytestmark = [pytest.mark.dds, pytest.mark.slow]

SCN = load_scenario(PAPER)
#: Wall seconds each SIGSTOP lasts: well below the timeouts the run is given.
STOP_S = 0.4
#: Timeouts of the stopped run [s]: generous, so that only a fault could make them fire.
TIMEOUTS = ('--neighbour-timeout', '3', '--follower-timeout', '4')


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
            os.kill(pid, signal.SIGSTOP)
            stopped_at.append(p.clock_s)
            try:
                time.sleep(STOP_S)         # the fault itself: the process does not run
            finally:
                os.kill(pid, signal.SIGCONT)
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


def one_follower_scenario(path: Path) -> Path:
    """Write the paper scenario with follower 1 alone (linked to the leader)."""
    data = yaml.safe_load(PAPER.read_text())
    data['followers'] = data['followers'][:1]
    data['graph']['adjacency'] = [[0]]
    data['scenario']['name'] = 'alone'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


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


def check_stalled(proc: subprocess.Popen, log: str, exit_s: float, bag_path: Path) -> None:
    """Check that the run ended soon with one clear line, non-zero, its bag closed."""
    assert proc.returncode == EXIT_STALLED, log
    lines = [line for line in log.splitlines() if 'run failed at step' in line]
    assert len(lines) == 1 and 'no follower left' in lines[0], log
    assert f'bag (closed) in {bag_path}' in lines[0], log
    assert 'Traceback' not in log, log
    run = bag.read_run(bag_path)                   # closed: readable
    assert 1.0 <= run.t[-1] < 8.0
    # the plant's follower_timeout (2 s) plus wind-down
    assert exit_s < 15.0, exit_s


def test_every_follower_killed_ends_the_run_with_an_error(
        tmp_path: Path, shm_leftovers: set[Path]) -> None:  # noqa: F811
    proc, log, exit_s, bag_path = kill_followers(tmp_path, shm_leftovers, PAPER,
                                                 list(SCN.robot_ids))
    print(f'\nevery follower SIGKILLed: orchestrator exit {proc.returncode} after '
          f'{exit_s:.2f} s')
    check_stalled(proc, log, exit_s, bag_path)


def test_the_only_follower_killed_ends_the_run_with_an_error(
        tmp_path: Path, shm_leftovers: set[Path]) -> None:  # noqa: F811
    config = one_follower_scenario(tmp_path / 'alone.yaml')
    proc, log, exit_s, bag_path = kill_followers(tmp_path, shm_leftovers, config, [1])
    print(f'\nthe only follower SIGKILLed: orchestrator exit {proc.returncode} after '
          f'{exit_s:.2f} s')
    check_stalled(proc, log, exit_s, bag_path)
