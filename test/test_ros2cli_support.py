"""The ros2cli test support itself: finding ros2, and stopping everything a command started."""

from __future__ import annotations

import subprocess

import pytest
import ros2cli_support


def test_without_ros2_and_install_script_the_reason_names_both(monkeypatch: pytest.MonkeyPatch
                                                                ) -> None:
    monkeypatch.setattr(ros2cli_support.shutil, 'which', lambda name: None)
    monkeypatch.setattr(ros2cli_support, '_install_script', lambda: None)
    reason = ros2cli_support.find_ros2cli()
    assert isinstance(reason, str)
    assert 'no `ros2` on PATH' in reason and 'shared/ros2cli/install.sh' in reason


def test_the_install_script_is_looked_for_above_the_repository() -> None:
    script = ros2cli_support._install_script()
    if script is None:
        pytest.skip('no shared/ros2cli/install.sh above this checkout')
    assert ros2cli_support.ROOT.is_relative_to(script.parent.parent.parent)


@pytest.mark.parametrize('trap', ['', "trap '' INT;"])
def test_stop_session_stops_every_job_of_a_shell(trap: str) -> None:
    # job control: each sleep in a process group of its own, as in the README block; with
    # the trap the jobs ignore SIGINT and are killed after the grace period
    proc = subprocess.Popen(['bash', '-c', f'{trap} set -m; sleep 60 & sleep 60 & echo up; wait'],
                            start_new_session=True, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == 'up\n'          # both jobs started
        assert len(ros2cli_support.session_members(proc.pid)) == 3
        ros2cli_support.stop_session(proc, grace_s=0.5)
        assert ros2cli_support.session_members(proc.pid) == []
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        proc.stdout.close()
