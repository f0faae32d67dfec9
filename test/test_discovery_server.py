"""``run --discovery-server``: Fast DDS's discovery server instead of multicast (issue 13.5).

The run starts ``fast-discovery-server`` on 127.0.0.1, makes every node its super client,
and stops it at the end; the lockstep run still equals the engine, and a participant on
simple discovery on the same domain does not see the run's nodes. A bad address is
refused in one line before anything starts.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_dds_system import (
    EXACT_TIMEOUTS,
    PAPER,
    TOLERANCE,
    next_domain_id,
    run_recorded,
    truth_difference,
)

from formation_control.core import engine
from formation_control.core.config import ConfigError
from formation_control.core.params import load_scenario
from formation_control.ros import discovery_server
from formation_control.tools.run.options import RunOptions

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize('address', ['nohost', ':11811', 'host:0', 'host:65536', 'h:x'])
def test_a_bad_server_address_is_refused_naming_the_option(address: str) -> None:
    with pytest.raises(ConfigError, match='--discovery-server: expected HOST:PORT'):
        RunOptions(discovery_server=address)


def test_the_command_line_refuses_a_bad_address_in_one_line(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, '-m', 'formation_control.cli', 'run',
                           '--discovery-server', 'nowhere', '--log-dir', str(tmp_path / 'l')],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done
    assert done.stderr.strip().count('\n') == 0 and '--discovery-server' in done.stderr, done
    assert not (tmp_path / 'l').exists()


@pytest.mark.dds
@pytest.mark.slow
def test_a_run_on_its_own_discovery_server_equals_the_engine(tmp_path: Path) -> None:
    if discovery_server.find_executable() is None:
        pytest.skip(f'no {discovery_server.EXECUTABLE} here')
    domain_id = next_domain_id()
    run, log = run_recorded(tmp_path, PAPER, 'ds', '--duration', '3', *EXACT_TIMEOUTS,
                            '--discovery-server',
                            domain_id=domain_id)
    assert 'discovery server 127.0.0.1:' in log, log
    server_log = (tmp_path / 'ds' / 'logs' / 'discovery_server.log').read_text()
    assert 'Server is running' in server_log
    assert truth_difference(run, engine.run(load_scenario(PAPER), duration=3.0)) < TOLERANCE
    # stopped with the run: no server process is left
    left = subprocess.run(['pgrep', '-f', f'{discovery_server.EXECUTABLE}.*-p '
                           + log.split('discovery server 127.0.0.1:')[1].split()[0]],
                          capture_output=True, text=True)
    assert left.stdout.strip() == '', left


@pytest.mark.dds
def test_simple_discovery_does_not_see_the_clients_of_a_server(tmp_path: Path) -> None:
    if discovery_server.find_executable() is None:
        pytest.skip(f'no {discovery_server.EXECUTABLE} here')
    import rclpy
    import rclpy.executors

    server = discovery_server.DiscoveryServer(False, tmp_path / 'server.log')
    server.start()
    domain_id = str(next_domain_id())
    code = ('import rclpy, time\n'
            'rclpy.init(); n = rclpy.create_node("client_node")\n'
            'end = time.monotonic() + 30\n'
            'while time.monotonic() < end: rclpy.spin_once(n, timeout_sec=0.1)\n')
    env = {**os.environ, 'ROS_DOMAIN_ID': domain_id,
           **discovery_server.client_environment(server.address)}
    client = subprocess.Popen([sys.executable, '-c', code], env=env)
    probe_env = {**os.environ, 'ROS_DOMAIN_ID': domain_id,
                 'ROS_SUPER_CLIENT': 'TRUE', 'ROS_DISCOVERY_SERVER': server.address}
    try:
        # a super client of the same server sees it (the graph is there) ...
        seen = subprocess.run([sys.executable, '-c', (
            'import rclpy, time\n'
            'rclpy.init(); n = rclpy.create_node("probe")\n'
            'end = time.monotonic() + 20\n'
            'while "client_node" not in n.get_node_names() and time.monotonic() < end:\n'
            '    rclpy.spin_once(n, timeout_sec=0.1)\n'
            'print("client_node" in n.get_node_names())\n')],
            env=probe_env, capture_output=True, text=True, timeout=60)
        # the last line: Fast DDS prints its own errors to stdout (a contended /dev/shm:
        # "[RTPS_TRANSPORT_SHM Error] Failed init_port ...") before the answer
        assert seen.stdout.strip().splitlines()[-1:] == ['True'], seen
        # ... a participant on simple discovery of the same domain does not
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=int(domain_id))
        try:
            node = rclpy.create_node('simple_probe', context=context)
            executor = rclpy.executors.SingleThreadedExecutor(context=context)
            executor.add_node(node)
            end = time.monotonic() + 2.0     # bounded look: the other side never comes
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.1)
            assert 'client_node' not in node.get_node_names()
        finally:
            rclpy.try_shutdown(context=context)
    finally:
        client.kill()
        client.wait()
        server.stop()
