"""The real ``ros2`` command line (ros2cli) in the tests: found or installed, always bounded.

:func:`find_ros2cli` returns the ``ros2`` of a full ROS 2 install when one is on PATH; else it
installs ros2cli once with the shared script ``shared/ros2cli/install.sh`` (the nearest
ancestor directory of the repository that has one: ``../shared`` next to a clone, as in CI)
into ``out/ros2cli`` (gitignored, kept across sessions; the script is idempotent); else it
returns the reason to skip. A :class:`Cli` runs ``ros2 COMMAND VERB ...`` for one test:

- ``--no-daemon`` (and a ``--spin-time``) on every verb that has it, so no daemon is ever
  started (``run``, ``topic pub``, ``topic hz``, ``pkg``, ``interface`` have no daemon);
  :func:`running_daemons` finds one that was started anyway;
- the test's environment: :func:`dds_support.ros_env` (localhost discovery, its own
  ``ROS_DOMAIN_ID``, logs under the test's tmp dir), ``AMENT_PREFIX_PATH`` with the venv
  (where ``make venv`` lays out the ament index and ``lib/formation_control``), the venv's
  ``bin`` (``formation-control``) and ros2's own ``bin`` on PATH;
- a timeout on every call, and every command in a session of its own, so that it and all it
  started (``ros2 run`` runs the node as its child and forwards no signal to it; a shell with
  job control puts each job in a process group of its own) stop together: SIGINT to each
  process, a grace period awaited on pidfds, then SIGKILL.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import select
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from dds_support import REAP_GRACE_S, ros_env

ROOT = Path(__file__).resolve().parent.parent
#: Where the shared script installs ros2cli (gitignored ``out/``).
INSTALL_DIR = ROOT / 'out' / 'ros2cli'
#: The shared install script, relative to an ancestor directory of the repository.
INSTALL_SCRIPT = Path('shared') / 'ros2cli' / 'install.sh'
#: Wall seconds the install may take (pip fetches argcomplete, packaging, psutil once).
INSTALL_TIMEOUT_S = 600.0
#: Wall seconds one ros2 call may take by default.
CALL_TIMEOUT_S = 60.0
#: Wall seconds a SIGKILLed process gets to be gone.
KILL_WAIT_S = 5.0
#: Default ``--spin-time``: how long a daemon-less ros2 call waits for discovery [s].
SPIN_TIME_S = 2.0
PACKAGE = 'formation_control'
#: The package's node executables (``ros2 run formation_control <name>``).
NODE_EXECUTABLES = ('leader_node', 'follower_node', 'plant_node', 'recorder_node',
                    'markers_node')

#: Verbs that take ``--no-daemon`` and ``--spin-time`` (ros2cli jazzy), by command.
_DAEMON_VERBS: dict[str, set[str]] = {
    'node': {'list', 'info'},
    'topic': {'list', 'info', 'echo', 'find', 'type'},
    'param': {'get', 'set', 'dump', 'describe', 'list', 'load', 'delete'},
    'service': {'list', 'type', 'find'},
    'action': {'list', 'info'},
}


def _install_script() -> Path | None:
    """Return the nearest ``shared/ros2cli/install.sh`` above the repository, if any."""
    for folder in ROOT.parents:
        script = folder / INSTALL_SCRIPT
        if script.is_file():
            return script
    return None


def _installed_for_this_python() -> bool:
    """Whether ``INSTALL_DIR`` holds a finished install whose ``ros2`` runs this venv's Python.

    The script writes ``bin/ros2`` with the installing interpreter as its shebang; an install
    made by another venv (since deleted or moved) would not find rclpy.
    """
    ros2 = INSTALL_DIR / 'bin' / 'ros2'
    if not (INSTALL_DIR / '.installed').is_file() or not ros2.is_file():
        return False
    shebang = ros2.read_text(errors='replace').partition('\n')[0].removeprefix('#!').strip()
    return Path(shebang).parent.resolve() == Path(sys.executable).parent.resolve()


def install_ros2cli(script: Path) -> None:
    """Install ros2cli with ``script`` into ``INSTALL_DIR`` unless it is there already.

    Serialised by a lock file, so concurrent test sessions of this checkout install once.
    Raises RuntimeError with the script's output if it fails.
    """
    INSTALL_DIR.parent.mkdir(parents=True, exist_ok=True)
    with open(INSTALL_DIR.parent / 'ros2cli.lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _installed_for_this_python():
            return
        if INSTALL_DIR.exists():
            shutil.rmtree(INSTALL_DIR)           # unfinished, or made for another Python
        proc = subprocess.run(['bash', str(script), sys.executable, str(INSTALL_DIR)],
                              capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S,
                              stdin=subprocess.DEVNULL)
        if proc.returncode != 0 or not _installed_for_this_python():
            raise RuntimeError(f'{script} {sys.executable} {INSTALL_DIR} failed (exit '
                               f'{proc.returncode}):\n{proc.stdout}{proc.stderr}')


@dataclass
class Ros2:
    """One ``ros2`` executable and what it needs on PYTHONPATH."""

    executable: Path
    pythonpath: Path | None
    origin: str
    #: Every ROS_DOMAIN_ID a :class:`Cli` of it was used on (see :func:`running_daemons`).
    domains: set[int] = field(default_factory=set)

    def cli(self, tmp: Path, domain_id: int) -> Cli:
        """Return a :class:`Cli` on ``domain_id`` with logs under ``tmp``."""
        self.domains.add(domain_id)
        return Cli(self, tmp, domain_id)


def find_ros2cli() -> Ros2 | str:
    """Return the ros2 command line to test with, or the reason why there is none.

    A ``ros2`` on PATH (a full install) first; else the shared install script's ros2cli in
    ``out/ros2cli``, installed now if needed (RuntimeError if that fails).
    """
    on_path = shutil.which('ros2')
    if on_path and not Path(on_path).resolve().is_relative_to(INSTALL_DIR.resolve()):
        return Ros2(Path(on_path), None, f'ros2 on PATH: {on_path}')
    script = _install_script()
    if script is None:
        return ('no real ros2 command line: no `ros2` on PATH (a full ROS 2 install) and no '
                f'{INSTALL_SCRIPT} in any parent directory of {ROOT}')
    install_ros2cli(script)
    return Ros2(INSTALL_DIR / 'bin' / 'ros2', INSTALL_DIR,
                f'ros2cli installed by {script} in {INSTALL_DIR}')


def venv_layout_problem(prefix: Path = Path(sys.prefix)) -> str | None:
    """Describe what ``ros2 run`` would miss under the venv ``prefix``, or None if complete."""
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    missing = [path for path in (marker, *(prefix / 'lib' / PACKAGE / name
                                           for name in NODE_EXECUTABLES))
               if not path.is_file()]
    if not missing:
        return None
    return (f'the ament layout of {prefix} is incomplete (run `make venv`): missing '
            + ', '.join(str(path) for path in missing))


# -- processes ------------------------------------------------------------------------------


def _stat_fields(pid: int) -> list[str] | None:
    """Fields of /proc/PID/stat after the command name (state, ppid, pgrp, session, ...)."""
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    return text[text.rindex(')') + 2:].split()


def session_members(session_id: int) -> list[int]:
    """Pids of the live (not zombie) processes of session ``session_id``."""
    members = []
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            fields = _stat_fields(int(entry.name))
            if fields is not None and int(fields[3]) == session_id and fields[0] != 'Z':
                members.append(int(entry.name))
    return members


def children_of(pid: int) -> list[int]:
    """Pids of the live children of ``pid`` (e.g. the node a ``ros2 run`` started)."""
    return [p for p in session_members(_session_of(pid))
            if (fields := _stat_fields(p)) is not None and int(fields[1]) == pid]


def _session_of(pid: int) -> int:
    fields = _stat_fields(pid)
    return int(fields[3]) if fields is not None else -1


def _signal_all(pids: Sequence[int], sig: int) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)


def _wait_exit(pids: Sequence[int], timeout_s: float) -> None:
    """Wait until every process of ``pids`` has exited (a pidfd becomes readable), or timeout."""
    fds = []
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            fds.append(os.pidfd_open(pid))
    try:
        deadline = time.monotonic() + timeout_s
        while fds and (remaining := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select(fds, [], [], remaining)
            for fd in ready:
                fds.remove(fd)
                os.close(fd)
    finally:
        for fd in fds:
            os.close(fd)


def stop_session(proc: subprocess.Popen, grace_s: float = REAP_GRACE_S) -> int:
    """Stop ``proc`` (a session leader) and everything in its session; return its status.

    SIGINT to every member (a node's clean stop: ``ros2 run`` forwards nothing, and a node
    in a job of its own does not see a SIGINT sent to the shell), at most ``grace_s`` wall
    seconds for them to exit, then SIGKILL to what is left.
    """
    members = session_members(proc.pid)
    if members:
        _signal_all(members, signal.SIGINT)
        _wait_exit(members, grace_s)
        left = session_members(proc.pid)
        _signal_all(left, signal.SIGKILL)
        _wait_exit(left, KILL_WAIT_S)        # a SIGKILL is delivered asynchronously
    return proc.wait()


@dataclass(frozen=True, repr=False)
class Result:
    """What one finished command printed and returned."""

    argv: list[str]
    returncode: int
    stdout: str
    stderr: str
    elapsed_s: float = 0.0
    timed_out: bool = False       # stopped at its timeout (see Cli.run_argv)

    @property
    def output(self) -> str:
        """Stdout and stderr together."""
        return self.stdout + self.stderr

    def __repr__(self) -> str:
        """Show the command, its status and its output (pytest prints it on a failure)."""
        return (f'$ {shlex.join(self.argv)}\n(exit {self.returncode} after '
                f'{self.elapsed_s:.1f} s)\n--- stdout:\n{self.stdout}--- stderr:\n{self.stderr}')


class Cli:
    """``ros2`` (and other commands) on one domain, for one test; reaps what it started."""

    def __init__(self, ros2: Ros2, tmp: Path, domain_id: int) -> None:
        """Prepare the environment; nothing runs yet."""
        self.ros2, self.tmp, self.domain_id = ros2, tmp, domain_id
        tmp.mkdir(parents=True, exist_ok=True)
        env = ros_env(tmp, domain_id)
        prefix = sys.prefix
        ament = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
        env['AMENT_PREFIX_PATH'] = os.pathsep.join([prefix, *(p for p in ament if p != prefix)])
        paths = [str(ros2.executable.parent), str(Path(sys.executable).parent),
                 env.get('PATH', os.defpath)]
        env['PATH'] = os.pathsep.join(paths)
        if ros2.pythonpath is not None:
            env['PYTHONPATH'] = os.pathsep.join(
                p for p in (str(ros2.pythonpath), env.get('PYTHONPATH')) if p)
        self.env = env
        self.started: list[subprocess.Popen] = []

    def __enter__(self) -> Cli:
        """Return self."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop every process started, also after a failure."""
        self.stop_all()

    # -- commands --------------------------------------------------------------------------
    def command(self, *args: str, spin_s: float = SPIN_TIME_S) -> list[str]:
        """Return the argv of ``ros2 ARGS``, with ``--no-daemon --spin-time`` where they exist."""
        argv = [str(self.ros2.executable), *args]
        if len(args) >= 2 and args[1] in _DAEMON_VERBS.get(args[0], ()):
            argv += ['--no-daemon', '--spin-time', str(spin_s)]
        return argv

    def run(self, *args: str, timeout_s: float = CALL_TIMEOUT_S, spin_s: float = SPIN_TIME_S,
            cwd: Path | None = None, fail_on_timeout: bool = True) -> Result:
        """Run ``ros2 ARGS`` to its end (bounded: on a timeout it is stopped, the test fails)."""
        return self.run_argv(self.command(*args, spin_s=spin_s), timeout_s=timeout_s, cwd=cwd,
                             fail_on_timeout=fail_on_timeout)

    def run_argv(self, argv: Sequence[str], timeout_s: float = CALL_TIMEOUT_S,
                 cwd: Path | None = None, fail_on_timeout: bool = True) -> Result:
        """Run any command in this environment to its end (bounded).

        On the timeout the command is stopped and the test fails, or (``fail_on_timeout``
        False) its result comes back with ``timed_out`` set.
        """
        import pytest

        started = time.monotonic()
        proc = subprocess.Popen(list(argv), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=self.env, cwd=cwd,
                                start_new_session=True)
        try:
            stdout, stderr = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            stop_session(proc)
            stdout, stderr = proc.communicate()
            stopped = Result(list(argv), proc.returncode, stdout, stderr,
                             time.monotonic() - started, timed_out=True)
            if not fail_on_timeout:
                return stopped
            pytest.fail(f'still running after {timeout_s} s, stopped:\n{stopped!r}')
        return Result(list(argv), proc.returncode, stdout, stderr, time.monotonic() - started)

    def run_many(self, commands: Sequence[Sequence[str]], timeout_s: float = CALL_TIMEOUT_S,
                 spin_s: float = SPIN_TIME_S, parallel: int = 6) -> list[Result]:
        """Run ``ros2`` commands (argument lists), ``parallel`` at a time; results in order."""
        with ThreadPoolExecutor(max_workers=parallel) as pool:
            return list(pool.map(
                lambda args: self.run(*args, timeout_s=timeout_s, spin_s=spin_s), commands))

    def run_until(self, args: Sequence[str], done: Callable[[Result], bool],
                  timeout_s: float = CALL_TIMEOUT_S, spin_s: float = SPIN_TIME_S) -> Result:
        """Run ``ros2 ARGS`` again until ``done(result)`` (discovery still incomplete) or timeout.

        Return the last result; the caller asserts on it.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            result = self.run(*args, spin_s=spin_s,
                              timeout_s=max(deadline - time.monotonic(), 5.0))
            if done(result) or time.monotonic() > deadline:
                return result

    # -- background processes --------------------------------------------------------------
    def start(self, name: str, *args: str, cwd: Path | None = None) -> subprocess.Popen:
        """Start ``ros2 ARGS`` in the background; output in ``tmp/<name>.log``."""
        return self.start_argv(name, self.command(*args), cwd=cwd)

    def start_argv(self, name: str, argv: Sequence[str], cwd: Path | None = None
                   ) -> subprocess.Popen:
        """Start any command in the background, in a session of its own."""
        log = open(self.tmp / f'{name}.log', 'w')    # noqa: SIM115 (closed in stop)
        proc = subprocess.Popen(list(argv), stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, env=self.env, cwd=cwd,
                                start_new_session=True)
        proc.log_path = log.name
        proc.log_file = log
        proc.name = name
        self.started.append(proc)
        return proc

    def stop(self, proc: subprocess.Popen) -> int:
        """Stop a started process and all it started; return its exit status."""
        status = stop_session(proc)
        proc.log_file.close()
        return status

    def stop_all(self) -> None:
        """Stop every started process (in reverse start order)."""
        for proc in reversed(self.started):
            self.stop(proc)


def log_of(proc: subprocess.Popen) -> str:
    """Everything a process started by :meth:`Cli.start` printed so far."""
    return Path(proc.log_path).read_text(errors='replace')


# -- daemons --------------------------------------------------------------------------------


def running_daemons(domains: set[int]) -> dict[int, int]:
    """Return ``{pid: domain}`` of ros2 daemons running on any of ``domains``."""
    found = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if b'ros2-daemon' in argv and b'--ros-domain-id' in argv:
            index = argv.index(b'--ros-domain-id') + 1
            with contextlib.suppress(IndexError, ValueError):
                if int(argv[index]) in domains:
                    found[int(entry.name)] = int(argv[index])
    return found


def stop_daemons(ros2: Ros2, tmp: Path) -> dict[int, int]:
    """Stop (``ros2 daemon stop``) every daemon on a domain ``ros2`` was used on; return them."""
    daemons = running_daemons(ros2.domains)
    for domain_id in sorted(set(daemons.values())):
        Cli(ros2, tmp, domain_id).run('daemon', 'stop', timeout_s=30.0)
    return daemons
