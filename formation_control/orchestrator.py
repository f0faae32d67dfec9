"""``formation-control run``: start the nodes as processes, watch them, stop them cleanly.

No launch files: every node is its own OS process (``python -m
formation_control.nodes.<node>``), or with ``--single-process`` all nodes share one
process and one executor. The configuration is validated first (nothing starts on a bad
one). Every process gets ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
(unless ``--network``) and ``ROS_LOG_DIR``; the node parameters go in one generated
``--params-file``. The plant waits on the ROS graph by itself, so nothing here sleeps:
the orchestrator waits for the plant to exit, then stops the others (followers and
leader first, so that their last messages reach the recorder, then the recorder):
SIGINT, a bounded wait, SIGTERM, SIGKILL. Ctrl-C or SIGTERM to the orchestrator stops
the run the same way, so a bag being written is closed and readable.

After a recorded run the metrics are computed from the bag (``DIR/bag``) and printed like
``simulate`` does; ``DIR/metrics.json`` and ``DIR/figures/`` are written.

A process that exits while the run goes on is reported at once (name, pid, status, when,
the tail of its stderr); the run goes on without it (the plant and its neighbours stop
waiting for it) and ends with exit status 1. ``LOG_DIR/processes.json`` lists every
process's name, pid and command as soon as they are started.

Fault injection (README "Faults and diagnostics"): ``--faults FILE`` (network faults on the
followers' inputs, :mod:`formation_control.faults`), ``--leader-silence START:END``,
``--param NODE:NAME=VALUE`` (any node parameter, e.g. the test hook ``crash_at_step``).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import yaml

from formation_control.core.params import ConfigError, Scenario, load_scenario

#: Exit status of a run refused because of its configuration (nothing started).
EXIT_CONFIG = 2
#: Exit status of a run stopped by Ctrl-C / SIGTERM.
EXIT_INTERRUPTED = 130

#: Wall seconds a node gets to exit after SIGINT, then after SIGTERM.
STOP_GRACE_S = 10.0
TERM_GRACE_S = 3.0
#: Lines of stderr shown for a process that failed.
STDERR_TAIL_LINES = 25

_NODE_MODULE = 'formation_control.nodes.{}'
_PR_SET_PDEATHSIG = 1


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

    @property
    def returncode(self) -> int | None:
        """Exit status (negative: killed by that signal), None while running."""
        return None if self.process is None else self.process.poll()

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


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``formation-control run`` to ``parser``."""
    parser.add_argument('--config', type=Path, default=None,
                        help='scenario YAML file (default: the paper scenario, '
                        'config/paper.yaml)')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                        help='lockstep: deterministic, equals the in-process engine; '
                        'realtime: paced by the wall clock (default: %(default)s)')
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated seconds to run (default: the scenario\'s duration)')
    parser.add_argument('--record', type=Path, default=None, metavar='DIR',
                        help='record every topic to DIR/bag, then write DIR/metrics.json '
                        'and DIR/figures/')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='bag storage (default: %(default)s)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID of the run (default: one derived from the pid)')
    parser.add_argument('--single-process', action='store_true',
                        help='run all nodes in one process on one executor (for large N)')
    parser.add_argument('--network', action='store_true',
                        help='let DDS discovery leave this host (default: localhost only)')
    parser.add_argument('--graph-timeout', type=float, default=60.0,
                        help='wall seconds the plant waits for every node before step 0 '
                        '(default: %(default)s)')
    parser.add_argument('--executor', choices=('events', 'single_threaded'), default='events',
                        help='rclpy executor of every process (default: %(default)s)')
    parser.add_argument('--no-figures', action='store_true',
                        help='with --record: skip the figures (metrics only)')
    parser.add_argument('--log-dir', type=Path, default=None,
                        help='where process output and ROS logs go (default: DIR/logs with '
                        '--record, else a new directory under $ROS_LOG_DIR or /tmp)')
    faults = parser.add_argument_group('faults and robustness')
    faults.add_argument('--faults', type=Path, default=None, metavar='FILE',
                        help='network faults applied to what each follower receives: per '
                        'link drop, delay, noise, partitions (YAML; see README "Faults and '
                        'diagnostics")')
    faults.add_argument('--estimate-qos', choices=('reliable', 'best_effort'),
                        default='reliable',
                        help='QoS reliability of the /robot_i/leader_estimate topics '
                        '(default: %(default)s)')
    faults.add_argument('--leader-silence', default=None, metavar='START:END',
                        help='fault injection: the leader publishes nothing from START to '
                        'END (sim seconds)')
    faults.add_argument('--neighbour-timeout', type=float, default=None, metavar='S',
                        help='lockstep: wall seconds after which a follower stops waiting '
                        'for a silent neighbour or leader (default: the node\'s, 1.0)')
    faults.add_argument('--follower-timeout', type=float, default=None, metavar='S',
                        help='lockstep: wall seconds after which the plant stops waiting '
                        'for a silent follower (default: the node\'s, 2.0)')
    faults.add_argument('--param', action='append', default=[], metavar='NODE:NAME=VALUE',
                        help='set a node parameter (NODE: plant, leader, recorder, '
                        'follower_<id> or a node name such as /robot_2/follower; VALUE in '
                        'YAML); repeatable')
    faults.add_argument('--node-prefix', default=None, metavar='CMD',
                        help='command prefix of every node process, {name} replaced by the '
                        'process name (e.g. "taskset -c 1", "ip netns exec ns_{name}")')


# -- set-up -------------------------------------------------------------------------------


def default_domain_id() -> int:
    """Return a domain id in 1..101 derived from the pid (concurrent runs rarely collide)."""
    return 1 + os.getpid() % 101


def default_config() -> Path:
    """Return the paper scenario: from the source tree or the installed share directory."""
    source = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'
    if source.is_file():
        return source
    return Path(sys.prefix) / 'share' / 'formation_control' / 'config' / 'paper.yaml'


def load_run_scenario(args: argparse.Namespace) -> Scenario:
    """Load and validate the scenario with the run's duration (ConfigError if bad)."""
    if args.config is None:
        args.config = default_config()
    scn = load_scenario(args.config)
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError('--duration', f'must be positive, got {args.duration}')
        scn = scn.replace(scenario=dataclasses.replace(scn.scenario, duration=args.duration))
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ConfigError('--domain-id', f'must be in 0..232, got {args.domain_id}')
    if args.graph_timeout <= 0:
        raise ConfigError('--graph-timeout', f'must be positive, got {args.graph_timeout}')
    for name in ('neighbour_timeout', 'follower_timeout'):
        value = getattr(args, name, None)
        if value is not None and not value > 0:
            raise ConfigError(f'--{name.replace("_", "-")}', f'must be positive, got {value}')
    if getattr(args, 'faults', None) is not None:
        from formation_control.faults import load_faults
        load_faults(args.faults, scn)
    leader_silence(args)
    extra_parameters(args, scn)
    return scn


def leader_silence(args: argparse.Namespace) -> tuple[float, float] | None:
    """Parse ``--leader-silence START:END`` (sim seconds); ConfigError if malformed."""
    text = getattr(args, 'leader_silence', None)
    if text is None:
        return None
    try:
        start, end = (float(x) for x in str(text).split(':'))
    except ValueError:
        raise ConfigError('--leader-silence', f'expected START:END in sim seconds, got '
                          f'{text!r}') from None
    if not (0 <= start < end) or end == float('inf'):
        raise ConfigError('--leader-silence', f'expected 0 <= START < END, got {text!r}')
    return start, end


def _node_key(name: str, scn: Scenario) -> str:
    """Fully qualified node name of a ``--param`` target (process or node name)."""
    aliases = {'plant': '/plant', 'leader': '/leader', 'recorder': '/recorder'}
    aliases.update({f'follower_{i}': f'/robot_{i}/follower' for i in scn.robot_ids})
    known = set(aliases.values())
    key = aliases.get(name, name if name.startswith('/') else '/' + name)
    if key not in known:
        raise ConfigError('--param', f'no node {name!r} in this run; nodes are '
                          f'{sorted(aliases)} or {sorted(known)}')
    return key


def extra_parameters(args: argparse.Namespace, scn: Scenario) -> dict[str, dict[str, Any]]:
    """Parse every ``--param NODE:NAME=VALUE``: node name -> {parameter: value}."""
    out: dict[str, dict[str, Any]] = {}
    for text in getattr(args, 'param', None) or []:
        node, sep, rest = str(text).partition(':')
        name, eq, value = rest.partition('=')
        if not sep or not eq or not node or not name:
            raise ConfigError('--param', f'expected NODE:NAME=VALUE, got {text!r}')
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError:
            parsed = value
        out.setdefault(_node_key(node, scn), {})[name] = parsed
    return out


def node_parameters(args: argparse.Namespace, scn: Scenario, bag_path: Path | None
                    ) -> dict[str, dict[str, Any]]:
    """Parameters of every node, by fully qualified node name (a ROS params file)."""
    scenario = str(Path(args.config).resolve())
    common = {'scenario': scenario, 'mode': args.mode}
    duration = scn.scenario.duration
    params: dict[str, dict[str, Any]] = {
        '/plant': {**common, 'duration': float(duration),
                   'wait_for_recorder': bag_path is not None,
                   'graph_timeout': float(args.graph_timeout)},
        '/leader': {**common, 'use_sim_time': True},
    }
    follower: dict[str, Any] = {}
    if getattr(args, 'faults', None) is not None:
        follower['faults'] = str(Path(args.faults).resolve())
    if getattr(args, 'estimate_qos', 'reliable') != 'reliable':
        follower['estimate_reliability'] = args.estimate_qos
    if getattr(args, 'neighbour_timeout', None) is not None:
        follower['neighbour_timeout'] = float(args.neighbour_timeout)
    if getattr(args, 'follower_timeout', None) is not None:
        params['/plant']['follower_timeout'] = float(args.follower_timeout)
    silence = leader_silence(args)
    if silence is not None:
        params['/leader'].update(silent_from=silence[0], silent_until=silence[1])
    for robot_id in scn.robot_ids:
        params[f'/robot_{robot_id}/follower'] = {**common, 'robot_id': robot_id,
                                                 'use_sim_time': True, **follower}
    if bag_path is not None:
        params['/recorder'] = {**common, 'bag': str(bag_path), 'storage': args.storage,
                               'use_sim_time': True}
        if 'estimate_reliability' in follower:
            params['/recorder']['estimate_reliability'] = follower['estimate_reliability']
    for name, values in extra_parameters(args, scn).items():
        if name not in params:
            raise ConfigError('--param', f'node {name} is not started in this run')
        params[name].update(values)
    return {name: {'ros__parameters': values} for name, values in params.items()}


def run_environment(domain_id: int, network: bool, ros_log_dir: Path,
                    executor: str = 'events') -> dict[str, str]:
    """Environment of every node process."""
    env = dict(os.environ)
    env['FORMATION_CONTROL_EXECUTOR'] = executor
    env['ROS_DOMAIN_ID'] = str(domain_id)
    # only this host unless asked; SUBNET is Jazzy's own default
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET' if network else 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(ros_log_dir)
    env['PYTHONUNBUFFERED'] = '1'
    profile = fastdds_profile()
    if not network and profile is not None and 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    return env


def fastdds_profile() -> Path | None:
    """Return config/fastdds_localhost.xml (source tree or installed share/), if any."""
    name = 'fastdds_localhost.xml'
    source = Path(__file__).resolve().parent.parent / 'config' / name
    if source.is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = Path(get_package_share_directory('formation_control')) / 'config' / name
    except Exception:  # no ament index: run without the profile  # noqa: BLE001
        return None
    return installed if installed.is_file() else None


def node_processes(scn: Scenario, params_file: Path, log_dir: Path, single_process: bool,
                   record: bool, prefix: str | None = None) -> list[NodeProcess]:
    """Return the processes of a run in start order (the recorder first, the plant last).

    ``prefix``: a command put before each node's (``{name}``: the process name).
    """
    python = sys.executable
    ros_args = ['--ros-args', '--params-file', str(params_file)]

    def proc(name: str, argv: list[str]) -> NodeProcess:
        if prefix:
            argv = [*shlex.split(prefix.replace('{name}', name)), *argv]
        return NodeProcess(name, argv, log_dir / f'{name}.out', log_dir / f'{name}.err')

    if single_process:
        return [proc('system', [python, '-m', 'formation_control.orchestrator',
                                '--single-process-worker', str(params_file)])]
    procs = []
    if record:
        procs.append(proc('recorder', [python, '-m', _NODE_MODULE.format('recorder_node'),
                                       *ros_args]))
    for robot_id in scn.robot_ids:
        procs.append(proc(f'follower_{robot_id}', [
            python, '-m', _NODE_MODULE.format('follower_node'), *ros_args,
            '-r', f'__ns:=/robot_{robot_id}']))
    procs.append(proc('leader', [python, '-m', _NODE_MODULE.format('leader_node'), *ros_args]))
    procs.append(proc('plant', [python, '-m', _NODE_MODULE.format('plant_node'), *ros_args]))
    return procs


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
        with open(p.stdout_path, 'wb') as out, open(p.stderr_path, 'wb') as err:
            p.process = subprocess.Popen(p.argv, stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=err, env=env, process_group=0,
                                         preexec_fn=_die_with_parent)
        p.started_at = time.monotonic()
        if listing is not None:
            entries = [{'name': q.name, 'pid': q.process.pid, 'argv': q.argv}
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
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, TERM_GRACE_S)):
        deadline = time.monotonic() + wait_s
        for p in running:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        running = [p for p in running if p.returncode is None]
        for p in running:
            p.signal(sig)
    for p in running:
        p.process.wait()


class _Interrupt:
    """SIGINT/SIGTERM to the orchestrator: remember it, let the run loop stop cleanly."""

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signal_name = signal.Signals(signum).name

    @contextlib.contextmanager
    def installed(self) -> Iterator[_Interrupt]:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        try:
            yield self
        finally:
            for sig, handler in self._previous.items():
                signal.signal(sig, handler)


def _log(message: str, stream: TextIO | None = None) -> None:
    print(f'formation-control run: {message}', file=stream or sys.stdout, flush=True)


# -- the run ------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    """Run a scenario over DDS as configured by ``args``; return the exit status."""
    from formation_control.nodes.common import parse_summary  # rclpy only when running

    record_dir = Path(args.record).resolve() if args.record is not None else None
    bag_path = record_dir / 'bag' if record_dir is not None else None
    try:
        scn = load_run_scenario(args)
        parameters = node_parameters(args, scn, bag_path)
    except ConfigError as exc:
        _log(f'bad configuration: {exc}', sys.stderr)
        return EXIT_CONFIG
    if bag_path is not None and bag_path.exists():
        # like `simulate`: a bag of an earlier run is replaced, anything else is kept
        if not (bag_path / 'metadata.yaml').is_file():
            _log(f'bad configuration: --record: {bag_path} exists and is not a bag; '
                 'not overwriting it', sys.stderr)
            return EXIT_CONFIG
        shutil.rmtree(bag_path)
        _log(f'replacing the bag of an earlier run in {bag_path}')
    if args.log_dir is not None:
        log_dir = Path(args.log_dir).resolve()
    elif record_dir is not None:
        log_dir = record_dir / 'logs'
    else:
        base = os.environ.get('ROS_LOG_DIR') or tempfile.gettempdir()
        stamp = time.strftime('%Y%m%d-%H%M%S')
        log_dir = Path(base).resolve() / f'formation_control_run_{stamp}_{os.getpid()}'
    log_dir.mkdir(parents=True, exist_ok=True)
    domain_id = args.domain_id if args.domain_id is not None else default_domain_id()

    params_file = log_dir / 'params.yaml'
    params_file.write_text(yaml.safe_dump(parameters, sort_keys=False))
    env = run_environment(domain_id, args.network, log_dir / 'ros', args.executor)
    procs = node_processes(scn, params_file, log_dir, args.single_process,
                           bag_path is not None, getattr(args, 'node_prefix', None))
    plant = next(p for p in procs if p.name in ('plant', 'system'))
    others = [p for p in procs if p is not plant and p.name != 'recorder']
    recorders = [p for p in procs if p.name == 'recorder']

    interrupt = _Interrupt()
    started = time.monotonic()
    exited_early: list[NodeProcess] = []
    refused: NodeProcess | None = None
    with interrupt.installed():
        _log(f'{args.mode} run of {len(scn.robot_ids)} followers, {scn.steps} steps, '
             f'{len(procs)} process(es), ROS_DOMAIN_ID={domain_id}, logs in {log_dir}')
        try:
            start(procs, env, log_dir / 'processes.json')
            while interrupt.signal_name is None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    plant.process.wait(timeout=0.2)
                if plant.returncode is not None:
                    break
                # a node that dies is reported, and the run goes on without it (the plant
                # and its neighbours stop waiting for it); one that refused its
                # configuration ends the run at once (the plant would wait in vain)
                for p in procs:
                    if p.returncode is not None and p not in exited_early:
                        exited_early.append(p)
                        _report_early_exit(p, time.monotonic() - started)
                        if p.returncode == EXIT_CONFIG:
                            refused = p
                if refused is not None:
                    break
        finally:
            # order matters: the plant stops stepping, the followers and the leader flush
            # their last messages to the recorder, the recorder drains and closes the bag
            stop([plant])
            stop(others)
            stop(recorders)
        # still under the handlers: a signal from here on ends the run the same way
        wall_s = time.monotonic() - started
        summary = parse_summary(plant.stdout_path.read_text(errors='replace'))
        failures = _report(procs)
        if refused is not None:
            _log(f'{refused.name} refused its configuration; run stopped', sys.stderr)
        if summary is not None and interrupt.signal_name is None:
            _log(_summary_line(summary))
        if bag_path is not None and summary is not None and interrupt.signal_name is None:
            try:
                _analyse(record_dir, bag_path, summary, domain_id, args)
            except Exception as exc:  # noqa: BLE001 (a run that lost a node may lack data)
                if not failures:
                    raise
                _log(f'no metrics from the bag of this run: {exc}', sys.stderr)
        if interrupt.signal_name is not None:
            _log(f'stopped by {interrupt.signal_name} after {wall_s:.1f} s'
                 + (f'; bag (closed) in {bag_path}' if bag_path is not None else ''))
            return EXIT_INTERRUPTED
    if failures:
        names = ', '.join(p.name for p in failures)
        _log(f'run failed: {names} did not end cleanly', sys.stderr)
        return 1
    return 0


def _report_early_exit(p: NodeProcess, since_start_s: float) -> None:
    """Report a process that exited while the run goes on: who, pid, how, when, stderr."""
    pid = p.process.pid if p.process is not None else '-'
    _log(f'{p.name} (pid {pid}) exited early, {since_start_s:.2f} s after the run started '
         f'({time.strftime("%H:%M:%S")}): {_status(p.returncode)}; the run goes on without it',
         sys.stderr)
    tail = p.stderr_tail()
    if p.returncode != 0 and tail:
        _log(f'--- stderr of {p.name} ({p.stderr_path}), last lines:', sys.stderr)
        print(tail, file=sys.stderr, flush=True)


def _summary_line(summary: dict) -> str:
    line = (f"{summary['mode']}: {summary['steps']} steps, {summary['sim_s']:.3f} s sim in "
            f"{summary['wall_s']:.3f} s wall, real-time factor "
            f"{summary['real_time_factor']:.3g}")
    if summary['mode'] == 'realtime':
        line += f", deadline misses per follower {summary['deadline_misses']}"
    if summary.get('not_waited_for'):
        line += f", followers no longer waited for: {summary['not_waited_for']}"
    return line


def _status(returncode: int | None) -> str:
    if returncode == 0:
        return 'ok'
    if returncode is None:
        return 'running'
    if returncode < 0:
        return f'killed by {signal.Signals(-returncode).name}'
    return f'exit status {returncode}'


def _report(procs: Sequence[NodeProcess]) -> list[NodeProcess]:
    """Print every process's exit status; return those that failed (with stderr tails)."""
    failures = []
    for p in procs:
        rc = p.returncode
        status = _status(rc)
        if rc != 0 and _interrupted_while_starting(p):
            status = 'stopped while it was still starting'
        elif rc != 0:
            failures.append(p)
        _log(f'  {p.name:<12} pid {p.process.pid if p.process else "-":<8} {status}')
    for p in failures:
        _log(f'--- stderr of {p.name} ({p.stderr_path}), last lines:', sys.stderr)
        print(p.stderr_tail(), file=sys.stderr, flush=True)
    return failures


def _interrupted_while_starting(p: NodeProcess) -> bool:
    """Whether our SIGINT reached ``p`` before its handler was installed (Python start-up)."""
    if not p.stopped_by_us or p.returncode not in (1, -signal.SIGINT):
        return False
    lines = p.stderr_tail(3).splitlines()
    return bool(lines) and lines[-1].strip() == 'KeyboardInterrupt'


def _analyse(record_dir: Path, bag_path: Path, summary: dict | None, domain_id: int,
             args: argparse.Namespace) -> None:
    """Print the metrics of the recorded run; write metrics.json and the figures."""
    from formation_control import analysis, bag

    run_arrays = bag.read_run(bag_path)
    if summary is not None:
        run_arrays.wall_s = float(summary['wall_s'])
    metrics = analysis.metrics(run_arrays)
    print(analysis.summary_text(metrics), end='', flush=True)
    metrics['dds_run'] = {'mode': args.mode, 'domain_id': domain_id,
                          'single_process': bool(args.single_process),
                          'storage': args.storage, 'plant': summary}
    (record_dir / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    if not args.no_figures:
        analysis.figures(run_arrays, record_dir / 'figures')
    _log(f'bag {bag_path}, metrics {record_dir / "metrics.json"}'
         + ('' if args.no_figures else f', figures {record_dir / "figures"}'))


# -- single process -----------------------------------------------------------------------


def run_single_process(params_file: Path) -> int:
    """Run every node of ``params_file`` in this process on one executor; exit status.

    The nodes are those the params file has sections for (``/plant``, ``/leader``,
    ``/robot_<id>/follower``, ``/recorder``); each reads its own section.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.logging import get_logger
    from rclpy.signals import SignalHandlerOptions

    from formation_control.nodes import common
    from formation_control.nodes.follower_node import FollowerNode
    from formation_control.nodes.leader_node import LeaderNode
    from formation_control.nodes.plant_node import PlantNode
    from formation_control.nodes.recorder_node import RecorderNode

    sections = yaml.safe_load(Path(params_file).read_text())
    rclpy.init(args=['--ros-args', '--params-file', str(params_file)],
               signal_handler_options=SignalHandlerOptions.NO)
    stop_request = common.StopRequest().install()
    nodes: list[common.FormationNode] = []
    executor = None
    try:
        executor = common.make_executor()
        if '/recorder' in sections:
            nodes.append(RecorderNode())
        for name in sections:
            if name.endswith('/follower'):
                nodes.append(FollowerNode(namespace=name.removesuffix('/follower')))
        nodes.append(LeaderNode())
        plant = PlantNode()
        nodes.append(plant)
        for node in nodes:
            executor.add_node(node)
        common.spin_until_done(executor, [plant], stop_request)
        # the followers and the leader first, so the recorder gets their last messages
        common.wind_down(executor, nodes)
        return plant.exit_code if plant.exit_code is not None else common.EXIT_OK
    except ConfigError as exc:
        get_logger('formation_control').error(f'bad configuration: {exc}')
        return common.EXIT_CONFIG
    except (KeyboardInterrupt, ExternalShutdownException):
        return common.EXIT_OK
    finally:
        for node in nodes:
            node.close()
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=0)
        rclpy.try_shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m formation_control.orchestrator`` (the same options as ``run``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['--single-process-worker']:
        return run_single_process(Path(argv[1]))
    parser = argparse.ArgumentParser(prog='python -m formation_control.orchestrator',
                                     description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    raise SystemExit(main())
