"""What a SIGKILL leaves behind: the orchestrator removes the Fast DDS files of its dead.

A node that ignores SIGINT and SIGTERM is stopped by :func:`supervisor.stop` with SIGKILL;
its shared-memory segment and port files in /dev/shm are removed then, and those a live
participant on the same domain still maps stay.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from dds_support import next_domain_id, ros_env

from formation_control.tools.run import supervisor

pytestmark = pytest.mark.dds

#: A participant that ignores SIGINT and SIGTERM, says when it is up, then waits.
_STUBBORN = """
import signal, sys, time
import rclpy
from std_msgs.msg import String
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
rclpy.init(signal_handler_options=rclpy.SignalHandlerOptions.NO)
node = rclpy.create_node(sys.argv[1])
node.create_publisher(String, '/leftovers', 1)
print('up', flush=True)
time.sleep(120)
"""

READY_TIMEOUT_S = 60.0


def _wait_up(path: Path, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while 'up' not in path.read_text():
        assert proc.poll() is None, f'exited {proc.returncode}: {path.read_text()}'
        assert time.monotonic() < deadline, 'the participant did not come up'
        time.sleep(0.05)        # polling a file the child writes: no event to await


def test_stop_removes_the_shm_files_of_the_process_it_had_to_kill(tmp_path: Path) -> None:
    env = ros_env(tmp_path, next_domain_id())
    procs = [supervisor.NodeProcess(name, [sys.executable, '-c', _STUBBORN, name],
                                    tmp_path / f'{name}.out', tmp_path / f'{name}.err')
             for name in ('stubborn', 'neighbour')]
    try:
        supervisor.start(procs, env)
        for p in procs:
            assert p.process is not None
            _wait_up(p.stdout_path, p.process)
        stubborn, neighbour = procs
        assert stubborn.process is not None and neighbour.process is not None
        mine = supervisor.shm_files(stubborn.process.pid)
        theirs = supervisor.shm_files(neighbour.process.pid)
        own = {n for n in mine - theirs if not n.startswith('sem.')}
        assert own, f'no Fast DDS file of its own mapped by the participant: {mine}'
        supervisor.stop([stubborn], grace_s=1.0)
        assert stubborn.returncode == -9
        # a file of the killed one that the live neighbour maps by now (it opens the port
        # file of every participant it sends to) stays, as it must; every other one goes
        still_used = supervisor.shm_files(neighbour.process.pid)
        left = {n for n in own if (supervisor.SHM_DIR / n).exists()} - still_used
        assert not left, f'left in /dev/shm: {sorted(left)}'
        assert own - still_used, f'every file of the killed one is still in use: {own}'
        assert all((supervisor.SHM_DIR / n).exists() for n in theirs), 'removed a live one'
    finally:
        for p in procs:               # the test's own leftovers go too
            if p.process is not None and p.process.poll() is None:
                names = supervisor.shm_files(p.process.pid)
                p.process.kill()
                p.process.wait()
                supervisor.remove_shm_files(names)
