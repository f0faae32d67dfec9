"""A node's process ends in bounded time after its stop, even if it blocks in C.

:func:`runtime.bound_the_exit` arms a watchdog (faulthandler's C thread) when a node stops;
a process still running when it fires exits with status 1 and every thread's stack on
stderr, also when the main thread is blocked in C holding the GIL (where no second signal
reaches Python), as a DDS teardown can be.
"""

from __future__ import annotations

import inspect
import subprocess
import sys
import time

from formation_control.ros import runtime
from formation_control.tools.run import supervisor

#: Armed for 1 s (a second call keeps the first deadline), then blocked in C with the GIL
#: held (a libc sleep through ctypes.PyDLL, which does not release it).
_BLOCKED = """
import ctypes
from formation_control.ros import runtime
runtime.bound_the_exit(1.0)
runtime.bound_the_exit(600.0)
ctypes.PyDLL(None).sleep(600)
"""


def test_a_process_blocked_in_c_after_its_stop_ends_with_its_stacks() -> None:
    start = time.monotonic()
    done = subprocess.run([sys.executable, '-c', _BLOCKED], capture_output=True, text=True,
                          timeout=120)
    elapsed = time.monotonic() - start
    assert done.returncode == 1, done.stderr
    assert 'Timeout (0:00:01)!' in done.stderr and 'line 6' in done.stderr, done.stderr
    assert elapsed < 120


def test_the_bound_covers_the_wind_down_and_is_below_the_supervisors_grace() -> None:
    defaults = inspect.signature(runtime.wind_down).parameters
    wind_down_s = defaults['flush_timeout'].default + defaults['drain_timeout'].default
    assert wind_down_s < runtime.WIND_DOWN_TIMEOUT_S < supervisor.STOP_GRACE_S


DUMP_IN_DESTROY = '''[INFO] [1] [robot_3.follower]: matched on every edge; cmd_vel advertised
Timeout (0:00:09)!
Thread 0x00007fc105bfd4c0 (most recent call first):
  File "/venv/lib/python3.11/site-packages/rclpy/node.py", line 1965 in destroy_node
  File "/src/formation_control/ros/node.py", line 57 in destroy_node
  File "/src/formation_control/ros/runtime.py", line 221 in run_nodes
'''


def _exited(tmp_path, stderr: str, status: int) -> supervisor.NodeProcess:
    err = tmp_path / 'node.err'
    err.write_text(stderr)
    p = supervisor.NodeProcess('follower_3', [sys.executable, '-c', f'raise SystemExit({status})'],
                               tmp_path / 'node.out', err)
    p.process = subprocess.Popen(p.argv)
    p.process.wait()
    return p


def test_a_teardown_hang_in_destroy_node_is_not_a_failed_run(tmp_path) -> None:
    """The watchdog ended a node inside rclpy's destroy_node, after it had closed: ok."""
    assert supervisor.report([_exited(tmp_path, DUMP_IN_DESTROY, 1)]) == []


def test_a_watchdog_dump_elsewhere_is_still_a_failure(tmp_path) -> None:
    elsewhere = DUMP_IN_DESTROY.replace('1965 in destroy_node', '300 in spin_once')
    elsewhere = elsewhere.replace('57 in destroy_node', '58 in flush')
    assert len(supervisor.report([_exited(tmp_path, elsewhere, 1)])) == 1
    assert len(supervisor.report([_exited(tmp_path, DUMP_IN_DESTROY, 2)])) == 1
