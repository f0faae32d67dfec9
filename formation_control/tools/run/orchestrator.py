"""``formation-control run``: the scenario as ROS 2 nodes over DDS, one process per node.

No launch files: every node is its own OS process (``python -m
formation_control.nodes.<node>``), or with ``--single-process`` all nodes share one
process and one executor (:func:`run_single_process`). The options are checked first
(:mod:`.options`; nothing starts on a bad one). Every process gets ``ROS_DOMAIN_ID``,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (unless ``--network``) and ``ROS_LOG_DIR``; the
node parameters go in one generated ``--params-file``. The plant waits on the ROS graph by
itself, so nothing here sleeps: the orchestrator waits for the plant to exit, then stops
the others (:mod:`.supervisor`; followers and leader first, so that their last messages
reach the recorder, then the recorder). Ctrl-C or SIGTERM to the orchestrator stops the
run the same way, so a bag being written is closed and readable.

After a recorded run the metrics are computed from the bag (``DIR/bag``) and printed like
``simulate`` does; ``DIR/metrics.json`` and ``DIR/figures/`` are written. A process that
exits while the run goes on is reported at once; the run goes on without it and ends with
exit status 1; one that heard no node names before step 0 is started again
(:mod:`.supervisor`). ``LOG_DIR/processes.json`` lists every process's name, pid and
command as soon as they are started (again).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import yaml

from formation_control.core.config import ConfigError, load_yaml_file
from formation_control.core.params import Scenario
from formation_control.ros import discovery_server, domain, security
from formation_control.ros.names import (
    CLOCK_TOPIC,
    EXECUTOR_ENV,
    EXIT_CONFIG,
    EXIT_DOMAIN_BUSY,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_STALLED,
    FOLLOWER_SUMMARY_PREFIX,
    NODE_MODULE,
    SUMMARY_PREFIX,
    follower_namespace,
    robot_id_of_follower,
)
from formation_control.ros.share import FASTDDS_PROFILE, config_file
from formation_control.tools.run import supervisor
from formation_control.tools.run.options import RunOptions, add_arguments, prepare
from formation_control.tools.run.supervisor import NodeProcess, log

WORKER_MODULE = 'formation_control.tools.run.orchestrator'
#: Process name of the single process of ``--single-process``.
SYSTEM_PROCESS = 'system'


def allowed_nodes(options: RunOptions, parameters: dict) -> list[str]:
    """Foreign nodes that may live on the run's domain: --allow-node, the plant's guests."""
    plant = parameters.get(f'{options.namespace}/plant', {}).get('ros__parameters', {})
    guests = plant.get('wait_for_clock_subscribers') or []
    return [*options.allow_nodes, *(n for n in guests if isinstance(n, str) and n)]


def run_environment(domain_id: int, network: bool, ros_log_dir: Path,
                    executor: str = 'events') -> dict[str, str]:
    """Environment of every node process."""
    env = dict(os.environ)
    env[EXECUTOR_ENV] = executor
    env['ROS_DOMAIN_ID'] = str(domain_id)
    # only this host unless asked; SUBNET is Jazzy's own default
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET' if network else 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(ros_log_dir)
    env['PYTHONUNBUFFERED'] = '1'
    profile = config_file(FASTDDS_PROFILE)
    if not network and profile is not None and 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    return env


def node_processes(scn: Scenario, params_file: Path, log_dir: Path, single_process: bool,
                   record: bool, prefix: str | None = None, namespace: str = ''
                   ) -> list[NodeProcess]:
    """Return the processes of a run in start order (the recorder first, the plant last).

    ``prefix``: a command put before each node's (``{name}``: the process name).
    ``namespace``: the fleet's (``/NS``; ``''`` the root): every node in it, /clock too.
    """
    python = sys.executable
    ros_args = ['--ros-args', '--params-file', str(params_file), *fleet_remaps(namespace)]

    def proc(name: str, argv: list[str]) -> NodeProcess:
        if prefix:
            argv = [*shlex.split(prefix.replace('{name}', name)), *argv]
        return NodeProcess(name, argv, log_dir / f'{name}.out', log_dir / f'{name}.err')

    def node(name: str, executable: str, *extra: str) -> NodeProcess:
        return proc(name, [python, '-m', NODE_MODULE.format(executable), *ros_args, *extra])

    if single_process:
        return [proc(SYSTEM_PROCESS, [python, '-m', WORKER_MODULE, '--single-process-worker',
                                      str(params_file), namespace])]
    ns = ('-r', f'__ns:={namespace}') if namespace else ()
    procs = [node('recorder', 'recorder_node', *ns)] if record else []
    procs += [node(f'follower_{i}', 'follower_node', '-r',
                   f'__ns:={namespace}{follower_namespace(i)}') for i in scn.robot_ids]
    procs += [node('leader', 'leader_node', *ns), node('plant', 'plant_node', *ns)]
    return procs


def fleet_remaps(namespace: str) -> list[str]:
    """ROS arguments that put a fleet's /clock under its namespace (none at the root)."""
    return ['-r', f'{CLOCK_TOPIC}:={namespace}{CLOCK_TOPIC}'] if namespace else []


def parse_summary(text: str, prefix: str = SUMMARY_PREFIX) -> dict | None:
    """Return the last summary found in ``text`` (a plant's stdout), or None."""
    found = None
    for line in text.splitlines():
        if line.startswith(prefix):
            try:
                found = json.loads(line[len(prefix):])
            except json.JSONDecodeError:
                continue
    return found if isinstance(found, dict) else None


def left_out_lines(procs: Sequence[NodeProcess]) -> list[str]:
    """One line per follower that left a source out of some steps (from its summary)."""
    lines = []
    for p in procs:
        if not p.name.startswith('follower_'):
            continue
        try:
            text = p.stdout_path.read_text(errors='replace')
        except OSError:
            continue
        found = parse_summary(text, FOLLOWER_SUMMARY_PREFIX)
        left_out = found.get('left_out') if found else None
        if isinstance(left_out, dict) and left_out:
            gone = found.get('gone') or []
            lines.append(f'{p.name} left out of the consensus (steps): '
                         + ', '.join(f'{topic} {n}' for topic, n in sorted(left_out.items()))
                         + (f'; gone from the graph: {gone}' if gone else ''))
    return lines


def summary_line(summary: dict) -> str:
    """Return the plant's summary in one line."""
    line = (f"{summary['mode']}: {summary['steps']} steps, {summary['sim_s']:.3f} s sim in "
            f"{summary['wall_s']:.3f} s wall, real-time factor "
            f"{summary['real_time_factor']:.3g}")
    if summary['mode'] == 'realtime':
        line += f", deadline misses per follower {summary['deadline_misses']}"
    if summary.get('not_waited_for'):
        line += f", followers no longer waited for: {summary['not_waited_for']}"
    return line


def _log_dir(options: RunOptions) -> Path:
    if options.log_dir is not None:
        return Path(options.log_dir).resolve()
    if options.record is not None:
        return options.record.resolve() / 'logs'
    base = os.environ.get('ROS_LOG_DIR') or tempfile.gettempdir()
    stamp = time.strftime('%Y%m%d-%H%M%S')
    return Path(base).resolve() / f'formation_control_run_{stamp}_{os.getpid()}'


def run_command(args: argparse.Namespace) -> int:
    """``run`` from a parsed command line: the options checked, then :func:`run`."""
    try:
        options = RunOptions.from_args(args)
    except ConfigError as exc:
        log(f'bad configuration: {exc}', sys.stderr)
        return EXIT_CONFIG
    return run(options)


def run(options: RunOptions) -> int:
    """Run a scenario over DDS as ``options`` say; return the exit status.

    The domain is claimed first (:mod:`formation_control.ros.domain`): a given
    ``--domain-id`` on which other ROS nodes live, or that another run of ours holds, is
    refused with one line (EXIT_DOMAIN_BUSY); without one a free domain is picked.
    """
    try:
        scn, parameters = prepare(options)
    except ConfigError as exc:
        log(f'bad configuration: {exc}', sys.stderr)
        return EXIT_CONFIG
    if options.secure is not None:
        problem = (security.keystore_problem(options.secure)
                   or security.support_problem(security.fastdds_libraries()))
        if problem is not None:
            log(f'--secure refused: {problem}', sys.stderr)
            return EXIT_CONFIG
    log_dir = _log_dir(options)
    allowed = allowed_nodes(options, parameters)
    # the plant looks again before step 0: a node may take seconds to be discovered
    parameters[f'{options.namespace}/plant']['ros__parameters']['allowed_nodes'] = \
        allowed or ['']
    try:
        claim = domain.claim(options.domain_id,
                             run_environment(0, options.network, log_dir / 'ros'), allowed,
                             namespace=options.namespace)
    except domain.DomainBusyError as exc:
        log(f'refused: {exc}', sys.stderr)
        return EXIT_DOMAIN_BUSY
    try:
        with discovery_server.serving(options.discovery_server, options.network,
                                      log_dir) as discovery_env:
            return _run(options, scn, parameters, log_dir, claim.domain_id, discovery_env)
    except discovery_server.DiscoveryServerError as exc:
        log(f'--discovery-server: {exc}', sys.stderr)
        return EXIT_FAILED
    finally:
        claim.release()


def _run(options: RunOptions, scn: Scenario, parameters: dict, log_dir: Path,
         domain_id: int, discovery_env: dict[str, str]) -> int:
    """Run on a claimed domain (``discovery_env``: the discovery server's, if any)."""
    bag_path = options.bag_path
    if bag_path is not None and bag_path.exists():
        # like `simulate`: a bag of an earlier run is replaced, anything else is kept
        if not (bag_path / 'metadata.yaml').is_file():
            log(f'bad configuration: --record: {bag_path} exists and is not a bag; '
                'not overwriting it', sys.stderr)
            return EXIT_CONFIG
        shutil.rmtree(bag_path)
        log(f'replacing the bag of an earlier run in {bag_path}')
    log_dir.mkdir(parents=True, exist_ok=True)

    params_file = log_dir / 'params.yaml'
    params_file.write_text(yaml.safe_dump(parameters, sort_keys=False))
    env = run_environment(domain_id, options.network, log_dir / 'ros', options.executor)
    if options.secure is not None:
        env.update(security.security_environment(options.secure))
    env.update(discovery_env)
    procs = node_processes(scn, params_file, log_dir, options.single_process,
                           bag_path is not None, options.node_prefix, options.namespace)
    plant = procs[-1]
    others = [p for p in procs if p is not plant and p.name != 'recorder']
    recorders = [p for p in procs if p.name == 'recorder']

    interrupt = supervisor.Interrupt()
    started = time.monotonic()
    with interrupt.installed():
        log(f'{options.mode} run of {len(scn.robot_ids)} followers, {scn.steps} steps, '
            f'{len(procs)} process(es), ROS_DOMAIN_ID={domain_id}, logs in {log_dir}'
            + (f', discovery server {discovery_env["ROS_DISCOVERY_SERVER"]}'
               if discovery_env else ''))
        refused = None
        try:
            supervisor.start(procs, env, log_dir / 'processes.json')
            refused = supervisor.watch(plant, procs, interrupt, started, lambda p: (
                supervisor.restart(p, procs, env, log_dir / 'processes.json')))
        finally:
            # order matters: the plant stops stepping, the followers and the leader flush
            # their last messages to the recorder, the recorder drains and closes the bag
            supervisor.stop([plant])
            supervisor.stop(others)
            supervisor.stop(recorders)
        # still under the handlers: a signal from here on ends the run the same way
        wall_s = time.monotonic() - started
        summary = parse_summary(plant.stdout_path.read_text(errors='replace'))
        failures = supervisor.report(procs)
        if refused is not None:
            log(f'{refused.name} refused its configuration; run stopped', sys.stderr)
        if plant.returncode == EXIT_DOMAIN_BUSY:
            log('refused: ' + plant.stderr_tail(1).split(']: ', 1)[-1].strip(), sys.stderr)
            return EXIT_DOMAIN_BUSY
        failure = summary.get('failure') if summary is not None else None
        if failure is not None and interrupt.signal_name is None:
            log(f'run failed at step {summary.get("last_step")} of {summary["steps"]}: '
                f'{failure}' + (f'; bag (closed) in {bag_path}' if bag_path is not None
                                else ''), sys.stderr)
            return EXIT_STALLED
        for line in left_out_lines(procs):
            log(line)
        if summary is not None and interrupt.signal_name is None:
            log(summary_line(summary))
        if bag_path is not None and summary is not None and interrupt.signal_name is None:
            try:
                _analyse(options, bag_path, summary, domain_id, scn)
            except Exception as exc:  # noqa: BLE001 (a run that lost a node may lack data)
                if not failures:
                    raise
                log(f'no metrics from the bag of this run: {exc}', sys.stderr)
        if interrupt.signal_name is not None:
            log(f'stopped by {interrupt.signal_name} after {wall_s:.1f} s'
                + (f'; bag (closed) in {bag_path}' if bag_path is not None else ''))
            return EXIT_INTERRUPTED
    if failures:
        names = ', '.join(p.name for p in failures)
        log(f'run failed: {names} did not end cleanly', sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _analyse(options: RunOptions, bag_path: Path, summary: dict, domain_id: int,
             scn: Scenario) -> None:
    """Print the metrics of the recorded run; write metrics.json and the figures.

    The metrics use the scenario the run started with, whatever /formation/scenario
    messages the bag holds (a foreign publisher may have sent others).
    """
    from formation_control import analysis, bag

    assert options.record is not None
    record_dir = options.record.resolve()
    run_arrays = bag.read_run(bag_path)
    started_with = yaml.safe_load(bag.scenario_to_yaml(scn.to_dict()))   # as published
    if run_arrays.scenario != started_with:
        log('the bag holds a /formation/scenario that is not the run\'s (a foreign '
            'publisher?); the metrics use the run\'s', sys.stderr)
        run_arrays.scenario = started_with
    run_arrays.wall_s = float(summary['wall_s'])
    metrics = analysis.metrics(run_arrays)
    print(analysis.summary_text(metrics), end='', flush=True)
    metrics['dds_run'] = {'mode': options.mode, 'domain_id': domain_id,
                          'single_process': bool(options.single_process),
                          'storage': options.storage, 'plant': summary}
    (record_dir / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    if options.figures:
        analysis.figures(run_arrays, record_dir / 'figures')
    log(f'bag {bag_path}, metrics {record_dir / "metrics.json"}'
        + (f', figures {record_dir / "figures"}' if options.figures else ''))


# -- single process -----------------------------------------------------------------------


def run_single_process(params_file: Path, namespace: str = '') -> int:
    """Run every node of ``params_file`` in this process on one executor; exit status.

    The nodes are those the params file has sections for (``/plant``, ``/leader``,
    ``/robot_<id>/follower``, ``/recorder``, each under ``namespace``); each reads its own.
    """
    from formation_control.nodes.follower_node import FollowerNode
    from formation_control.nodes.leader_node import LeaderNode
    from formation_control.nodes.plant_node import PlantNode
    from formation_control.nodes.recorder_node import RecorderNode
    from formation_control.ros import runtime
    from formation_control.ros.node import FormationNode

    sections = load_yaml_file(params_file)

    def build(nodes: list[FormationNode]) -> None:
        fleet = namespace or '/'
        if f'{namespace}/recorder' in sections:
            nodes.append(RecorderNode(namespace=fleet))
        for name in sections:
            robot_id = robot_id_of_follower(name.removeprefix(namespace))
            if robot_id is not None and name.startswith(namespace):
                nodes.append(FollowerNode(namespace=namespace + follower_namespace(robot_id)))
        nodes.append(LeaderNode(namespace=fleet))
        nodes.append(PlantNode(namespace=fleet))         # the last: its end ends the run

    return runtime.run_nodes(build, ['--ros-args', '--params-file', str(params_file),
                                     *fleet_remaps(namespace)], 'formation_control')


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m formation_control.tools.run.orchestrator`` (the options of ``run``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['--single-process-worker']:
        return run_single_process(Path(argv[1]), argv[2] if len(argv) > 2 else '')
    parser = argparse.ArgumentParser(prog=f'python -m {WORKER_MODULE}',
                                     description='run the scenario as ROS 2 nodes over DDS')
    add_arguments(parser)
    return run_command(parser.parse_args(argv))


if __name__ == '__main__':
    raise SystemExit(main())
