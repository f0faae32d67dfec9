"""Faults over DDS: a follower killed mid-run, a silent leader, lossy links.

Every run has its own ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_LOG_DIR`` under the test's tmp dir; the orchestrator is always reaped (its children
die with it). A process killed with SIGKILL cannot remove its Fast DDS shared-memory files
(/dev/shm/fastrtps_*; with LOCALHOST discovery rmw_fastrtps always creates its segment, and
port files too where shared memory carries data, not with the project's profile): the
test notes the files the victim has open just before the kill (:func:`shm_files_of`) and
removes those that no live process uses once the run is over (:func:`remove_unused_shm`).
The helpers here are shared with the other fault and diagnostics tests.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from test_dds_system import (
    EXACT_TIMEOUTS,
    PAPER,
    RUN_TIMEOUT_S,
    TOLERANCE,
    next_domain_id,
    output,
    realtime_pace_lost,
    run_recorded,
    truth_difference,
)
from test_dds_system import orchestrator as run_orchestrator

from formation_control import bag
from formation_control.core import engine
from formation_control.core.leader import leader_state
from formation_control.core.params import Scenario, load_scenario
from formation_control.core.recording import RunArrays
from formation_control.ros.names import EXIT_NAMELESS, SUMMARY_PREFIX
from formation_control.tools.run.orchestrator import parse_summary

pytestmark = [pytest.mark.dds, pytest.mark.slow]

SCN = load_scenario(PAPER)
SHM = Path('/dev/shm')
#: The probe's node; runs it must watch from step 0 make the plant wait for it.
PROBE_NODE = '/fault_test_probe'
WAIT_FOR_PROBE = ('--param', f'plant:wait_for_clock_subscribers=[{PROBE_NODE}]')


def _shm_in_use(pid: int) -> set[Path]:
    """Fast DDS files under /dev/shm that process ``pid`` maps or has open."""
    found: set[Path] = set()
    base = Path('/proc') / str(pid)
    try:
        for line in (base / 'maps').read_text().splitlines():
            path = line.split(maxsplit=5)[-1] if line.count(' ') >= 5 else ''
            if path.startswith('/dev/shm/') and 'fastrtps' in path:
                found.add(Path(path))
        for fd in (base / 'fd').iterdir():
            try:
                target = Path(os.readlink(fd))
            except OSError:
                continue
            if target.parent == SHM and 'fastrtps' in target.name:
                found.add(target)
    except OSError:
        pass
    return found


def shm_files_of(pid: int) -> set[Path]:
    """Return the shared-memory files of ``pid`` and their companions (locks, mutexes)."""
    files = _shm_in_use(pid)
    companions = {SHM / f'{f.name}_el' for f in files}
    companions |= {SHM / f'sem.{f.name}_mutex' for f in files}
    return files | companions


def remove_unused_shm(files: set[Path]) -> list[Path]:
    """Remove those of ``files`` that no live process uses; return what was removed."""
    in_use: set[Path] = set()
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            in_use |= _shm_in_use(int(entry.name))
    removed = []
    for f in sorted(files):
        base = SHM / f.name.removeprefix('sem.').removesuffix('_mutex').removesuffix('_el')
        if f.exists() and f not in in_use and base not in in_use:
            with contextlib.suppress(OSError):
                f.unlink()
                removed.append(f)
    return removed


def sigkill(pid: int, leftovers: set[Path]) -> None:
    """SIGKILL ``pid``, adding its shared-memory files to ``leftovers`` (to remove later)."""
    leftovers |= shm_files_of(pid)
    os.kill(pid, signal.SIGKILL)


@pytest.fixture
def shm_leftovers() -> Iterator[set[Path]]:
    """Files of killed processes; those no longer in use are removed after the test."""
    files: set[Path] = set()
    yield files
    remove_unused_shm(files)


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Keep this process's own DDS participants (the probes) on this host too."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_LOG_DIR', str(tmp_path / 'ros_log'))


def wait_for(condition: Callable[[], Any], what: str, proc: subprocess.Popen | None = None,
             timeout_s: float = 60.0, poll_s: float = 0.02) -> Any:
    """Poll ``condition`` until it returns something truthy (fail after ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            value = condition()
            if value:
                return value
            pytest.fail(f'{what}: the orchestrator exited first\n{output(proc)}')
        time.sleep(poll_s)
    pytest.fail(f'{what}: not after {timeout_s} s'
                + (f'\n{output(proc)}' if proc is not None else ''))


def process_pids(log_dir: Path) -> dict[str, int]:
    """Name -> pid of the processes the orchestrator started (its processes.json)."""
    try:
        return {p['name']: p['pid'] for p in json.loads((log_dir / 'processes.json').read_text())}
    except (OSError, ValueError):
        return {}


def pid_of(log_dir: Path, name: str, proc: subprocess.Popen) -> int:
    """Wait until the orchestrator has started process ``name``; return its pid."""
    return wait_for(lambda: process_pids(log_dir).get(name), f'{name} started', proc)


class Probe:
    """A node of the test's own on a run's domain: the newest /clock and /diagnostics."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(PROBE_NODE.lstrip('/'), context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.clock_s = -1.0
        self.statuses: dict[str, Any] = {}           # status name -> newest DiagnosticStatus
        self.history: list[Any] = []
        self.stamped: list[tuple[float, Any]] = []   # (header stamp [s], status), as received
        latched = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      latched)
        # volatile, as the plant offers it; the plant waits until it has matched this
        # reader (wait_for_clock_subscribers) before step 0
        self.node.create_subscription(Clock, '/clock', self._on_clock, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE))
        # follower 3's own progress (best effort: matches a reliable or best-effort writer)
        from nav_msgs.msg import Odometry
        self.robot_3_s = -1.0
        self.node.create_subscription(Odometry, '/robot_3/leader_estimate', self._on_robot_3,
                                      QoSProfile(depth=10,
                                                 reliability=ReliabilityPolicy.BEST_EFFORT,
                                                 durability=DurabilityPolicy.VOLATILE))

    def _on_robot_3(self, msg: Any) -> None:
        stamp = msg.header.stamp
        self.robot_3_s = max(self.robot_3_s, stamp.sec + stamp.nanosec * 1e-9)

    def _on_clock(self, msg: Any) -> None:
        self.clock_s = max(self.clock_s, msg.clock.sec + msg.clock.nanosec * 1e-9)

    def _on_diagnostics(self, msg: Any) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        for status in msg.status:
            self.statuses[status.name] = status
            self.history.append(status)
            self.stamped.append((stamp, status))

    def status(self, node: str) -> Any:
        """Newest status of node ``node`` (fully qualified name), None if none yet."""
        return self.statuses.get(f'formation_control: {node}')

    def spin_until(self, condition: Callable[[], Any], what: str,
                   proc: subprocess.Popen | None = None, timeout_s: float = 60.0) -> Any:
        """Spin until ``condition()`` is truthy; fail after ``timeout_s`` or if proc ends."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            value = condition()
            if value:
                return value
            if proc is not None and proc.poll() is not None:
                pytest.fail(f'{what}: the orchestrator exited first\n{output(proc)}')
        pytest.fail(f'{what}: not after {timeout_s} s; statuses: '
                    f'{ {n: (s.level, s.message) for n, s in self.statuses.items()} }'
                    + (f'\n{output(proc)}' if proc is not None else ''))

    def close(self) -> None:
        import rclpy
        self.executor.shutdown(timeout_sec=0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@contextmanager
def probe(domain_id: int) -> Iterator[Probe]:
    """Yield a :class:`Probe`; always shut it down."""
    p = Probe(domain_id)
    try:
        yield p
    finally:
        p.close()


def values_of(status: Any) -> dict[str, str]:
    """KeyValue pairs of a DiagnosticStatus as a dict."""
    return {kv.key: kv.value for kv in status.values}


def slot_errors(run: RunArrays, scn: Scenario) -> np.ndarray:
    """Distance of every follower to its slot at every step, (K, N) (NaN if unknown).

    The slots follow the scenario's leader (not the bag's /leader/state, which has gaps
    when the leader was silent).
    """
    offsets = np.array([f.offset for f in scn.followers])
    leader = np.array([leader_state(scn.leader, t) for t in run.t])
    slots = leader[:, None, :2] - offsets
    return np.hypot(*(run.truth[..., :2] - slots).transpose(2, 0, 1))


def last_finite(values: np.ndarray) -> int:
    """Index of the last step with a finite value (-1 if none)."""
    ok = np.flatnonzero(np.isfinite(values))
    return int(ok[-1]) if ok.size else -1


def kill_follower_3_at_2s(tmp: Path, leftovers: set[Path], *options: str
                          ) -> tuple[subprocess.Popen, str, int, RunArrays, float]:
    """Run the paper scenario, SIGKILL follower 3 once it has published its step of 2 s.

    Return the orchestrator, its output, the killed pid, the recorded run, and the sim
    time of follower 3's newest estimate when the kill was sent (not the plant's clock: in
    realtime a follower under load runs behind it, by more than a step at times).
    """
    domain_id = next_domain_id()
    record = tmp / 'rec'
    with probe(domain_id) as p, run_orchestrator(
            tmp, PAPER, '--record', str(record), '--no-figures', *WAIT_FOR_PROBE, *options,
            domain_id=domain_id) as proc:
        pid = pid_of(record / 'logs', 'follower_3', proc)
        p.spin_until(lambda: p.robot_3_s >= 2.0, 'follower 3 at sim time 2 s', proc)
        killed_at = p.robot_3_s
        sigkill(pid, leftovers)
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    return proc, log, pid, bag.read_run(record / 'bag'), killed_at


#: Follower streams published reliably in every run of these tests.
RELIABLE_STREAMS = ('effort', 'cmd', 'state_estimate')


def proc_log_dir(log: str) -> Path:
    """Return the run's log directory, from the orchestrator's first line."""
    found = re.search(r'logs in (.+)$', log, re.MULTILINE)
    assert found, log
    return Path(found.group(1))


def misses_while_alive(log_dir: Path, rid: int) -> int:
    """Deadline misses the plant counted for follower ``rid`` up to its newest effort."""
    summary = parse_summary((log_dir / 'plant.out').read_text(), SUMMARY_PREFIX)
    assert summary is not None, log_dir
    newest = summary['last_effort_steps'][str(rid)]
    after = summary['steps'] - 1 - newest       # ticks after it: every one a miss
    return summary['deadline_misses'][str(rid)] - after


def check_killed_run(proc: subprocess.Popen, log: str, pid: int, run: RunArrays,
                     killed_at: float, bound_m: float, complete: bool = True) -> None:
    """Check a run with follower 3 killed: the report, the bag, the others in formation.

    Realtime (``complete`` False): the formation bound only if the machine held the pace.
    """
    assert proc.returncode == 1, log
    assert re.search(rf'follower_3 \(pid {pid}\) exited early, \d+\.\d+ s after the run '
                     r'started \(\d\d:\d\d:\d\d\): killed by SIGKILL', log), log
    assert re.search(r'follower_3 +pid \d+ +killed by SIGKILL', log), log
    n3 = run.robot_ids.index(3)
    # realtime on a machine that cannot hold 100 Hz: steps are skipped by design, so what
    # depends on the pace is not checked (a soak lane saw 83 % of follower 3's steps)
    lost = None if complete else realtime_pace_lost(log, len(run.t), followers=(1, 2))
    # realtime: a follower skips a step only when it is behind, and every step it skips is
    # a tick at which the plant had no effort of the step before: a deadline miss. The
    # plant counts misses of follower 3 after the kill too (every tick after its newest
    # effort), so what it missed while alive is the rest.
    missed_alive = None if complete else misses_while_alive(proc_log_dir(log), 3)
    stepped = np.isfinite(run.effort[:, n3, 0])
    for name in ('leader_estimate', 'effort', 'cmd', 'state_estimate'):
        data = getattr(run, name)[:, n3, 0]
        last = last_finite(data)
        # its data stops where it was killed ...
        assert killed_at - 0.1 <= run.t[last] <= killed_at + 1.0, (name, run.t[last])
        # ... and is there up to then
        absent = int((~np.isfinite(data[:last])).sum())
        assert np.isfinite(data[:last]).any(), name
        if complete:
            assert absent == 0, (name, absent)
            continue
        if lost is not None:
            continue    # the recorder too may have been more than a writer's history behind
        if name in RELIABLE_STREAMS:
            # (reliable: the recorder gets every message sent while it is less than the
            # writer's history, STREAM_DEPTH steps, behind)
            assert absent <= missed_alive, (name, absent, missed_alive)
        else:
            # best effort (the estimates in this run): DDS may drop any sample, and does:
            # the recorder lost 14-24 consecutive estimates in 2 of 3 runs on a machine
            # just booted, with every reliable stream complete; what it has, follower 3
            # computed at a step it stepped
            assert stepped[:last][np.isfinite(data[:last])].all(), name
    assert np.isfinite(run.truth[-1, n3, 0])      # the plant still moves its robot
    end = last_finite(run.truth[:, 0, 0])
    assert run.t[end] >= 7.9
    errors = slot_errors(run, SCN)[end]
    if lost is not None:
        pytest.skip(f'{lost} (every other check passed; errors {errors})')
    pace = [line for line in log.splitlines() if 'real-time factor' in line]
    for rid in (1, 2):
        assert errors[run.robot_ids.index(rid)] < bound_m, (errors, pace)


def test_follower_killed_mid_lockstep_run(tmp_path: Path, shm_leftovers: set[Path]) -> None:
    proc, log, pid, run, killed_at = kill_follower_3_at_2s(tmp_path, shm_leftovers,
                                                           '--duration', '8')
    check_killed_run(proc, log, pid, run, killed_at, 0.1)
    # the plant gave up on it; so did its neighbours (and said so)
    assert 'followers no longer waited for: [3]' in log
    # and the orchestrator says what each follower left out (from their summaries); under
    # load a late live neighbour may be left out for a step too, listed before robot 3
    for rid in (1, 2):
        assert re.search(rf'follower_{rid} left out of the consensus \(steps\): '
                         r'(?:[^,\n]+, )*/robot_3/leader_estimate \d+', log), log
    for rid in (1, 2):
        err = (tmp_path / 'rec' / 'logs' / f'follower_{rid}.err').read_text()
        # whichever comes first: its neighbour_timeout, or its lease ending (3 s)
        assert re.search(r'(nothing from 3 for 1\.0 s|3 left the graph \(no publisher\)); '
                         'going on without', err), err


def test_follower_killed_mid_realtime_run(tmp_path: Path, shm_leftovers: set[Path]) -> None:
    # best-effort estimates too: what a user would choose on a lossy link, in realtime
    proc, log, pid, run, killed_at = kill_follower_3_at_2s(
        tmp_path, shm_leftovers, '--duration', '8', '--mode', 'realtime', '--estimate-qos',
        'best_effort')
    check_killed_run(proc, log, pid, run, killed_at, 0.2, complete=False)
    n1 = run.robot_ids.index(1)
    assert np.isfinite(run.leader_estimate[-20:, n1, 0]).any()   # best effort was recorded


def test_leader_silence_then_reconvergence(tmp_path: Path) -> None:
    domain_id = next_domain_id()
    record = tmp_path / 'rec'
    with probe(domain_id) as p, run_orchestrator(
            tmp_path, PAPER, '--duration', '10', '--record', str(record), '--no-figures',
            '--leader-silence', '2:4', '--neighbour-timeout', '0.5', *WAIT_FOR_PROBE,
            domain_id=domain_id) as proc:
        def seen(node: str, level: bytes, text: str) -> bool:
            return any(s.name.endswith(node) and s.level == level and text in s.message
                       for s in p.history)

        p.spin_until(lambda: seen('/robot_1/follower', b'\x01', 'the leader is silent'),
                     'follower 1 reports the silent leader', proc)
        p.spin_until(lambda: seen('/robot_2/follower', b'\x01', 'cut off from the leader'),
                     'follower 2 reports itself cut off', proc)
        p.spin_until(lambda: seen('/leader', b'\x01', 'silent (fault injection)'),
                     'the leader reports its silence', proc)
        warned = len(p.history)
        p.spin_until(lambda: any(s.name.endswith('/robot_1/follower') and s.level == b'\x00'
                                 for s in p.history[warned:]), 'follower 1 back to OK', proc)
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 0, log
    # the leader's status changes at the step its silence starts and ends (its clock is the
    # step's), not at its next 1 Hz tick, which a fast lockstep run can pass in between
    leader = [(t, s.level) for t, s in p.stamped if s.name.endswith(': /leader')]
    first_warn = next(i for i, (_, level) in enumerate(leader) if level == b'\x01')
    first_ok_after = next(i for i in range(first_warn, len(leader)) if leader[i][1] == b'\x00')
    assert leader[first_warn][0] == pytest.approx(2.0, abs=1e-9), leader
    assert leader[first_ok_after][0] == pytest.approx(4.0, abs=1e-9), leader
    run = bag.read_run(record / 'bag')
    # nothing from the leader while it was silent, and the followers went on without it
    silent = (run.t >= 2.0) & (run.t < 4.0 - 1e-9)
    assert not np.isfinite(run.leader[silent, 0]).any()
    assert np.isfinite(run.truth[silent, 0, 0]).all()
    errors = slot_errors(run, SCN)
    ref = slot_errors(engine.run(SCN, duration=10.0), SCN)
    # bounded while the leader is silent and after (measured: at most 0.36 m worse than
    # without the silence, follower 1 just after it), then back in formation
    assert np.nanmax(errors - ref) < 0.6, np.nanmax(errors - ref, axis=0)
    assert np.nanmax(errors[run.t >= 4.0] - ref[run.t >= 4.0]) > 0.05   # it did matter
    end = last_finite(run.truth[:, 0, 0])
    assert run.t[end] >= 9.9
    assert np.nanmax(errors[run.t >= 8.0]) < 0.1, np.nanmax(errors[run.t >= 8.0], axis=0)
    err = (record / 'logs' / 'follower_1.err').read_text()
    assert 'nothing from leader' in err and 'the leader is back at step 400' in err, err


def _drop_run(tmp: Path, name: str, faults_file: Path) -> tuple[RunArrays, str]:
    domain_id = next_domain_id()
    record = tmp / name
    with run_orchestrator(tmp, PAPER, '--duration', '8', '--record', str(record),
                          '--no-figures', '--faults', str(faults_file),
                          domain_id=domain_id) as proc:
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 0, log
    return bag.read_run(record / 'bag'), log


def test_drop_30_percent_on_every_link_converges_and_is_reproducible(tmp_path: Path) -> None:
    faults_file = tmp_path / 'drop.yaml'
    faults_file.write_text(yaml.safe_dump({'seed': 11, 'default': {'drop': 0.3},
                                           'leader': {'drop': 0.3}}))
    first, _ = _drop_run(tmp_path, 'a', faults_file)
    second, _ = _drop_run(tmp_path, 'b', faults_file)
    errors = slot_errors(first, SCN)
    assert first.t[last_finite(first.truth[:, 0, 0])] >= 7.9
    assert (errors[-1] < 0.1).all(), errors[-1]
    assert np.nanmax(errors[first.t >= 6.0]) < 0.15
    # the drops changed the run (it is not the engine's) ...
    ref = engine.run(SCN, duration=8.0)
    assert np.nanmax(np.abs(first.truth[..., :2] - ref.truth[..., :2])) > 1e-6
    # ... the same way twice: the fault model is seeded and lockstep is deterministic
    assert np.array_equal(first.truth, second.truth, equal_nan=True)
    err = (tmp_path / 'a' / 'logs' / 'follower_2.err').read_text()
    assert 'messages dropped by the fault model' in err, err
    assert 'nothing from' not in err       # no drop was ever waited for


#: ``--node-prefix`` of a run in which some processes hear no node names at their first
#: start (argv: a directory, the process name, the node's command): such a process leaves a
#: mark and exits EXIT_NAMELESS at once, as a node does that waited on a nameless graph for
#: NAMELESS_TIMEOUT_S (test_nameless.py has that watch); started again, it runs the node.
_NAMELESS_AT_FIRST = f"""
import os, sys
from pathlib import Path
mark = Path(sys.argv[1]) / sys.argv[2]
if sys.argv[2] in ('plant', 'follower_2') and not mark.exists():
    mark.write_text('started once')
    sys.exit({EXIT_NAMELESS})
os.execv(sys.argv[3], sys.argv[3:])
"""


def test_processes_that_heard_no_node_names_are_started_again(tmp_path: Path) -> None:
    script = tmp_path / 'nameless_at_first.py'
    script.write_text(_NAMELESS_AT_FIRST)
    prefix = f'{sys.executable} {script} {tmp_path} {{name}}'
    run, log = run_recorded(tmp_path, PAPER, 'rec', '--duration', '4', '--node-prefix', prefix,
                            *EXACT_TIMEOUTS)
    for name in ('plant', 'follower_2'):
        assert (tmp_path / name).exists()
        lines = [line for line in log.splitlines()
                 if line.startswith(f'formation-control run: {name} (pid')
                 and 'heard no node names' in line]
        assert len(lines) == 1 and '(1 of 2)' in lines[0], log
    assert 'exited early' not in log, log
    # nothing of the run was lost: it is the engine's, to round-off
    assert truth_difference(run, engine.run(SCN, duration=4.0)) < TOLERANCE
