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

A participant that answers late is not missed on this host: every DDS participant binds
the RTPS well-known UDP ports of its domain (:func:`local_participant_ids`, read from
``/proc/net/udp``), so when such ports are bound the look lasts until as many participants
as hold them have been discovered, or LOCAL_PARTICIPANT_WAIT_S. Measured: a node with Fast
DDS's default timing (an announcement every 3 s) was seen by a new participant after
0.0-2.5 s, so a 1 s look alone missed it in about half the starts.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation_control.core import config
from formation_control.ros.names import UNKNOWN_NODE_NAME
from formation_control.ros.parameters import ParamSpec
from formation_control.ros.share import FASTDDS_PROFILE, config_file
from formation_control.ros.shm_ports import SHM_DIR

#: Domain ids a run picks from when none is given (inclusive; test/dds_support.py hands
#: out 102..232, so tests that give their own never meet a picked one).
PICK_RANGE = (1, 101)
#: Wall seconds the graph of a domain is watched for other nodes.
DISCOVERY_WAIT_S = 1.0
#: Longest look when DDS participants hold ports of the domain on this host (above the
#: 3 s announcement period of Fast DDS's defaults, with room for a loaded machine).
LOCAL_PARTICIPANT_WAIT_S = 6.0
#: RTPS well-known ports (RTPS 2.5, 9.6.1.1; the defaults of Fast DDS and Cyclone DDS): the
#: participant with id p on domain d listens for discovery on PB + DG*d + D1 + PG*p and for
#: user data on PB + DG*d + D3 + PG*p.
PORT_BASE, DOMAIN_GAIN, PARTICIPANT_GAIN, DISCOVERY_OFFSET, USER_OFFSET = 7400, 250, 2, 10, 11
#: Participant ids whose ports stay inside their domain's 250 ports.
MAX_PARTICIPANT_ID = (DOMAIN_GAIN - 1 - USER_OFFSET) // PARTICIPANT_GAIN
#: Environment variables of the run that the graph check must share (discovery).
DISCOVERY_ENV = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS', 'ROS_LOCALHOST_ONLY',
                 'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_BUILTIN_TRANSPORTS',
                 'RMW_IMPLEMENTATION')
#: A Fast DDS shared-memory port file in SHM_DIR, named by its port number.
SHM_PORT_FILE = re.compile(r'fastrtps_port(\d+)')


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


def bound_udp_ports(proc_net: Path = Path('/proc/net')) -> set[int]:
    """Local UDP ports bound in this network namespace (``/proc/net/udp``, ``udp6``)."""
    ports: set[int] = set()
    for name in ('udp', 'udp6'):
        with contextlib.suppress(OSError):
            for line in (proc_net / name).read_text().splitlines()[1:]:
                fields = line.split()
                with contextlib.suppress(IndexError, ValueError):
                    ports.add(int(fields[1].rsplit(':', 1)[1], 16))
    return ports


def local_participant_ids(domain_id: int, ports: set[int] | None = None) -> list[int]:
    """Ids of the DDS participants on ``domain_id`` in this host's network namespace.

    A participant is counted when both its well-known ports (discovery and user data) are
    bound; that pair of one id is not what an unrelated socket holds by chance.
    """
    ports = bound_udp_ports() if ports is None else ports
    base = PORT_BASE + DOMAIN_GAIN * domain_id
    return [p for p in range(MAX_PARTICIPANT_ID + 1)
            if base + DISCOVERY_OFFSET + PARTICIPANT_GAIN * p in ports
            and base + USER_OFFSET + PARTICIPANT_GAIN * p in ports]


def shm_port_files(domain_id: int, shm_dir: Path | None = None) -> list[str]:
    """Fast DDS shared-memory port files of ``domain_id``'s RTPS ports (maybe stale)."""
    base = PORT_BASE + DOMAIN_GAIN * domain_id
    with contextlib.suppress(OSError):
        return sorted(name for name in os.listdir(SHM_DIR if shm_dir is None else shm_dir)
                      if (match := SHM_PORT_FILE.fullmatch(name))
                      and base <= int(match.group(1)) < base + DOMAIN_GAIN)
    return []


def only_this_host(env: Mapping[str, str]) -> bool:
    """Whether ``env``'s discovery reaches nothing but this host's participants.

    True for Fast DDS (the default rmw) with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (or
    the older ``ROS_LOCALHOST_ONLY=1``), no static peers, no discovery server and no Fast DDS
    profile but this project's (timing, and data on 127.0.0.1). Then every participant that
    could share a domain with the run binds that domain's well-known ports here.
    """
    range_ = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '')
    localhost = range_ == 'LOCALHOST' or (range_ in ('', 'SYSTEM_DEFAULT')
                                          and env.get('ROS_LOCALHOST_ONLY') == '1')
    profile = env.get('FASTRTPS_DEFAULT_PROFILES_FILE', '')
    return (localhost and env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') == 'rmw_fastrtps_cpp'
            and not env.get('ROS_STATIC_PEERS', '').strip()
            and not env.get('ROS_DISCOVERY_SERVER', '').strip()
            and (not profile or profile == str(config_file(FASTDDS_PROFILE))))


def participants_seen(node: Any) -> int:
    """How many DDS participants besides ``node``'s own have named endpoints on its graph.

    An endpoint's GID begins with its participant's 12-byte GUID prefix; its node's name
    comes from the same announcement as the graph's node names (until then rmw calls it
    UNKNOWN_NODE_NAME), so a participant counted here has its nodes' names known.
    """
    prefixes: set[bytes] = set()
    own: set[bytes] = set()
    for topic, _types in node.get_topic_names_and_types():
        for info in (*node.get_publishers_info_by_topic(topic),
                     *node.get_subscriptions_info_by_topic(topic)):
            prefix = bytes(info.endpoint_gid[:12])
            if info.node_name == node.get_name() and info.node_namespace == node.get_namespace():
                own.add(prefix)
            elif info.node_name != UNKNOWN_NODE_NAME:
                prefixes.add(prefix)
    return len(prefixes - own)


def nodes_on(domain_id: int, env: Mapping[str, str], wait_s: float = DISCOVERY_WAIT_S,
             allowed: Sequence[str] = (), namespace: str = '') -> list[str]:
    """Fully qualified names of the ROS nodes on ``domain_id`` (but ``allowed``), sorted.

    ``namespace``: a fleet's; only nodes under it count (other fleets may share a domain).

    A node of this process's own (its own context, ``env``'s discovery settings) watches
    the graph for ``wait_s``; it is not counted. When participants of the domain live on
    this host (:func:`local_participant_ids`) and none of their nodes counts yet, it
    watches on until it has discovered as many participants, at most
    LOCAL_PARTICIPANT_WAIT_S. When discovery reaches this host only (:func:`only_this_host`)
    and no participant of the domain lives here (neither its ports nor shared-memory port
    files), there is nobody to see: no look at all (it took ~1.1 s of every start).
    """
    local = len(local_participant_ids(domain_id))     # before ours binds its own
    if not local and only_this_host(env) and not shm_port_files(domain_id):
        return []
    import rclpy
    from rclpy.context import Context

    longest = max(wait_s, LOCAL_PARTICIPANT_WAIT_S) if local else wait_s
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
                start = time.monotonic()
                while True:
                    elapsed = time.monotonic() - start
                    # counted before the names are read: a participant counted is named
                    complete = (elapsed >= wait_s and local
                                and participants_seen(node) >= local)
                    for name, node_namespace in node.get_node_names_and_namespaces():
                        full = f'{node_namespace.rstrip("/")}/{name}'
                        if (name != me and full not in allowed
                                and full.startswith(namespace + '/')):
                            found.add(full)
                    if elapsed >= longest or complete or (elapsed >= wait_s
                                                          and (found or not local)):
                        return sorted(found)
                    time.sleep(0.05)       # the graph cache fills from DDS threads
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
    from one derived from the pid) that is not allocated, not in use by a run of ours, has
    no DDS participant on this host and no nodes on its graph is taken and allocated.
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
        if local_participant_ids(candidate):    # somebody's DDS participant lives there
            continue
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
