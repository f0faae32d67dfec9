"""Signals to the orchestrator at random moments, and a node that crashes by itself.

Ctrl-C (SIGINT) or SIGTERM reaches the orchestrator in one of four phases of a recorded
run, chosen in turn, at a random moment within it (seeded): ``startup`` (processes being
started), ``discovery`` (all started, the plant waiting on the graph), ``running`` (the
plant stepping) and ``shutdown`` (the plant done, the others being stopped and the bag
analysed). The phase is reached by waiting on the orchestrator's files (processes.json,
the plant's log and summary); the random delay after it is the stimulus, not a
synchronisation. Every time: the orchestrator exits (130, or 0 if the run was already
over), no process it started is left (by pid, and by a marker in the environment every
descendant inherits), and a bag, whenever one was started, is readable.

A follower that raises (the test hook ``crash_at_step``) is reported at once with the tail
of its stderr; the run goes on without it and ends with exit status 1.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from test_dds_system import PAPER, RUN_TIMEOUT_S, next_domain_id, output
from test_faults_dds import last_finite, process_pids, run_orchestrator, wait_for

from formation_control import bag
from formation_control.ros.names import SCENARIO_TOPIC, SUMMARY_PREFIX

pytestmark = pytest.mark.dds

TRIALS = 12
PHASES = ('startup', 'discovery', 'running', 'shutdown')
MARKER_VAR = 'FC_SIGNAL_TEST_MARKER'


def _marked(marker: str) -> list[int]:
    """Pids of live processes whose environment holds ``MARKER_VAR=marker``."""
    needle = f'{MARKER_VAR}={marker}\0'.encode()
    found = []
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                if needle in (entry / 'environ').read_bytes():
                    found.append(int(entry.name))
            except OSError:
                continue
    return found


def _alive(pid: int, marker: str) -> bool:
    return pid in _marked(marker)


def _text(path: Path) -> str:
    try:
        return path.read_text(errors='replace')
    except OSError:
        return ''


def _check_bag(path: Path, where: str) -> None:
    """Check that a bag that was started is closed and readable (perhaps still empty)."""
    from rosbags.rosbag2 import Reader

    with Reader(path) as reader:        # metadata written: it was closed
        topics = [conn.topic for conn, _, _ in reader.messages()]
        assert len(topics) == reader.message_count, where
    if SCENARIO_TOPIC in topics:        # enough for the run's arrays
        run = bag.read_run(path)
        assert run.steps == 0 or np.isfinite(run.truth[0]).all(), where


def _reach(phase: str, logs: Path, proc: subprocess.Popen) -> None:
    """Wait until the run is in ``phase`` (by the orchestrator's and the plant's files)."""
    if phase == 'discovery':
        wait_for(lambda: len(process_pids(logs)) == 6, 'all started', proc)
    elif phase == 'running':
        wait_for(lambda: 'graph complete' in _text(logs / 'plant.err'), 'running', proc)
    elif phase == 'shutdown':
        wait_for(lambda: SUMMARY_PREFIX in _text(logs / 'plant.out'), 'plant done', proc)


@pytest.mark.slow
def test_sigint_or_sigterm_at_random_moments_leaves_nothing_behind(tmp_path: Path) -> None:
    rng = random.Random(2026)
    outcomes: Counter[str] = Counter()
    for trial in range(TRIALS):
        phase = PHASES[trial % len(PHASES)]
        sig = rng.choice([signal.SIGINT, signal.SIGTERM])
        marker = f'{os.getpid()}-{trial}'
        record = tmp_path / f'trial_{trial}'
        logs = record / 'logs'
        with run_orchestrator(tmp_path, PAPER, '--duration', '3', '--record', str(record),
                              '--no-figures', domain_id=next_domain_id(),
                              env={MARKER_VAR: marker}, name=f'trial{trial}'
                              ) as proc:
            _reach(phase, logs, proc)
            time.sleep(rng.uniform(0.0, 0.4 if phase != 'startup' else 1.5))
            proc.send_signal(sig)
            proc.wait(timeout=RUN_TIMEOUT_S)
            log = output(proc)
        pids = process_pids(logs)
        where = f'trial {trial} ({phase}, {sig.name}): {log}'
        if pids:       # it got as far as starting processes: a clean stop, or the end
            assert proc.returncode in (130, 0), where
            outcomes[f'{phase}:{"interrupted" if proc.returncode else "finished"}'] += 1
        else:          # the signal came before any process (perhaps before its handler)
            outcomes[f'{phase}:before-start'] += 1
        assert not [p for p in pids.values() if _alive(p, marker)], where
        assert _marked(marker) == [], where
        if (record / 'bag').exists():
            _check_bag(record / 'bag', where)
            outcomes['bag readable'] += 1
    # most trials hit what they aimed at
    interrupted = sum(n for k, n in outcomes.items() if k.endswith(':interrupted'))
    assert interrupted >= TRIALS // 2, outcomes
    print(f'signal trials: {dict(outcomes)}')


@pytest.mark.slow
def test_a_crashing_follower_is_reported_and_fails_the_run(tmp_path: Path) -> None:
    record = tmp_path / 'rec'
    with run_orchestrator(tmp_path, PAPER, '--duration', '4', '--record', str(record),
                          '--no-figures', '--param', 'follower_2:crash_at_step=150',
                          domain_id=next_domain_id()) as proc:
        proc.wait(timeout=RUN_TIMEOUT_S)
        log = output(proc)
    assert proc.returncode == 1, log
    assert 'follower_2 (pid ' in log and 'exit status 1; the run goes on without it' in log
    early = log.index('exited early')
    assert '--- stderr of follower_2' in log[early:]
    assert 'RuntimeError: follower 2: crash_at_step=150' in log[early:log.index('steps, 4.000 s')]
    assert 'followers no longer waited for: [2]' in log
    assert 'run failed: follower_2 did not end cleanly' in log
    run = bag.read_run(record / 'bag')
    # its last effort is that of step 149; the others went on to the end
    assert last_finite(run.effort[:, run.robot_ids.index(2), 0]) == 149
    assert last_finite(run.effort[:, run.robot_ids.index(1), 0]) == 400
