"""Which of this process's Fast DDS shared-memory ports were taken from it (a diagnostic).

Fast DDS (2.14, the Jazzy wheels) gives every participant shared-memory ports, files
``/dev/shm/fastrtps_port<N>`` with an ``_el`` lock file held by the port's reader. When a
port's reader does not answer a health check for ``healthy_check_timeout_ms`` (1 s, which
rmw_fastrtps does not let a profile change under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``),
the checking process removes the port and creates it anew; the reader then reopens it by
name. Between the two another process may take the port: the reader keeps mapping the
removed file and hears nothing more on it. The ports of rmw's ``ros_discovery_info`` reader
(where node names come from) are "unique network flow" ports, 7000-7399 for every domain
on the host, so a process of another domain can be the one that takes it.

:func:`lost_ports` names such ports of this process and who holds them now, so a graph that
never gets its node names says why. Linux only (``/proc``); elsewhere it finds nothing.
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

#: Where Fast DDS keeps its shared-memory segments and port files (also the supervisor's).
SHM_DIR = Path('/dev/shm')
#: A Fast DDS port file; a mapped file that was removed gets this suffix in /proc/PID/maps.
_PORT = re.compile(r'^/dev/shm/(fastrtps_port\d+) \(deleted\)$')
#: At most this many processes are looked at for holders (bounded time on a busy host).
MAX_PROCESSES = 4096


def _removed_port_mappings(maps: str) -> list[str]:
    """Names of the removed Fast DDS port files in a /proc/PID/maps text."""
    names = set()
    for line in maps.splitlines():
        fields = line.split(maxsplit=5)
        if len(fields) == 6 and (match := _PORT.match(fields[5])):
            names.add(match.group(1))
    return sorted(names)


def _holders(name: str, exclude: int) -> list[str]:
    """Return who but ``exclude`` holds the port's lock file, as 'pid N (ROS_DOMAIN_ID=D)'."""
    lock = str(SHM_DIR / f'{name}_el')
    found = []
    with contextlib.suppress(OSError):
        pids = [int(e) for e in os.listdir('/proc') if e.isdigit()][:MAX_PROCESSES]
        for pid in pids:
            if pid == exclude:
                continue
            with contextlib.suppress(OSError):
                if any(os.readlink(f'/proc/{pid}/fd/{fd}') == lock
                       for fd in os.listdir(f'/proc/{pid}/fd')):
                    found.append(f'pid {pid} ({_domain_of(pid)})')
    return found


def _domain_of(pid: int) -> str:
    with contextlib.suppress(OSError):
        environ = Path(f'/proc/{pid}/environ').read_bytes()
        for entry in environ.split(b'\0'):
            if entry.startswith(b'ROS_DOMAIN_ID='):
                return entry.decode('ascii', 'replace')
    return 'ROS_DOMAIN_ID unknown'


def lost_ports(pid: int | None = None) -> list[str]:
    """Describe the removed Fast DDS ports process ``pid`` (default: this one) still maps.

    One entry per port: its name, and who holds its lock file now, if anyone.
    """
    pid = os.getpid() if pid is None else pid
    try:
        maps = Path(f'/proc/{pid}/maps').read_text(encoding='ascii', errors='replace')
    except OSError:
        return []
    out = []
    for name in _removed_port_mappings(maps):
        holders = _holders(name, pid)
        out.append(name + (f' (now held by {", ".join(holders)})' if holders else ''))
    return out


def lost_ports_note(pid: int | None = None) -> str:
    """Return a clause for an error message if this process has lost ports, else ''."""
    lost = lost_ports(pid)
    if not lost:
        return ''
    return ('; this process still maps Fast DDS shared-memory port(s) removed from /dev/shm: '
            + ', '.join(lost) + ' (Fast DDS resets a port after a missed health check; '
            'what others send to the new file does not reach the removed one)')
