"""The domain claim of ``formation-control run`` without DDS: lock files and refusals.

The graph check itself (:func:`formation_control.ros.domain.nodes_on`) is replaced here by
a stand-in; test/test_lockstep_dds.py runs it against real nodes.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from formation_control.ros import domain
from formation_control.tools.run import orchestrator


@pytest.fixture
def no_nodes(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> list[int]:
    """Every domain looks empty; lock files in a temp dir of the test's own."""
    monkeypatch.setattr(domain.tempfile, 'gettempdir', lambda: str(tmp_path))
    looked: list[int] = []

    def nodes_on(domain_id: int, *args: object, **kwargs: object) -> list[str]:
        looked.append(domain_id)
        return []
    monkeypatch.setattr(domain, 'nodes_on', nodes_on)
    # participants of other runs on this host (another suite) must not steer the pick
    monkeypatch.setattr(domain, 'local_participant_ids', lambda *a, **k: [])
    return looked


def test_a_given_domain_held_by_another_run_is_refused_naming_its_pid(no_nodes: list[int]
                                                                      ) -> None:
    first = domain.claim(42, {})
    with pytest.raises(domain.DomainBusyError) as refused:
        domain.claim(42, {})
    assert str(refused.value).startswith(
        f'ROS_DOMAIN_ID=42 is in use by another formation-control run (pid {os.getpid()})')
    assert no_nodes == [42]                     # the second did not even look
    first.release()
    domain.claim(42, {}).release()              # free again once released


def test_a_given_domain_with_other_nodes_is_refused_naming_them(
        monkeypatch: pytest.MonkeyPatch, no_nodes: list[int]) -> None:
    monkeypatch.setattr(domain, 'nodes_on', lambda *a, **k: ['/listener', '/talker'])
    with pytest.raises(domain.DomainBusyError) as refused:
        domain.claim(7, {})
    assert str(refused.value) == (
        'ROS_DOMAIN_ID=7 is in use: other ROS nodes live on it (/listener, /talker); give '
        'another --domain-id (or none: a free one is picked)')


def test_a_picked_domain_skips_allocated_and_busy_ones(
        monkeypatch: pytest.MonkeyPatch, no_nodes: list[int]) -> None:
    low, high = domain.PICK_RANGE
    start = low + os.getpid() % (high - low + 1)
    allocated = domain.try_lock(domain.allocation_lock(start))     # a test holds it
    assert allocated is not None
    busy = low + (start - low + 1) % (high - low + 1)              # somebody's nodes
    monkeypatch.setattr(domain, 'nodes_on',
                        lambda d, *a, **k: ['/talker'] if d == busy else [])
    claim = domain.claim(None, {})
    assert claim.domain_id == low + (start - low + 2) % (high - low + 1)
    # held: neither a test nor another run picks it now
    assert domain.try_lock(domain.allocation_lock(claim.domain_id)) is None
    assert domain.try_lock(domain.run_lock(claim.domain_id)) is None
    claim.release()
    os.close(allocated)


def test_a_picked_domain_skips_one_where_a_participant_binds_its_ports(
        monkeypatch: pytest.MonkeyPatch, no_nodes: list[int]) -> None:
    low, high = domain.PICK_RANGE
    start = low + os.getpid() % (high - low + 1)
    monkeypatch.setattr(domain, 'local_participant_ids',
                        lambda d, *a, **k: [0] if d == start else [])
    claim = domain.claim(None, {})
    assert claim.domain_id == low + (start - low + 1) % (high - low + 1)
    assert start not in no_nodes               # skipped without a look
    claim.release()


def test_participants_are_told_by_both_well_known_ports_of_their_id() -> None:
    base = domain.PORT_BASE + domain.DOMAIN_GAIN * 3           # domain 3: 8150..8399
    assert domain.local_participant_ids(3, {base + 10, base + 11}) == [0]
    assert domain.local_participant_ids(3, {base + 14, base + 15, base + 10}) == [2]
    last = domain.MAX_PARTICIPANT_ID
    assert base + 11 + 2 * last <= base + 249 < base + 11 + 2 * (last + 1)
    assert domain.local_participant_ids(3, {base + 10 + 2 * last, base + 11 + 2 * last}) \
        == [last]
    # one port alone, odd pairs, or a pair of the next domain are not a participant of 3
    assert domain.local_participant_ids(3, {base + 10}) == []
    assert domain.local_participant_ids(3, {base + 11, base + 12}) == []
    assert domain.local_participant_ids(3, {base + 260, base + 261}) == []


def test_bound_udp_ports_are_read_from_proc(tmp_path: Path) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', 0))
        assert sock.getsockname()[1] in domain.bound_udp_ports()
    header = '  sl  local_address rem_address   st\n'
    (tmp_path / 'udp').write_text(header + '  1: 0100007F:42A2 00000000:0000 07\n'
                                  '  2: garbage\n')
    (tmp_path / 'udp6').write_text(header + '  1: 00000000000000000000000000000000:1CF2 '
                                   '00000000000000000000000000000000:0000 07\n')
    assert domain.bound_udp_ports(tmp_path) == {0x42A2, 0x1CF2}
    assert domain.bound_udp_ports(tmp_path / 'absent') == set()


def test_ros_security_variables_pass_through_to_every_node(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    values = {'ROS_SECURITY_ENABLE': 'true', 'ROS_SECURITY_STRATEGY': 'Enforce',
              'ROS_SECURITY_KEYSTORE': str(tmp_path / 'keystore'),
              'ROS_SECURITY_ENCLAVE_OVERRIDE': '/formation'}
    for key, value in values.items():
        monkeypatch.setenv(key, value)
    env = orchestrator.run_environment(9, False, tmp_path)
    assert {key: env[key] for key in values} == values


LOCAL_ONLY = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


@pytest.mark.parametrize(('env', 'expected'), [
    (LOCAL_ONLY, True),
    ({'ROS_LOCALHOST_ONLY': '1'}, True),
    ({}, False),                                            # Jazzy's default: SUBNET
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}, False),
    ({**LOCAL_ONLY, 'ROS_STATIC_PEERS': '192.168.1.7'}, False),
    ({**LOCAL_ONLY, 'ROS_DISCOVERY_SERVER': '127.0.0.1:11811'}, False),
    ({**LOCAL_ONLY, 'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}, False),
    ({**LOCAL_ONLY, 'FASTRTPS_DEFAULT_PROFILES_FILE': '/somewhere/else.xml'}, False),
])
def test_only_this_host_is_told_from_the_discovery_settings(env: dict[str, str],
                                                            expected: bool) -> None:
    assert domain.only_this_host(env) is expected


def test_our_own_profile_keeps_discovery_on_this_host() -> None:
    from formation_control.ros.share import FASTDDS_PROFILE, config_file

    ours = config_file(FASTDDS_PROFILE)
    assert ours is not None
    assert domain.only_this_host({**LOCAL_ONLY, 'FASTRTPS_DEFAULT_PROFILES_FILE': str(ours)})


def test_shared_memory_port_files_are_told_by_their_domain(tmp_path: Path) -> None:
    base = domain.PORT_BASE + domain.DOMAIN_GAIN * 3
    for name in (f'fastrtps_port{base + 11}', f'fastrtps_port{base + 11}_el',
                 f'fastrtps_port{base + 250}', 'fastrtps_0123abcd', 'fastrtps_portx'):
        (tmp_path / name).touch()
    assert domain.shm_port_files(3, tmp_path) == [f'fastrtps_port{base + 11}']
    assert domain.shm_port_files(4, tmp_path) == [f'fastrtps_port{base + 250}']
    assert domain.shm_port_files(3, tmp_path / 'absent') == []


def test_no_look_on_this_host_only_when_no_participant_holds_the_domain(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import rclpy

    looked: list[int] = []

    def init(*args: object, domain_id: int = -1, **kwargs: object) -> None:
        looked.append(domain_id)
        raise RuntimeError('looked')              # stands for the graph look
    monkeypatch.setattr(rclpy, 'init', init)
    monkeypatch.setattr(domain, 'SHM_DIR', tmp_path)
    monkeypatch.setattr(domain, 'local_participant_ids', lambda d, *a, **k: [])
    assert domain.nodes_on(9, LOCAL_ONLY) == []
    assert looked == []
    # beyond this host, or with a port file of the domain, or a participant: a look
    base = domain.PORT_BASE + domain.DOMAIN_GAIN * 9
    for env, port_file, participants in (({}, False, []), (LOCAL_ONLY, True, []),
                                         (LOCAL_ONLY, False, [0])):
        monkeypatch.setattr(domain, 'local_participant_ids', lambda d, *a, p=participants,
                            **k: p)
        if port_file:
            (tmp_path / f'fastrtps_port{base + 11}').touch()
        with pytest.raises(RuntimeError, match='looked'):
            domain.nodes_on(9, env)
        (tmp_path / f'fastrtps_port{base + 11}').unlink(missing_ok=True)
    assert looked == [9, 9, 9]
