"""The diagnostic of Fast DDS shared-memory ports taken from a process (ros/shm_ports.py)."""

from __future__ import annotations

import mmap
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from formation_control.ros import shm_ports

#: Above every UDP port, so never a real Fast DDS port file.
NAME = f'fastrtps_port{70000 + os.getpid() % 20000}'


def test_only_removed_port_files_are_named() -> None:
    maps = '\n'.join([
        '7f00-7f01 rw-s 00000000 00:1a 11 /dev/shm/fastrtps_port7003 (deleted)',
        '7f01-7f02 rw-s 00000000 00:1a 12 /dev/shm/fastrtps_port7004',
        '7f02-7f03 rw-s 00000000 00:1a 13 /dev/shm/fastrtps_0123abcd (deleted)',
        '7f03-7f04 rw-s 00000000 00:1a 14 /dev/shm/fastrtps_port7003 (deleted)',
        '7f04-7f05 r--p 00000000 00:00 0 ',
        '7f05-7f06 r-xp 00000000 08:01 15 /usr/lib/with space/lib.so (deleted)',
    ])
    assert shm_ports._removed_port_mappings(maps) == ['fastrtps_port7003']


@pytest.fixture
def port_file() -> Iterator[Path]:
    path = shm_ports.SHM_DIR / NAME
    lock = shm_ports.SHM_DIR / f'{NAME}_el'
    path.write_bytes(b'\0' * mmap.PAGESIZE)
    lock.touch()
    yield path
    for f in (path, lock):
        f.unlink(missing_ok=True)


@pytest.mark.skipif(not Path('/proc/self/maps').exists(), reason='needs /proc')
def test_a_port_removed_and_held_by_another_process_is_named_with_its_holder(
        port_file: Path) -> None:
    lock = f'{port_file}_el'
    env = dict(os.environ, ROS_DOMAIN_ID='77')
    holder = subprocess.Popen(
        [sys.executable, '-c', f'import sys; f = open({lock!r}); print(1, flush=True); '
         'sys.stdin.read()'], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
    try:
        assert holder.stdout is not None and holder.stdout.readline() == b'1\n'
        with open(port_file, 'r+b') as f, mmap.mmap(f.fileno(), 0) as mapped:
            assert shm_ports.lost_ports() == []          # still in /dev/shm: not lost
            port_file.unlink()
            lost = shm_ports.lost_ports()
            note = shm_ports.lost_ports_note()
            mapped[0] = 1
        assert lost == [f'{NAME} (now held by pid {holder.pid} (ROS_DOMAIN_ID=77))'], lost
        assert note.startswith('; this process still maps Fast DDS shared-memory port(s) '
                               f'removed from /dev/shm: {NAME} (now held by pid '), note
        assert shm_ports.lost_ports() == []              # unmapped: nothing left
        assert shm_ports.lost_ports_note() == ''
    finally:
        holder.kill()
        holder.wait()


def test_a_process_that_is_gone_has_no_lost_ports() -> None:
    child = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                           capture_output=True, text=True, check=True)
    assert shm_ports.lost_ports(int(child.stdout)) == []
