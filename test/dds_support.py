"""Helpers for tests over DDS: domains, environment, processes that are always reaped.

Every process a test starts gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a
``ROS_LOG_DIR`` under the test's tmp dir and its own ``ROS_DOMAIN_ID``; every process is
reaped (SIGINT, bounded wait, SIGKILL) when the ``with`` block is left, also by a failure.
Waiting is on the ROS graph (:func:`wait_for_endpoints`) or on a process, never a sleep.

Domain ids come from ``DOMAIN_RANGE`` (102..232), disjoint from the 1..101 that
test/test_dds_system.py and the orchestrator's default use, so runs of both in one pytest
process never share a domain. Each id is claimed with a lock file held until the process
exits, as test_dds_system does, so concurrent pytest sessions on this machine (other
checkouts included) never share one either: a foreign node in a test's domain shows up in
``ros2 node list`` and ``ros2 topic info``.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config' / 'paper.yaml'

#: Domain ids these helpers hand out (inclusive).
DOMAIN_RANGE = (102, 232)
#: Wall seconds a process gets to exit after SIGINT before it is killed.
REAP_GRACE_S = 20.0

_counter = itertools.count()
_domain_locks: list[int] = []        # open lock files: held until this process exits


def next_domain_id(domain_range: tuple[int, int] = DOMAIN_RANGE) -> int:
    """Return a ROS_DOMAIN_ID in ``domain_range`` that no other call or concurrent session has.

    The pid and a counter choose where to start looking; the first id whose lock file
    (``formation_control_dds_domain_<id>.lock`` in the temp dir) can be locked is taken and
    held until this process exits.
    """
    low, high = domain_range
    count = high - low + 1
    start = os.getpid() * 7 + next(_counter) * 29
    for offset in range(count):
        domain_id = low + (start + offset) % count
        path = Path(tempfile.gettempdir()) / f'formation_control_dds_domain_{domain_id}.lock'
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _domain_locks.append(fd)
        return domain_id
    raise RuntimeError(f'no free ROS domain id in {low}..{high}')


def ros_env(tmp: Path, domain_id: int) -> dict[str, str]:
    """Environment of a process a test starts: localhost only, logs under ``tmp``."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(tmp / 'ros_log')
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def reap(proc: subprocess.Popen, grace_s: float = REAP_GRACE_S) -> None:
    """Stop ``proc`` cleanly if it still runs (SIGINT, then SIGKILL) and reap it."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    proc.wait()


class Processes:
    """Processes of one test; :meth:`reap_all` (on leaving ``with``) stops every one."""

    def __init__(self, tmp: Path, domain_id: int) -> None:
        """Start nothing yet; logs go to ``tmp``."""
        self.tmp, self.domain_id = tmp, domain_id
        self.env = ros_env(tmp, domain_id)
        self.procs: list[subprocess.Popen] = []
        self.orchestrated: list[Any] = []        # supervisor.NodeProcess

    def __enter__(self) -> Processes:
        """Return self."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Reap everything, also after a failure."""
        self.reap_all()

    def start(self, name: str, argv: Sequence[str]) -> subprocess.Popen:
        """Start ``argv`` with the test's environment; output in ``tmp/<name>.log``."""
        log = open(self.tmp / f'{name}.log', 'w')    # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(list(argv), stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, env=self.env)
        proc.log_path = log.name
        proc.log_file = log
        self.procs.append(proc)
        return proc

    def cli(self, name: str, *args: str) -> subprocess.Popen:
        """Start ``formation-control ARGS`` (``python -m formation_control``)."""
        return self.start(name, [sys.executable, '-m', 'formation_control', *args])

    def start_nodes(self, config: Path, *, leader: bool = True, wait_for_recorder: bool = False,
                    mode: str = 'lockstep', duration: float | None = None,
                    overrides: dict[str, dict[str, Any]] | None = None,
                    exact: bool = False) -> dict[str, Any]:
        """Start the run's nodes the way ``formation-control run`` does; return them by name.

        Uses the orchestrator's own parameters and process list; ``leader=False`` leaves
        the leader out (something else stands in for it), ``wait_for_recorder`` makes the
        plant wait for a node named ``recorder`` subscribed to every topic of the run;
        ``overrides``: node (``/plant``, ``/robot_1/follower``) -> parameters to set;
        ``exact``: the generous wall timeouts of a run that must equal the engine
        (``test_dds_system.EXACT_TIMEOUTS``).
        """
        from formation_control.tools.run import orchestrator, supervisor
        from formation_control.tools.run.options import RunOptions, prepare

        timeouts = ({'neighbour_timeout': 30.0, 'follower_timeout': 60.0,
                     'stall_timeout': 100.0} if exact else {})
        scn, params = prepare(RunOptions(config=config, mode=mode, duration=duration,
                                         domain_id=self.domain_id, **timeouts))
        params['/plant']['ros__parameters']['wait_for_recorder'] = wait_for_recorder
        # a stand-in leader (a replay) has no reliable /clock subscription of its own
        params['/plant']['ros__parameters']['wait_for_leader_match'] = leader
        for name, values in (overrides or {}).items():
            params[name]['ros__parameters'].update(values)
        log_dir = self.tmp / f'nodes_{self.domain_id}'
        log_dir.mkdir(parents=True, exist_ok=True)
        params_file = log_dir / 'params.yaml'
        params_file.write_text(yaml.safe_dump(params, sort_keys=False))
        procs = orchestrator.node_processes(scn, params_file, log_dir, False, False)
        if not leader:
            procs = [p for p in procs if p.name != 'leader']
        env = orchestrator.run_environment(self.domain_id, False, self.tmp / 'ros_log')
        self.orchestrated.extend(procs)
        supervisor.start(procs, env)
        return {p.name: p for p in procs}

    def stop_nodes(self, names: Sequence[str] | None = None) -> None:
        """Stop started nodes (all, or those named) the orchestrator's way."""
        from formation_control.tools.run import supervisor

        chosen = [p for p in self.orchestrated if names is None or p.name in names]
        supervisor.stop(chosen)

    def reap_all(self) -> None:
        """Stop the orchestrated nodes, then every other process, and close their logs."""
        with contextlib.suppress(Exception):
            self.stop_nodes()
        for proc in self.procs:
            reap(proc)
            proc.log_file.close()


def log_of(proc: subprocess.Popen) -> str:
    """Everything a process started by :class:`Processes` printed so far."""
    return Path(proc.log_path).read_text(errors='replace')


def wait_exit(proc: subprocess.Popen, timeout_s: float) -> int:
    """Wait for a process to exit; fail the test (with its output) on a timeout."""
    import pytest

    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f'process {proc.args} still runs after {timeout_s} s:\n{log_of(proc)}')


def node_fqn(info: Any) -> str:
    """Fully qualified node name of a topic endpoint info."""
    return f'{info.node_namespace.rstrip("/")}/{info.node_name}'


@contextlib.contextmanager
def graph_probe(domain_id: int, name: str = 'test_probe') -> Iterator[Any]:
    """Yield an rclpy node of its own context on ``domain_id``; shut it down after."""
    import rclpy
    from rclpy.context import Context

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node(name, context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def wait_for_endpoints(domain_id: int, wanted: Sequence[tuple[str, str, str]],
                       timeout_s: float, alive: Sequence[subprocess.Popen] = ()) -> None:
    """Wait until the graph has every ``(kind, topic, node)`` endpoint, or fail the test.

    ``kind`` is ``'publisher'`` or ``'subscription'``, ``node`` a fully qualified name.
    Fails early when a process of ``alive`` exits meanwhile.
    """
    import pytest

    with graph_probe(domain_id) as node:
        deadline = time.monotonic() + timeout_s
        while True:
            missing = []
            for kind, topic, name in wanted:
                infos = (node.get_publishers_info_by_topic(topic) if kind == 'publisher'
                         else node.get_subscriptions_info_by_topic(topic))
                if name not in {node_fqn(i) for i in infos}:
                    missing.append((kind, topic, name))
            if not missing:
                return
            for proc in alive:
                if proc.poll() is not None:
                    pytest.fail(f'{proc.args} exited ({proc.returncode}) while waiting for '
                                f'{missing}:\n{log_of(proc)}')
            if time.monotonic() > deadline:
                pytest.fail(f'not on the graph after {timeout_s} s: {missing}')
            time.sleep(0.05)       # polling the graph cache: no executor to spin here
