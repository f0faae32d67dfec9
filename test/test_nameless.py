"""A process that hears no node names ends itself before step 0 and is started again.

rmw names an endpoint from its participant's ``ros_discovery_info``; a process whose reader
of those hears nothing (README "Failures at run time") waits on a graph that never gets its
names. ``FormationNode.watch_names`` ends such a node (EXIT_NAMELESS) after
``NAMELESS_TIMEOUT_S``; the supervisor starts it again. No DDS here: a stand-in node with
its own clock, and stand-in processes (the orchestrator's whole restart over DDS is in
test_faults_dds.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

from formation_control.ros.names import EXIT_NAMELESS, NAMELESS_NOTE
from formation_control.ros.node import NAMELESS_TIMEOUT_S, FormationNode
from formation_control.tools.run import supervisor

NAMELESS = "publisher of node '/leader' on /leader/state" + NAMELESS_NOTE
ABSENT = "publisher of node '/robot_1/follower' on /robot_1/cmd_vel"


class _Logger:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, message: str) -> None:
        self.errors.append(message)


class _StandInNode:
    """What ``watch_names`` reads and writes."""

    def __init__(self) -> None:
        self.exit_code: int | None = None
        self._nameless_since: float | None = None
        self.logger = _Logger()

    def get_logger(self) -> _Logger:
        return self.logger

    def watch(self, missing: list[str], now: float) -> None:
        FormationNode.watch_names(self, missing, now)  # type: ignore[arg-type]


def test_a_graph_nameless_for_the_timeout_ends_the_node_with_one_error() -> None:
    node = _StandInNode()
    for now in (100.0, 100.0 + NAMELESS_TIMEOUT_S / 2, 100.0 + NAMELESS_TIMEOUT_S - 0.01):
        node.watch([ABSENT, NAMELESS], now)
        assert node.exit_code is None
    node.watch([NAMELESS], 100.0 + NAMELESS_TIMEOUT_S)
    assert node.exit_code == EXIT_NAMELESS
    assert len(node.logger.errors) == 1
    assert "publisher of node '/leader' on /leader/state" in node.logger.errors[0]
    assert 'robot_1' not in node.logger.errors[0]         # only what lacks a name
    node.watch([NAMELESS], 200.0)
    assert len(node.logger.errors) == 1                   # said once


def test_names_that_come_restart_the_watch() -> None:
    node = _StandInNode()
    node.watch([NAMELESS], 0.0)
    node.watch([ABSENT], NAMELESS_TIMEOUT_S - 1.0)        # the name came: the node is absent
    node.watch([NAMELESS], NAMELESS_TIMEOUT_S - 0.5)
    node.watch([NAMELESS], NAMELESS_TIMEOUT_S + 1.0)
    assert node.exit_code is None
    node.watch([NAMELESS], 2 * NAMELESS_TIMEOUT_S)
    assert node.exit_code == EXIT_NAMELESS


def test_absent_nodes_alone_never_end_the_node() -> None:
    # a node that has not started yet is the plant's graph_timeout's business, not this
    node = _StandInNode()
    for now in range(0, 1000, 5):
        node.watch([ABSENT], float(now))
        node.watch([], float(now) + 1.0)
    assert node.exit_code is None and not node.logger.errors


#: A stand-in process: counts its starts in a file; exits EXIT_NAMELESS the first ``n`` times.
_NAMELESS_N_TIMES = """
import sys
from pathlib import Path
count, n = Path(sys.argv[1]), int(sys.argv[2])
starts = int(count.read_text()) + 1 if count.exists() else 1
count.write_text(str(starts))
print(f'start {starts}')
sys.exit({exit} if starts <= n else 0)
""".replace('{exit}', str(EXIT_NAMELESS))


def _watch_stand_in(tmp_path: Path, nameless_starts: int) -> supervisor.NodeProcess:
    count = tmp_path / 'starts'
    plant = supervisor.NodeProcess(
        'plant', [sys.executable, '-c', _NAMELESS_N_TIMES, str(count), str(nameless_starts)],
        tmp_path / 'plant.out', tmp_path / 'plant.err')
    listing = tmp_path / 'processes.json'
    env = {'PATH': '/usr/bin:/bin'}
    supervisor.start([plant], env, listing)
    try:
        refused = supervisor.watch(plant, [plant], supervisor.Interrupt(), 0.0,
                                   lambda p: supervisor.restart(p, [plant], env, listing))
        assert refused is None
    finally:
        supervisor.stop([plant])
    assert str(plant.pid) in listing.read_text()          # the listing has the last start
    return plant


def test_the_supervisor_starts_a_nameless_process_again(tmp_path: Path) -> None:
    plant = _watch_stand_in(tmp_path, supervisor.MAX_NAMELESS_RESTARTS)
    assert plant.returncode == 0
    assert plant.restarts == supervisor.MAX_NAMELESS_RESTARTS
    starts = supervisor.MAX_NAMELESS_RESTARTS + 1
    # the output of every start is kept
    assert plant.stdout_path.read_text().split() == [
        w for i in range(1, starts + 1) for w in ('start', str(i))]


def test_restarts_are_bounded(tmp_path: Path) -> None:
    plant = _watch_stand_in(tmp_path, 1000)
    assert plant.returncode == EXIT_NAMELESS
    assert plant.restarts == supervisor.MAX_NAMELESS_RESTARTS
    assert (tmp_path / 'starts').read_text() == str(supervisor.MAX_NAMELESS_RESTARTS + 1)
