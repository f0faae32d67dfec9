"""Multi-host: every node in its own network namespace, DDS over real network stacks.

The test builds a closed network of its own: one namespace holding a Linux bridge (no
address, multicast snooping off so that discovery's multicast floods), and one namespace
per process of the run (plant, leader, each follower, recorder), each joined to the bridge
by a veth pair created directly inside the namespaces (no end ever in the host's
namespace, so nothing reaches a physical interface). Addresses are private test
addresses, 10.231.0.x/24, inside the namespaces only; a route for 224.0.0.0/4 on the veth
lets Fast DDS's multicast discovery out. Processes run with Fast DDS's UDP transport only
(no shared memory, which would bypass the network) and with
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (``run --network``), which is allowed here: the
only network they see is this one.

``formation-control run --node-prefix 'ip netns exec <ns>_{name}'`` starts each node in
its namespace. The lockstep run must equal the in-process engine (as on one host), and
the bridge must have carried the traffic; also when one follower's link is delayed with
jitter (``tc netem`` on its veth: what it sends arrives late and out of order), which only
makes the others wait. Skipped, with the reason, where namespaces
cannot be made (not root, no ``ip``). The namespaces are always deleted.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from test_dds_system import (
    EXACT_TIMEOUTS,
    PAPER,
    RUN_TIMEOUT_S,
    TOLERANCE,
    next_domain_id,
    output,
    truth_difference,
)
from test_faults_dds import run_orchestrator

from formation_control import bag
from formation_control.core import engine
from formation_control.core.params import load_scenario

pytestmark = [pytest.mark.dds, pytest.mark.slow]

SUBNET = '10.231.0'
DURATION_S = 3.0


def _ip(*args: str) -> None:
    subprocess.run(['ip', *args], check=True, capture_output=True, text=True, timeout=10)


def _why_not() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if shutil.which('ip') is None:
        return 'no `ip` command (iproute2)'
    if os.geteuid() != 0:
        return 'not root: `ip netns add` needs CAP_SYS_ADMIN'
    probe = f'fcmhprobe{os.getpid()}'
    try:
        _ip('netns', 'add', probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f'`ip netns add` failed: {getattr(exc, "stderr", exc)}'
    try:
        _ip('netns', 'del', probe)
    except subprocess.CalledProcessError:
        pass
    return None


@contextmanager
def closed_network(prefix: str, names: list[str], netem: dict[str, str] | None = None
                   ) -> Iterator[dict[str, str]]:
    """Make a bridge namespace and one namespace per name on it; yield name -> namespace.

    ``netem``: name -> ``tc netem`` arguments for what that namespace sends (e.g.
    ``delay 20ms 10ms``). Everything made is deleted on the way out, even after a failure.
    """
    bridge = f'{prefix}br'
    made: list[str] = []
    try:
        _ip('netns', 'add', bridge)
        made.append(bridge)
        _ip('-n', bridge, 'link', 'add', 'br0', 'type', 'bridge', 'mcast_snooping', '0')
        _ip('-n', bridge, 'link', 'set', 'br0', 'up')
        spaces = {}
        for n, name in enumerate(names, start=1):
            ns = f'{prefix}{name}'
            _ip('netns', 'add', ns)
            made.append(ns)
            _ip('link', 'add', 'v0', 'netns', ns, 'type', 'veth', 'peer', 'name', f'p{n}',
                'netns', bridge)
            _ip('-n', bridge, 'link', 'set', f'p{n}', 'master', 'br0', 'up')
            _ip('-n', ns, 'addr', 'add', f'{SUBNET}.{n}/24', 'dev', 'v0')
            _ip('-n', ns, 'link', 'set', 'v0', 'up')
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
            _ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', 'v0')
            if netem and name in netem:
                made_qdisc = subprocess.run(
                    ['ip', 'netns', 'exec', ns, 'tc', 'qdisc', 'add', 'dev', 'v0', 'root',
                     'netem', *netem[name].split()], capture_output=True, text=True,
                    timeout=10)
                if made_qdisc.returncode != 0:      # e.g. no sch_netem in this kernel
                    pytest.skip(f'tc netem: {made_qdisc.stderr.strip()}')
            spaces[name] = ns
        yield spaces
    finally:
        for ns in reversed(made):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True, timeout=10)


def _bridge_bytes(prefix: str, ports: int) -> int:
    """Bytes the bridge's ports have received (from the namespaces)."""
    total = 0
    for n in range(1, ports + 1):
        path = f'/sys/class/net/p{n}/statistics/rx_bytes'
        out = subprocess.run(['ip', 'netns', 'exec', f'{prefix}br', 'cat', path],
                             capture_output=True, text=True, timeout=10, check=True)
        total += int(out.stdout)
    return total


#: Link faults of the runs: none, and follower 2's link delayed 20 ms +- 10 ms (reordered).
NETEM = {'plain': {}, 'follower_2_delayed': {'follower_2': 'delay 20ms 10ms'}}


@pytest.mark.parametrize('faults', NETEM)
def test_formation_over_a_closed_network_of_namespaces(tmp_path: Path, faults: str) -> None:
    reason = _why_not()
    if reason is not None:
        pytest.skip(f'cannot make network namespaces: {reason}')
    if NETEM[faults] and shutil.which('tc') is None:
        pytest.skip('no `tc` command (iproute2) for netem')
    scn = load_scenario(PAPER)
    names = ['plant', 'leader', 'recorder', *(f'follower_{i}' for i in scn.robot_ids)]
    prefix = f'fcmh{os.getpid() % 100000}_'
    record = tmp_path / 'rec'
    env = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    with closed_network(prefix, names, NETEM[faults]):
        with run_orchestrator(tmp_path, PAPER, '--duration', str(DURATION_S), '--record',
                              str(record), '--no-figures', *EXACT_TIMEOUTS, '--network',
                              '--node-prefix',
                              f'ip netns exec {prefix}{{name}}',
                              domain_id=next_domain_id(), env=env) as proc:
            proc.wait(timeout=RUN_TIMEOUT_S)
            log = output(proc)
        carried = _bridge_bytes(prefix, len(names))
    assert proc.returncode == 0, log
    started = json.loads((record / 'logs' / 'processes.json').read_text())
    assert sorted(p['name'] for p in started) == sorted(names)
    for p in started:       # each in its own namespace
        assert p['argv'][:4] == ['ip', 'netns', 'exec', f'{prefix}{p["name"]}'], p
    # the run's traffic crossed the bridge (measured: ~28 kB per step)
    run = bag.read_run(record / 'bag')
    assert carried > 2000 * run.steps, carried
    ref = engine.run(scn, duration=DURATION_S)
    difference = truth_difference(run, ref)
    print(f'\n{faults}: lockstep over the namespaces - engine = {difference:.3g} m')
    assert difference < TOLERANCE
