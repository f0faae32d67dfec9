"""Node processes of a run: start them, watch them, stop them cleanly, report how they ended.

Each process runs in its own process group (Ctrl-C at the terminal reaches the
orchestrator only) and gets SIGTERM if the orchestrator dies (no orphaned nodes). A stop
is SIGINT, a bounded wait, SIGTERM, a bounded wait, SIGKILL. A process that exits while
the run goes on is reported at once (name, pid, status, when, the tail of its stderr); one
that ended itself before step 0 because it heard no node names (EXIT_NAMELESS) is started
again, at most MAX_NAMELESS_RESTARTS times.
Every line goes to the terminal prefixed ``formation-control run:``.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from formation_control.ros.names import EXIT_CONFIG, EXIT_NAMELESS
from formation_control.ros.shm_ports import SHM_DIR

#: Wall seconds a node gets to exit after SIGINT, then after SIGTERM.
STOP_GRACE_S = 10.0
TERM_GRACE_S = 3.0
#: Lines of stderr shown for a process that failed.
STDERR_TAIL_LINES = 25
#: How often the processes are looked at while the run goes [s].
WATCH_PERIOD_S = 0.2
#: How often one process that heard no node names (EXIT_NAMELESS) is started again.
MAX_NAMELESS_RESTARTS = 2

_PR_SET_PDEATHSIG = 1
#: The prefix of Fast DDS's files in SHM_DIR.
SHM_PREFIX = 'fastrtps_'


def log(message: str, stream: TextIO | None = None) -> None:
    """Print one line of the run's report."""
    print(f'formation-control run: {message}', file=stream or sys.stdout, flush=True)


@dataclasses.dataclass
class NodeProcess:
    """One started process, its command and where its output goes."""

    name: str
    argv: list[str]
    stdout_path: Path
    stderr_path: Path
    process: subprocess.Popen | None = None
    stopped_by_us: bool = False
    started_at: float | None = None
    restarts: int = 0

    @property
    def returncode(self) -> int | None:
        """Exit status (negative: killed by that signal), None while running."""
        return None if self.process is None else self.process.poll()

    @property
    def pid(self) -> int | str:
        """Its pid, ``-`` before it was started."""
        return self.process.pid if self.process is not None else '-'

    def signal(self, sig: int) -> None:
        """Send ``sig`` if the process still runs."""
        if self.process is not None and self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.process.send_signal(sig)

    def stderr_tail(self, lines: int = STDERR_TAIL_LINES) -> str:
        """Return the last ``lines`` lines of the process's stderr."""
        try:
            text = self.stderr_path.read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])


def _die_with_parent() -> None:
    """In the child: get SIGTERM if the orchestrator dies (no orphaned nodes)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def start(procs: Sequence[NodeProcess], env: dict[str, str], listing: Path | None = None
          ) -> None:
    """Start the processes, each in its own process group (Ctrl-C reaches us only).

    ``listing``: a JSON file rewritten after each start with every started process's
    name, pid and command (so that whoever watches the run can tell which pid is which).
    """
    for p in procs:
        _spawn(p, env, 'wb')
        _write_listing(procs, listing)


def restart(p: NodeProcess, procs: Sequence[NodeProcess], env: dict[str, str],
            listing: Path | None = None) -> None:
    """Start ``p`` (exited) again, its output appended to that of its earlier starts."""
    p.restarts += 1
    _spawn(p, env, 'ab')
    _write_listing(procs, listing)


def _spawn(p: NodeProcess, env: dict[str, str], mode: str) -> None:
    with open(p.stdout_path, mode) as out, open(p.stderr_path, mode) as err:
        p.process = subprocess.Popen(p.argv, stdin=subprocess.DEVNULL, stdout=out,
                                     stderr=err, env=env, process_group=0,
                                     preexec_fn=_die_with_parent)
    p.started_at = time.monotonic()


def _write_listing(procs: Sequence[NodeProcess], listing: Path | None) -> None:
    if listing is not None:
        entries = [{'name': q.name, 'pid': q.pid, 'argv': q.argv}
                   for q in procs if q.process is not None]
        tmp = listing.with_suffix('.tmp')
        tmp.write_text(json.dumps(entries, indent=1) + '\n')
        tmp.replace(listing)


def stop(procs: Sequence[NodeProcess], grace_s: float = STOP_GRACE_S) -> None:
    """Stop processes: SIGINT, wait up to ``grace_s``, SIGTERM, wait, SIGKILL, reap."""
    running = [p for p in procs if p.process is not None and p.returncode is None]
    for p in running:
        p.stopped_by_us = True
        p.signal(signal.SIGINT)
    leftovers: set[str] = set()
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, TERM_GRACE_S)):
        deadline = time.monotonic() + wait_s
        for p in running:
            if p.process is not None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        running = [p for p in running if p.returncode is None]
        for p in running:
            if sig == signal.SIGKILL and p.process is not None:
                leftovers |= shm_files(p.process.pid)     # while it still maps them
            p.signal(sig)
    for p in running:
        if p.process is not None:
            p.process.wait()
    if leftovers:
        removed = remove_shm_files(leftovers)
        log(f'removed {len(removed)} Fast DDS shared-memory files of the killed processes '
            f'from {SHM_DIR}', sys.stderr)


def shm_files(pid: int) -> set[str]:
    """Names of the Fast DDS files in /dev/shm that process ``pid`` maps or holds open."""
    paths: set[str] = set()
    with contextlib.suppress(OSError):
        with open(f'/proc/{pid}/maps', encoding='ascii', errors='replace') as maps:
            paths.update(line.rsplit(None, 1)[-1] for line in maps if SHM_PREFIX in line)
    with contextlib.suppress(OSError):
        for fd in os.listdir(f'/proc/{pid}/fd'):
            with contextlib.suppress(OSError):
                paths.add(os.readlink(f'/proc/{pid}/fd/{fd}'))
    return {Path(x).name for x in paths
            if x.startswith((f'{SHM_DIR}/{SHM_PREFIX}', f'{SHM_DIR}/sem.{SHM_PREFIX}'))}


def remove_shm_files(names: set[str]) -> list[str]:
    """Remove those of ``names`` (and their ``_el`` lock and ``sem.*_mutex``) no live process uses.

    A port file a live participant still maps (another run, another user's node) stays.
    """
    candidates = set(names)
    for name in names:
        base = name.removesuffix('_el')
        candidates |= {base, f'{base}_el', f'sem.{base}_mutex'}
    busy: set[str] = set()
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            busy |= shm_files(int(entry))
    removed = []
    uid = os.getuid()
    for name in sorted(candidates - busy):
        path = SHM_DIR / name
        with contextlib.suppress(OSError):
            if path.is_file() and path.stat().st_uid == uid:
                path.unlink()
                removed.append(name)
    return removed


class Interrupt:
    """SIGINT/SIGTERM to the orchestrator: remember it, let the run loop stop cleanly."""

    def __init__(self) -> None:
        """Create an interrupt not yet installed."""
        self.signal_name: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signal_name = signal.Signals(signum).name

    @contextlib.contextmanager
    def installed(self) -> Iterator[Interrupt]:
        """Install the handlers for the ``with`` block; restore the previous ones after."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        try:
            yield self
        finally:
            for sig, handler in self._previous.items():
                signal.signal(sig, handler)


def watch(main: NodeProcess, procs: Sequence[NodeProcess], interrupt: Interrupt,
          started: float, restart: Callable[[NodeProcess], None] | None = None
          ) -> NodeProcess | None:
    """Wait until ``main`` exits, a signal comes, or a process refuses its configuration.

    A process that exits meanwhile is reported at once and the run goes on without it
    (the plant and its neighbours stop waiting for it); one that refused its configuration
    ends the wait (the plant would wait for it in vain) and is returned. One that heard no
    node names (EXIT_NAMELESS, before step 0) is given to ``restart``, at most
    MAX_NAMELESS_RESTARTS times (then it is one that exited).
    """
    exited: list[NodeProcess] = []
    while interrupt.signal_name is None:
        if main.process is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                main.process.wait(timeout=WATCH_PERIOD_S)
        for p in procs:
            if (restart is not None and p.returncode == EXIT_NAMELESS
                    and p.restarts < MAX_NAMELESS_RESTARTS and interrupt.signal_name is None):
                old_pid = p.pid
                restart(p)
                log(f'{p.name} (pid {old_pid}) heard no node names on the ROS graph (exit '
                    f'status {EXIT_NAMELESS}, before step 0): started again as pid {p.pid} '
                    f'({p.restarts} of {MAX_NAMELESS_RESTARTS})', sys.stderr)
        if main.returncode is not None:
            return None
        refused = None
        for p in procs:
            if p.returncode is not None and p not in exited:
                exited.append(p)
                report_early_exit(p, time.monotonic() - started)
                if p.returncode == EXIT_CONFIG:
                    refused = p
        if refused is not None:
            return refused
    return None


def status_text(returncode: int | None) -> str:
    """How a process ended, in words."""
    if returncode == 0:
        return 'ok'
    if returncode is None:
        return 'running'
    if returncode < 0:
        return f'killed by {signal.Signals(-returncode).name}'
    return f'exit status {returncode}'


def report_early_exit(p: NodeProcess, since_start_s: float) -> None:
    """Report a process that exited while the run goes on: who, pid, how, when, stderr."""
    log(f'{p.name} (pid {p.pid}) exited early, {since_start_s:.2f} s after the run started '
        f'({time.strftime("%H:%M:%S")}): {status_text(p.returncode)}; the run goes on '
        'without it', sys.stderr)
    tail = p.stderr_tail()
    if p.returncode != 0 and tail:
        log(f'--- stderr of {p.name} ({p.stderr_path}), last lines:', sys.stderr)
        print(tail, file=sys.stderr, flush=True)


def report(procs: Sequence[NodeProcess]) -> list[NodeProcess]:
    """Print every process's exit status; return those that failed (with stderr tails)."""
    failures = []
    for p in procs:
        rc = p.returncode
        status = status_text(rc)
        if rc != 0 and _interrupted_while_starting(p):
            status = 'stopped while it was still starting'
        elif rc != 0 and _hung_in_teardown(p):
            status = ('ok (its teardown hung in rclpy destroy_node, after it had closed; '
                      'its wind-down watchdog ended it)')
        elif rc != 0:
            failures.append(p)
        log(f'  {p.name:<12} pid {p.pid:<8} {status}')
    for p in failures:
        log(f'--- stderr of {p.name} ({p.stderr_path}), last lines:', sys.stderr)
        print(p.stderr_tail(), file=sys.stderr, flush=True)
    return failures


def _hung_in_teardown(p: NodeProcess) -> bool:
    """Whether ``p`` was ended by its watchdog (ros/runtime) inside rclpy's destroy_node.

    It had closed by then (its summary out, its publishers flushed): a rare native hang
    in Fast DDS entity deletion at exit (about 1 run in 80 here) costs nothing of the run.
    """
    if p.returncode != 1:
        return False
    lines = p.stderr_tail(40).splitlines()
    for n, line in enumerate(lines):
        if line.startswith('Timeout ('):
            # faulthandler's dump follows: "Thread 0x... (most recent call first):", frames
            return any('rclpy' in frame and frame.endswith('in destroy_node')
                       for frame in lines[n + 1:])
    return False


def _interrupted_while_starting(p: NodeProcess) -> bool:
    """Whether our SIGINT reached ``p`` before its handler was installed (Python start-up)."""
    if not p.stopped_by_us or p.returncode not in (1, -signal.SIGINT):
        return False
    lines = p.stderr_tail(3).splitlines()
    return bool(lines) and lines[-1].strip() == 'KeyboardInterrupt'
