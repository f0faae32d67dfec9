"""Two fleets on one ROS domain (issue 12): ``run --namespace NS`` keeps each in its own.

Each fleet's nodes, topics and /clock live under its namespace; a fleet's bag names its
topics as a lone run's (and the engine's) do. Two lockstep runs of the paper scenario on
one domain at the same time must each equal the engine, as a lone run does: no cross-talk.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from test_dds_system import (
    EXACT_TIMEOUTS,
    PAPER,
    RUN_TIMEOUT_S,
    TOLERANCE,
    next_domain_id,
    orchestrator,
    output,
    truth_difference,
)

from formation_control import bag
from formation_control.core import engine
from formation_control.core.params import load_scenario
from formation_control.tools.run.options import RunOptions, node_parameters
from formation_control.tools.run.orchestrator import node_processes

pytestmark = pytest.mark.dds


def test_a_namespaced_run_puts_every_node_and_the_clock_under_it(tmp_path: Path) -> None:
    scn = load_scenario(PAPER)
    options = RunOptions(config=PAPER, namespace='fleet_a/')      # normalised to /fleet_a
    assert options.namespace == '/fleet_a'
    params = node_parameters(options, scn)
    assert set(params) == {'/fleet_a/plant', '/fleet_a/leader',
                           *(f'/fleet_a/robot_{i}/follower' for i in scn.robot_ids)}
    procs = node_processes(scn, tmp_path / 'params.yaml', tmp_path, False, True,
                           namespace=options.namespace)
    for proc in procs:
        argv = ' '.join(proc.argv)
        assert '-r /clock:=/fleet_a/clock' in argv, argv
        ns = (f'/fleet_a/robot_{proc.name.split("_")[1]}' if proc.name.startswith('follower_')
              else '/fleet_a')
        assert f'-r __ns:={ns}' in argv, argv


@pytest.mark.parametrize('namespace', ['fleet 1', '/9lives', 'a//__b'])
def test_a_bad_namespace_is_refused(namespace: str) -> None:
    from formation_control.core.config import ConfigError

    with pytest.raises(ConfigError, match='--namespace'):
        RunOptions(config=PAPER, namespace=namespace)


def other_fleet(path: Path) -> Path:
    """Write the paper scenario with other initial poses and offsets (fleet b)."""
    data = yaml.safe_load(PAPER.read_text())
    for n, follower in enumerate(data['followers']):
        follower['initial_pose'] = [-2.0 - n, 1.0 + 2.0 * n, 0.3 * n]
        follower['offset'] = [1.5 * (n + 1), -1.0 * n]
    data['scenario']['name'] = 'fleet_b'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.slow
def test_two_fleets_on_one_domain_each_equal_the_engine(tmp_path: Path) -> None:
    # different scenarios: a message of one fleet heard by the other would show
    duration = 2.0
    configs = {'a': PAPER, 'b': other_fleet(tmp_path / 'fleet_b.yaml')}
    refs = {name: engine.run(load_scenario(path), duration=duration)
            for name, path in configs.items()}
    assert truth_difference(refs['a'], refs['b']) > 1.0
    domain_id = next_domain_id()
    with orchestrator(tmp_path, configs['a'], '--duration', str(duration), '--record',
                      str(tmp_path / 'a'), '--no-figures', '--namespace', '/fleet_a',
                      *EXACT_TIMEOUTS, domain_id=domain_id, name='a') as a, \
            orchestrator(tmp_path, configs['b'], '--duration', str(duration), '--record',
                         str(tmp_path / 'b'), '--no-figures', '--namespace', '/fleet_b',
                         *EXACT_TIMEOUTS, domain_id=domain_id, name='b') as b:
        a.wait(timeout=RUN_TIMEOUT_S)
        b.wait(timeout=RUN_TIMEOUT_S)
        assert a.returncode == 0, output(a)
        assert b.returncode == 0, output(b)
    for name, ref in refs.items():
        run = bag.read_run(tmp_path / name / 'bag')
        assert truth_difference(run, ref) < TOLERANCE, name
        for field in ('effort', 'cmd', 'info_age'):
            got, want = getattr(run, field), getattr(ref, field)
            assert abs(got - want).max() < TOLERANCE, (name, field)
