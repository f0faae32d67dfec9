"""Fixtures shared by the test files: the real ros2 command line (test/ros2cli_support.py)."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest
import ros2cli_support
from hypothesis import settings

# Property tests assert their property for every example they draw, so any draw is a valid
# test; derandomized, every run (CI, soak, a colleague's machine) draws the same examples and
# a failure reproduces. `pytest --hypothesis-profile=explore` draws fresh examples.
settings.register_profile('default', derandomize=True, database=None)
settings.register_profile('explore', derandomize=False)
settings.load_profile('default')


@pytest.fixture(scope='session')
def ros2cli(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ros2cli_support.Ros2]:
    """Return the ``ros2`` to test with: on PATH, else installed into out/ros2cli, or skip.

    Fails (does not skip) when the install script exists but fails, or when the venv lacks
    the ament layout ``ros2 run`` needs. At the end, stops any ros2 daemon left running on
    a domain the tests used (none should be: every call has ``--no-daemon``).
    """
    try:
        found = ros2cli_support.find_ros2cli()
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        pytest.fail(f'installing ros2cli failed: {exc}', pytrace=False)
    if isinstance(found, str):
        pytest.skip(found)
    problem = ros2cli_support.venv_layout_problem()
    if problem is not None:
        pytest.fail(problem, pytrace=False)
    yield found
    ros2cli_support.stop_daemons(found, tmp_path_factory.mktemp('ros2_daemon_stop'))
