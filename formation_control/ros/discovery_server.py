"""Fast DDS's discovery server for a run (``formation-control run --discovery-server``).

With simple discovery every participant announces itself to every other one (multicast),
which grows with the square of the team. Fast DDS's ``fast-discovery-server`` (it ships
with the Fast DDS of the PyPI wheels, in the venv's ``bin/``) is a hub instead: every node
is its client (``ROS_DISCOVERY_SERVER=HOST:PORT``) and talks discovery with it only. Data
still flows directly between the nodes.

Every node of a run is also a *super client* (``ROS_SUPER_CLIENT=TRUE``): a plain client
learns only the endpoints of the topics it uses, while the plant waits on the whole graph
and every node names foreign publishers. A run's server listens on 127.0.0.1 (the
network rule of these machines) at a free port, or on every interface with ``--network``;
``--discovery-server HOST:PORT`` uses a server someone else runs (a multi-host team: start
one with ``fast-discovery-server -i 0 -l HOST -p PORT`` and give every host's run its
address). Nodes on simple discovery and a run on a server do not see each other.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import time
from collections.abc import Iterator
from pathlib import Path

#: The executable's name (a symlink to ``fast-discovery-server-<version>``).
EXECUTABLE = 'fast-discovery-server'
#: What the server prints once it listens.
READY_LINE = b'Server is running'
#: Wall seconds the server has to say it is running.
START_TIMEOUT_S = 10.0


class DiscoveryServerError(RuntimeError):
    """The discovery server cannot be found or started (the message says why)."""


def find_executable() -> Path | None:
    """Return ``fast-discovery-server`` from PATH or next to this Python, or None."""
    found = shutil.which(EXECUTABLE)
    if found is None:
        beside = Path(sys.executable).parent / EXECUTABLE
        found = str(beside) if beside.is_file() and os.access(beside, os.X_OK) else None
    return Path(found) if found else None


def library_path(executable: Path) -> str:
    """LD_LIBRARY_PATH the wheel's server needs: its prefix's lib/ and the wheels' .libs."""
    dirs = [executable.resolve().parent.parent / 'lib']
    purelib = Path(sysconfig.get_paths()['purelib'])
    # auditwheel puts the vendored libraries (tinyxml2, ssl) beside each ros_* package
    dirs += sorted(purelib.glob('ros_fastrtps.libs')) + sorted(purelib.glob('ros_*.libs'))[:1]
    old = os.environ.get('LD_LIBRARY_PATH', '')
    return os.pathsep.join([str(d) for d in dirs if d.is_dir()] + ([old] if old else []))


def free_udp_port(host: str) -> int:
    """Return a UDP port free on ``host`` now (the server binds it right after)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def client_environment(address: str) -> dict[str, str]:
    """Environment that makes a node a (super) client of the server at ``address``."""
    return {'ROS_DISCOVERY_SERVER': address, 'ROS_SUPER_CLIENT': 'TRUE'}


class DiscoveryServer:
    """A ``fast-discovery-server`` process of one run, listening at :attr:`address`."""

    def __init__(self, network: bool, log_path: Path) -> None:
        """Find the executable and choose the address (DiscoveryServerError if none)."""
        executable = find_executable()
        if executable is None:
            raise DiscoveryServerError(f'no {EXECUTABLE} on PATH or beside {sys.executable} '
                                       '(it comes with Fast DDS)')
        self.executable = executable
        self.host = '0.0.0.0' if network else '127.0.0.1'
        self.port = free_udp_port(self.host)
        reach = socket.gethostbyname(socket.gethostname()) if network else self.host
        self.address = f'{reach}:{self.port}'
        self.log_path = log_path
        self.process: subprocess.Popen | None = None

    def start(self) -> None:
        """Start the server and wait until it listens (DiscoveryServerError if it does not)."""
        env = dict(os.environ, LD_LIBRARY_PATH=library_path(self.executable))
        with open(self.log_path, 'wb') as log:
            self.process = subprocess.Popen(
                [str(self.executable), '-i', '0', '-l', self.host, '-p', str(self.port)],
                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            seen = self.log_path.read_bytes()[:65536]
            if READY_LINE in seen:
                return
            if time.monotonic() > deadline or self.process.poll() is not None:
                self.stop()
                tail = seen.decode(errors='replace').strip().splitlines()[-1:] or ['']
                raise DiscoveryServerError(f'{self.executable} did not start within '
                                           f'{START_TIMEOUT_S:g} s: {tail[0][:200]}')
            time.sleep(0.02)       # polling its log: the server has no other sign

    def stop(self) -> None:
        """Stop the server (SIGTERM, then SIGKILL after 5 s)."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


@contextlib.contextmanager
def serving(option: str | None, network: bool, log_dir: Path) -> Iterator[dict[str, str]]:
    """Yield the nodes' environment for ``--discovery-server`` (``{}`` without it).

    ``option``: None (simple discovery), ``'start'`` (a server of this run, stopped on
    exit; its output in ``log_dir/discovery_server.log``) or the HOST:PORT of a running one.
    """
    if option is None:
        yield {}
        return
    if option != 'start':
        yield client_environment(option)
        return
    log_dir.mkdir(parents=True, exist_ok=True)
    server = DiscoveryServer(network, log_dir / 'discovery_server.log')
    server.start()
    try:
        yield client_environment(server.address)
    finally:
        server.stop()
