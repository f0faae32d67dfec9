"""A bad scenario, end to end: ``formation-control run`` refuses it and starts nothing.

For a sample of mutations of config/paper.yaml (missing keys, wrong types, NaN, negative
gains, a disconnected graph, self-loops, asymmetric adjacency, duplicate ids, unknown
keys, no follower linked, and a few random negative gains) and of the run's own options
(a bad fault file, a bad ``--leader-silence``, ``--param`` for a node that does not
exist), ``formation-control run --config mutated.yaml`` must exit 2 with exactly one line
on stderr that names the key, write nothing (no log directory, no bag) and spawn no
process: every process it could start would inherit a marker in its environment, and
none carrying it may be alive afterwards.

The core refusal of every mutation is test_config_mutations.py's (property test); this is
the command line's part. The commands run concurrently (they are independent).
"""

from __future__ import annotations

import copy
import os
import random
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from test_dds_system import PAPER, next_domain_id, ros_env

BASE = yaml.safe_load(PAPER.read_text())
CLI = Path(sys.executable).parent / 'formation-control'


def _set(path: str, value: object) -> Callable[[dict], None]:
    def mutate(data: dict) -> None:
        node = data
        parts = path.split('.')
        for part in parts[:-1]:
            node = node[int(part)] if part.isdigit() else node[part]
        last = parts[-1]
        node[int(last) if last.isdigit() else last] = value
    return mutate


def _delete(path: str) -> Callable[[dict], None]:
    def mutate(data: dict) -> None:
        node = data
        parts = path.split('.')
        for part in parts[:-1]:
            node = node[int(part)] if part.isdigit() else node[part]
        del node[parts[-1]]
    return mutate


def _unlink_all(data: dict) -> None:
    for f in data['followers']:
        f['leader_link'] = 0.0


def _random_negative_gains(count: int, seed: int) -> list[tuple[str, Callable, str]]:
    rng = random.Random(seed)
    leaves = [(f'gains.{section}.{name}') for section, group in BASE['gains'].items()
              for name in group]
    return [(f'negative {leaf}', _set(leaf, -rng.uniform(0.1, 10.0)), leaf)
            for leaf in rng.sample(leaves, count)]


MUTATIONS: list[tuple[str, Callable[[dict], None], str]] = [
    ('missing key', _delete('gains.kinematic.k2'), 'gains.kinematic.k2'),
    ('missing section', _delete('robot'), 'robot'),
    ('wrong type', _set('robot.m1', 'heavy'), 'robot.m1'),
    ('wrong type in a list', _set('followers.1.offset', [5.0, 'four']), 'followers[1].offset[1]'),
    ('NaN', _set('gains.observer.c2', float('nan')), 'gains.observer.c2'),
    ('infinite duration', _set('scenario.duration', float('inf')), 'scenario.duration'),
    ('negative gain', _set('gains.dynamic.k5', -1.0), 'gains.dynamic.k5'),
    ('disconnected graph', _set('graph.adjacency', [[0, 1, 0], [1, 0, 0], [0, 0, 0]]),
     'graph.adjacency'),
    ('self-loop', _set('graph.adjacency.1.1', 1), 'graph.adjacency[1][1]'),
    ('asymmetric adjacency', _set('graph.adjacency.0.2', 0), 'graph.adjacency[0][2]'),
    ('duplicate ids', _set('followers.2.id', 2), 'followers[2].id'),
    ('unknown key', _set('gains.kinematic.k9', 1.0), 'gains.kinematic.k9'),
    ('unknown section', _set('extras', {}), 'extras'),
    ('no follower linked', _unlink_all, 'followers[].leader_link'),
    *_random_negative_gains(3, seed=5),
]

#: Bad run options on the good scenario: (what, options, key, file content or None).
OPTIONS: list[tuple[str, list[str], str, dict | None]] = [
    ('fault drop > 1', ['--faults', '{file}'], 'faults.default.drop',
     {'default': {'drop': 1.5}}),
    ('fault link not an edge', ['--faults', '{file}'], 'faults.links.1>9',
     {'links': {'1>9': {'drop': 0.5}}}),
    ('leader silence backwards', ['--leader-silence', '4:2'], '--leader-silence', None),
    ('param of no node', ['--param', 'follower_9:crash_at_step=3'], '--param', None),
]


def _processes_with(marker: str) -> list[int]:
    """Pids of live processes whose environment holds ``marker``."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if marker.encode() in (entry / 'environ').read_bytes():
                found.append(int(entry.name))
        except OSError:
            continue
    return found


@pytest.mark.slow
def test_bad_configurations_are_refused_before_anything_starts(tmp_path: Path) -> None:
    cases = []
    for n, (what, mutate, key) in enumerate(MUTATIONS):
        data = copy.deepcopy(BASE)
        mutate(data)
        config = tmp_path / f'mutated_{n}.yaml'
        config.write_text(yaml.safe_dump(data))
        cases.append((what, config, [], key))
    for n, (what, options, key, content) in enumerate(OPTIONS):
        file = tmp_path / f'faults_{n}.yaml'
        if content is not None:
            file.write_text(yaml.safe_dump(content))
        cases.append((what, PAPER, [o.replace('{file}', str(file)) for o in options], key))

    marker = f'FC_CONFIG_TEST_MARKER=bad-config-{os.getpid()}'
    env = {**ros_env(tmp_path, next_domain_id()), marker.split('=')[0]: marker.split('=')[1]}
    running = []
    for n, (what, config, options, key) in enumerate(cases):
        out = tmp_path / f'case_{n}'
        argv = [str(CLI), 'run', '--config', str(config), '--record', str(out / 'rec'),
                '--log-dir', str(out / 'logs'), '--duration', '1', *options]
        running.append((what, key, out, subprocess.Popen(
            argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    try:
        for what, key, out, proc in running:
            stdout, stderr = proc.communicate(timeout=120)
            lines = [line for line in stderr.splitlines() if line.strip()]
            assert proc.returncode == 2, (what, stdout, stderr)
            assert len(lines) == 1, (what, stderr)
            assert lines[0].startswith('formation-control run: bad configuration: '), lines
            assert f' {key}: ' in lines[0] or f' {key} ' in lines[0], (what, key, lines[0])
            assert stdout == '', (what, stdout)
            assert not out.exists(), (what, sorted(out.rglob('*')))
    finally:
        for _, _, _, proc in running:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
    assert _processes_with(marker) == []


def test_the_marker_check_sees_a_started_process() -> None:
    """The no-process check above would see a node if one had been spawned."""
    marker = f'FC_CONFIG_TEST_MARKER=probe-{os.getpid()}'
    child = subprocess.Popen([sys.executable, '-c', 'import sys; sys.stdin.read()'],
                             stdin=subprocess.PIPE, env={**os.environ, 'FC_CONFIG_TEST_MARKER':
                                                         marker.split('=')[1]})
    try:
        # Popen returns once the child's exec has begun; the kernel sets up its new
        # environment a moment later (empty /proc/PID/environ until then): wait for it
        deadline = time.monotonic() + 30.0
        while child.pid not in _processes_with(marker) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert child.pid in _processes_with(marker)
    finally:
        child.communicate(b'')
    assert _processes_with(marker) == []
