"""The ROS domain of a run: claimed with lock files, refused when other nodes live on it.

Two lock files per domain id, in the temp dir, each held (``flock``) until the holder
exits or releases it:

- ``formation_control_dds_domain_<id>.lock``: the domain is *allocated* (by a run that
  picked it, or by a test: test/dds_support.py and test/test_dds_system.py take the same
  file), so nobody else picks it;
- ``formation_control_run_domain_<id>.lock``: a run of ours is *on* it (written: its pid),
  so a second run given the same ``--domain-id`` refuses at once, even before the first
  one's nodes are on the graph.

:func:`claim` takes them; :func:`nodes_on` looks at the ROS graph of a domain (a node of
its own for ``wait_s``) and names the nodes that live there, so that a run never shares a
domain with somebody else's nodes. Discovery of a node on this host takes ~0.2 s, but
~3 s when a first announcement is lost (measured; Fast DDS's default timing), so the
plant looks again before step 0 (:func:`foreign_nodes`, its parameter ``allowed_nodes``),
once the run's own nodes are there.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation_control.core import config
from formation_control.ros.parameters import ParamSpec

#: Domain ids a run picks from when none is given (inclusive; test/dds_support.py hands
#: out 102..232, so tests that give their own never meet a picked one).
PICK_RANGE = (1, 101)
#: Wall seconds the graph of a domain is watched for other nodes.
DISCOVERY_WAIT_S = 1.0
#: Environment variables of the run that the graph check must share (discovery).
DISCOVERY_ENV = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS', 'ROS_LOCALHOST_ONLY',
                 'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_BUILTIN_TRANSPORTS',
                 'RMW_IMPLEMENTATION')


#: The plant's parameter: nodes not of the run that may live on its domain.
ALLOWED_NODES = ParamSpec('allowed_nodes', ['*'], 'nodes not of the run that may live on the '
                          'domain (others: exit EXIT_DOMAIN_BUSY); *: any', config.string_list,
                          read_only=True)


class DomainBusyError(Exception):
    """The domain cannot be used; the message says why, in one line."""


def allocation_lock(domain_id: int) -> Path:
    """Lock file that allocates a domain id (shared with the tests' allocators)."""
    return Path(tempfile.gettempdir()) / f'formation_control_dds_domain_{domain_id}.lock'


def run_lock(domain_id: int, namespace: str = '') -> Path:
    """Lock file held by the run on a domain and fleet namespace (it holds the run's pid)."""
    fleet = namespace.strip('/').replace('/', '_')
    return (Path(tempfile.gettempdir())
            / f'formation_control_run_domain_{domain_id}{"_" + fleet if fleet else ""}.lock')


def try_lock(path: Path) -> int | None:
    """Open and lock ``path`` exclusively without waiting; the fd, or None if it is held."""
    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _holder(path: Path) -> str:
    with contextlib.suppress(OSError, ValueError):
        pid = int(path.read_text().strip() or 'x')
        return f' (pid {pid})'
    return ''


@dataclass
class Claim:
    """A domain id and the lock files held for it (released by :meth:`release`)."""

    domain_id: int
    fds: list[int] = field(default_factory=list)

    def release(self) -> None:
        """Let go of the locks (also done by the process's exit)."""
        for fd in self.fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self.fds.clear()


def _claim_run_lock(domain_id: int, namespace: str = '') -> int | None:
    path = run_lock(domain_id, namespace)
    fd = try_lock(path)
    if fd is not None:
        os.ftruncate(fd, 0)
        os.write(fd, f'{os.getpid()}\n'.encode())
    return fd


@contextlib.contextmanager
def _environment(env: Mapping[str, str]) -> Iterator[None]:
    """Give this process the run's discovery settings for a while."""
    saved = {key: os.environ.get(key) for key in DISCOVERY_ENV}
    try:
        for key in DISCOVERY_ENV:
            if key in env:
                os.environ[key] = env[key]
            else:
                os.environ.pop(key, None)
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def nodes_on(domain_id: int, env: Mapping[str, str], wait_s: float = DISCOVERY_WAIT_S,
             allowed: Sequence[str] = (), namespace: str = '') -> list[str]:
    """Fully qualified names of the ROS nodes on ``domain_id`` (but ``allowed``), sorted.

    ``namespace``: a fleet's; only nodes under it count (other fleets may share a domain).

    A node of this process's own (its own context, ``env``'s discovery settings) watches
    the graph for ``wait_s``; it is not counted.
    """
    import rclpy
    from rclpy.context import Context

    with _environment(env):
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
        try:
            me = f'formation_control_domain_check_{os.getpid()}'
            node = rclpy.create_node(me, context=context,
                                     start_parameter_services=False,
                                     enable_rosout=False)
            try:
                found: set[str] = set()
                end = time.monotonic() + wait_s
                while time.monotonic() < end:
                    for name, node_namespace in node.get_node_names_and_namespaces():
                        full = f'{node_namespace.rstrip("/")}/{name}'
                        if (name != me and full not in allowed
                                and full.startswith(namespace + '/')):
                            found.add(full)
                    time.sleep(0.05)       # the graph cache fills from DDS threads
                return sorted(found)
            finally:
                node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)


def busy_message(domain_id: int, nodes: Sequence[str]) -> str:
    """Say in one line that other nodes live on the domain, naming (at most 10 of) them."""
    shown = ', '.join(nodes[:10]) + (f' and {len(nodes) - 10} more' if len(nodes) > 10
                                     else '')
    return (f'ROS_DOMAIN_ID={domain_id} is in use: other ROS nodes live on it ({shown}); '
            'give another --domain-id (or none: a free one is picked)')


def foreign_nodes(node: Any, expected: Sequence[str], allowed: Sequence[str] = (),
                  namespace: str = '') -> list[str]:
    """Nodes on ``node``'s graph (under ``namespace``) neither ``expected`` nor ``allowed``."""
    known = {*expected, *allowed}
    found = {f'{ns.rstrip("/")}/{name}' for name, ns in node.get_node_names_and_namespaces()}
    return sorted(n for n in found - known if n.startswith(namespace + '/'))


def claim(domain_id: int | None, env: Mapping[str, str], allowed: Sequence[str] = (),
          wait_s: float = DISCOVERY_WAIT_S, namespace: str = '') -> Claim:
    """Claim the domain of a run: ``domain_id`` if given, else a free one of PICK_RANGE.

    A given id is refused (DomainBusyError, one line) when another run of ours holds it or other
    nodes (not ``allowed``) live on it. Without one, the first id of PICK_RANGE (starting
    from one derived from the pid) that is not allocated, not in use by a run of ours and
    has no nodes on its graph is taken and allocated.
    """
    if domain_id is not None:
        fd = _claim_run_lock(domain_id, namespace)
        if fd is None:
            raise DomainBusyError(
                f'ROS_DOMAIN_ID={domain_id} is in use by another formation-control run'
                f'{_holder(run_lock(domain_id, namespace))}; give another --domain-id (or '
                'none: a free one is picked)')
        found = nodes_on(domain_id, env, wait_s, allowed, namespace)
        if found:
            os.close(fd)
            raise DomainBusyError(busy_message(domain_id, found))
        return Claim(domain_id, [fd])
    low, high = PICK_RANGE
    count = high - low + 1
    start = os.getpid() % count
    for offset in range(count):
        candidate = low + (start + offset) % count
        allocated = try_lock(allocation_lock(candidate))
        if allocated is None:
            continue
        fd = _claim_run_lock(candidate, namespace)
        if fd is None:
            os.close(allocated)
            continue
        if nodes_on(candidate, env, wait_s, allowed, namespace):
            os.close(fd)
            os.close(allocated)
            continue
        return Claim(candidate, [allocated, fd])
    raise DomainBusyError(f'no free ROS domain id in {low}..{high} (each allocated, in use by '
                          'a run of ours or with other ROS nodes on it); give one with '
                          '--domain-id')
