"""Bad input, in process: the YAML loader's limits, run limits, the bag reader and writer.

Each refusal is one ConfigError (or BagError) naming the key or file and the reason; the
bag reader sizes its arrays from the scenario, recovers a truncated MCAP bag up to its
last complete chunk, and a bag whose writer died (kill -9, a full disk) stays readable.
The command line, case by case under a memory limit, is in test_bad_input_table.py.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import re
import signal
import subprocess
import sys
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_control.bag import BagWriter, read_run, write_run
from formation_control.bag.reindex import reindex
from formation_control.bag.source import BagError, BagWarning, open_bag
from formation_control.bag.writer import TYPESTORE, BagWriteError
from formation_control.core import config, engine, limits
from formation_control.core.config import ConfigError, load_yaml_file, parse_yaml
from formation_control.core.params import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config' / 'paper.yaml'
PAPER_TEXT = PAPER.read_text()
SCN = load_scenario(PAPER)


def _laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]']
    for i in range(1, levels):
        lines.append(f'a{i}: &a{i} [' + ', '.join([f'*a{i - 1}'] * 9) + ']')
    return '\n'.join(lines) + '\n'


# -- the YAML loader ----------------------------------------------------------------------

@pytest.mark.parametrize('text, reason', [
    (_laughs(), 'YAML aliases are not accepted'),
    ('a: &x 1\nb: *x\n', 'YAML aliases are not accepted (*\'x\' at line 2)'),
    ('a: 1\nb: 2\na: 3\n', "duplicate key 'a' (line 3, column 1)"),
    ('s:\n  k: 1\n  k: 2\n', "duplicate key 'k'"),
    ('[' * 40 + ']' * 40, f'YAML nested deeper than {config.MAX_YAML_DEPTH} levels'),
    ('[' * 100_000 + ']' * 100_000, 'nest'),    # libyaml's own bound, or ours
    ('a: ' + '9' * 10_000, 'not valid YAML: Exceeds the limit'),
    ('a: [1, 2\n', "not valid YAML: while parsing a flow sequence did not find expected"),
    ('\x00', 'not valid YAML: unacceptable character #x0000'),
])
def test_parse_yaml_refuses_in_one_line(text: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_yaml(text, 'k')
    assert info.value.key == 'k'
    assert reason in info.value.reason
    assert '\n' not in str(info.value) and len(str(info.value)) < 300


def test_parse_yaml_keeps_plain_documents_and_anchors_without_aliases() -> None:
    assert parse_yaml('a: &x 1\nb: [1, {c: 2}]\n', 'k') == {'a': 1, 'b': [1, {'c': 2}]}
    assert parse_yaml('', 'k') is None
    with pytest.raises(ConfigError, match='more than the'):
        parse_yaml(' ' * (config.MAX_YAML_BYTES + 1), 'k')


def test_load_yaml_file_refuses_big_binary_and_special_files(tmp_path: Path) -> None:
    big = tmp_path / 'big.yaml'
    with big.open('wb') as out:                      # 50 MB: never read whole
        out.truncate(50 * 2**20)
    with pytest.raises(ConfigError, match=f'larger than the {config.MAX_YAML_BYTES} bytes'):
        load_yaml_file(big)
    binary = tmp_path / 'bin.yaml'
    binary.write_bytes(b'\x89PNG\r\n\x1a\n' + bytes(range(256)))
    with pytest.raises(ConfigError, match=r'not UTF-8 text \(byte 0x89 at offset 0\)'):
        load_yaml_file(binary)
    with pytest.raises(ConfigError, match='not a regular file'):
        load_yaml_file('/dev/zero')
    with pytest.raises(ConfigError, match='cannot read'):
        load_yaml_file(tmp_path)


def test_a_billion_laughs_scenario_is_refused_fast_and_small(tmp_path: Path) -> None:
    path = tmp_path / 'laughs.yaml'
    path.write_text(_laughs() + PAPER_TEXT.replace('name: paper', 'name: *a8'))
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError, match='YAML aliases are not accepted'):
            load_scenario(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 10 * 2**20


def test_bad_values_are_quoted_short() -> None:
    with pytest.raises(ConfigError) as info:
        config.number('x' * 10**6, 'scenario.duration')
    assert len(str(info.value)) < 150
    with pytest.raises(ConfigError, match='a string of 5000 characters, more than the 4096'):
        config.string('y' * 5000, 'scenario.name')
    with pytest.raises(ConfigError) as info:
        config.int_list(['x'] * 10**5, 'k')
    assert len(str(info.value)) < 150
    assert config.short('abc') == "'abc'"


# -- run limits ---------------------------------------------------------------------------

def _with(**settings: object) -> dict:
    data = SCN.to_dict()
    data['scenario'].update(settings)
    return data


@pytest.mark.parametrize('settings_, key, reason', [
    ({'duration': 1.0e6}, 'scenario.duration', 'must be in [control_period, 86400.0] s'),
    ({'duration': float('inf')}, 'scenario.duration', 'must be finite'),
    ({'duration': float('nan')}, 'scenario.duration', 'must be finite'),
    ({'control_period': 1e-9}, 'scenario.control_period', 'must be in [0.0001, 1.0] s'),
    ({'control_period': 5.0, 'duration': 50.0}, 'scenario.control_period', 'must be in'),
    ({'control_period': -0.01}, 'scenario.control_period', 'must be positive'),
    ({'plant_substeps': 10**6}, 'scenario.plant_substeps', 'must be <= 1000'),
    ({'duration': 86400.0, 'control_period': 0.0001}, 'scenario.duration',
     'more than the 10000000 supported'),
])
def test_run_limits_refuse_before_anything_is_allocated(settings_: dict, key: str,
                                                         reason: str) -> None:
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError) as info:
            scenario_from_dict(_with(**settings_))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert (info.value.key, reason in info.value.reason) == (key, True), str(info.value)
    assert peak < 50 * 2**20


def test_steps_times_followers_are_bounded_by_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(limits, 'memory_budget', lambda: 2**20)
    with pytest.raises(ConfigError, match=r'30001 steps x 3 followers need 20 MiB of arrays, '
                       r'more than the 1 MiB'):
        scenario_from_dict(_with(duration=300.0))
    assert limits.run_bytes(30001, 3) == 30001 * (3 * 27 * 8 + 6 * 8)


def test_too_many_followers_and_processes_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    data = SCN.to_dict()
    data['followers'] = data['followers'] * 400
    with pytest.raises(ConfigError, match='expected a list of 1 to 1000 followers'):
        scenario_from_dict(data)
    monkeypatch.setattr(limits, 'process_capacity', lambda: 4)
    with pytest.raises(ConfigError, match='3 followers need 5 node processes; this machine can '
                       'start about 4 now .* use --single-process'):
        limits.check_processes(5, 3)
    assert 0 < limits.process_capacity() or limits.available_memory() == 0


def test_run_refuses_more_node_processes_than_the_machine_starts(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from formation_control.tools.run.options import RunOptions, prepare

    monkeypatch.setattr(limits, 'process_capacity', lambda: 4)
    with pytest.raises(ConfigError, match='followers: 3 followers need 5 node processes; .*'
                       'use --single-process'):
        prepare(RunOptions())
    prepare(RunOptions(single_process=True))       # one process: accepted
    prepare(RunOptions(), starting=False)          # `params` starts nothing


def test_run_options_refuse_huge_timeouts() -> None:
    from formation_control.tools.run.options import RunOptions

    with pytest.raises(ConfigError, match='--graph-timeout: must be <= 86400.0'):
        RunOptions(graph_timeout=1e12)
    with pytest.raises(ConfigError, match='--duration: must be finite'):
        RunOptions(duration=float('inf'))


# -- config fuzzing -----------------------------------------------------------------------

_PAPER_BYTES = PAPER.read_bytes()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cut=st.integers(0, len(_PAPER_BYTES)),
       edits=st.lists(st.tuples(st.integers(0, len(_PAPER_BYTES) - 1), st.binary(max_size=4)),
                      max_size=4))
def test_fuzzed_scenario_files_load_or_fail_with_config_error(tmp_path_factory:
                                                               pytest.TempPathFactory,
                                                               cut: int,
                                                               edits: list) -> None:
    data = bytearray(_PAPER_BYTES[:cut])
    for at, new in edits:
        data[at:at + len(new)] = new
    path = tmp_path_factory.mktemp('fuzz') / 'scenario.yaml'
    path.write_bytes(bytes(data))
    try:
        load_scenario(path)
    except ConfigError as exc:
        assert '\n' not in str(exc) and len(str(exc)) < 600


# -- the bag reader -----------------------------------------------------------------------

@pytest.fixture(scope='module')
def small_run() -> object:
    scn = SCN.replace(scenario=dataclasses.replace(SCN.scenario, duration=0.5))
    return engine.run(scn)


@pytest.fixture()
def mcap_bag(tmp_path: Path, small_run: object) -> Path:
    return write_run(tmp_path / 'bag', small_run)  # type: ignore[arg-type]


@pytest.fixture(scope='module')
def bag_files(tmp_path_factory: pytest.TempPathFactory, small_run: object) -> dict[str, bytes]:
    bag = write_run(tmp_path_factory.mktemp('bag') / 'bag', small_run)  # type: ignore[arg-type]
    return {f.name: f.read_bytes() for f in bag.iterdir()}


def _copy_with(src: Path, dst: Path, change: object) -> None:
    """Copy a bag message by message, ``change(topic, stamp, msg)`` may edit a message."""
    from rosbags.rosbag2 import Reader

    with Reader(src) as reader, BagWriter(dst) as out:
        for conn in reader.connections:
            out.add_topic(conn.topic, conn.msgtype)
        for conn, stamp, data in reader.messages():
            msg = TYPESTORE.deserialize_cdr(data, conn.msgtype)
            edited = change(conn.topic, stamp, msg)      # type: ignore[operator]
            if isinstance(edited, bytes):
                out.write_raw(conn.topic, stamp, edited)
            elif edited is not None:
                out.write(conn.topic, stamp, edited)


def test_a_far_future_stamp_is_counted_not_used_as_a_size(tmp_path: Path,
                                                          mcap_bag: Path) -> None:
    state = {'done': False}

    def far(topic: str, stamp: int, msg: object) -> object:
        if topic == '/robot_1/cmd_vel' and not state['done']:
            msg.header.stamp.sec = 2**31 - 1        # type: ignore[attr-defined]
            state['done'] = True
        if topic == '/robot_2/pose' and stamp == 10_000_000:
            return bytes(TYPESTORE.serialize_cdr(msg, 'geometry_msgs/msg/PoseStamped'))[:9]
        if topic == '/robot_3/wheel_effort' and stamp == 20_000_000:
            msg.header.stamp.sec = 0                # type: ignore[attr-defined]
        return msg
    _copy_with(mcap_bag, tmp_path / 'far', far)
    with pytest.warns(BagWarning) as caught:
        run = read_run(tmp_path / 'far')
    text = str(caught[-1].message)
    assert "1 messages stamped outside the run's 51 steps ignored" in text
    assert '1 messages that do not decode ignored' in text
    assert '1 stamped before the previous one of their topic' in text
    assert run.steps == 51 and run.cmd.nbytes < 2**20


def test_a_truncated_mcap_bag_is_read_up_to_its_last_complete_chunk(tmp_path: Path,
                                                                    small_run: object) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as out:                     # many small chunks, like a recorder
        write_one = out.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        clock = TYPESTORE.types['rosgraph_msgs/msg/Clock']
        stamp = TYPESTORE.types['builtin_interfaces/msg/Time']
        for k in range(20_000):
            out.write(write_one, k * 10_000_000, clock(stamp(*divmod(k * 10_000_000, 10**9))))
    file = next(bag.glob('*.mcap'))
    size = file.stat().st_size
    os.truncate(file, size * 2 // 3)
    with pytest.warns(BagWarning) as caught:
        run = read_run(bag)
    assert re.search(r'recovered \d+ messages, lost the last \d+ of \d+ bytes',
                     str(caught[-1].message))
    assert 8_000 < run.steps < 14_000             # what the complete chunks held
    (bag / 'metadata.yaml').unlink()
    with pytest.warns(BagWarning) as caught:
        assert read_run(bag).steps == run.steps
    assert 'no metadata.yaml (recorder killed?)' in str(caught[0].message)
    with pytest.warns(BagWarning):
        count, topics, backup = reindex(bag)
    assert (count, topics) == (run.steps, 1) and backup.is_dir()
    with warnings.catch_warnings():
        warnings.simplefilter('error')              # a clean bag again: no warning
        assert read_run(bag).steps == run.steps


@pytest.mark.parametrize('damage, reason', [
    (lambda bag: (bag / 'metadata.yaml').write_bytes(os.urandom(64) + b'\xff'),
     'metadata.yaml: not UTF-8 text'),
    (lambda bag: (bag / 'metadata.yaml').write_text('a: [1\n'), 'metadata.yaml: not valid YAML'),
    (lambda bag: (bag / 'metadata.yaml').write_text('a: 1\n'), 'not rosbag2 metadata'),
    (lambda bag: (bag / 'metadata.yaml').write_text(_laughs()), 'YAML aliases'),
    (lambda bag: next(bag.glob('*.mcap')).write_bytes(b'garbage' * 10),
     'not a readable MCAP file'),
    (lambda bag: next(bag.glob('*.mcap')).write_bytes(b''), 'not a readable MCAP file'),
])
def test_a_damaged_bag_is_refused_in_one_line_naming_the_file(mcap_bag: Path, damage: object,
                                                              reason: str) -> None:
    damage(mcap_bag)                                      # type: ignore[operator]
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', BagWarning)
        with pytest.raises(BagError) as info:
            read_run(mcap_bag)
    assert str(mcap_bag) in info.value.key and reason in str(info.value), str(info.value)
    assert '\n' not in str(info.value)


def test_a_corrupt_sqlite3_bag_is_refused_in_one_line(tmp_path: Path, small_run: object) -> None:
    bag = write_run(tmp_path / 'bag', small_run, 'sqlite3')   # type: ignore[arg-type]
    db = next(bag.glob('*.db3'))
    with db.open('r+b') as out:
        out.seek(1024)
        out.write(os.urandom(8192))
    with pytest.raises(BagError, match='database disk image is malformed'):
        read_run(bag)
    with pytest.raises(BagError, match='no such bag directory'):
        read_run(tmp_path / 'nope')


@settings(max_examples=20, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_bags_read_or_fail_with_bag_error(tmp_path_factory: pytest.TempPathFactory,
                                                 bag_files: dict[str, bytes],
                                                 data: st.DataObject) -> None:
    bag = tmp_path_factory.mktemp('fuzz') / 'bag'
    bag.mkdir()
    for name, content in bag_files.items():
        (bag / name).write_bytes(content)
    file = next(bag.glob('*.mcap'))
    raw = bytearray(file.read_bytes())
    raw = raw[:data.draw(st.integers(0, len(raw)), label='cut')]
    for _ in range(data.draw(st.integers(0, 4), label='flips')):
        if raw:
            at = data.draw(st.integers(0, len(raw) - 1))
            raw[at] = data.draw(st.integers(0, 255))
    file.write_bytes(bytes(raw))
    if data.draw(st.booleans(), label='drop metadata'):
        (bag / 'metadata.yaml').unlink()
    tracemalloc.start()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', BagWarning)
            try:
                read_run(bag)
            except BagError as exc:
                assert '\n' not in str(exc)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 200 * 2**20


# -- the writer: kill -9, a full disk -----------------------------------------------------

_WRITER = """
import sys, time
from formation_control.bag import BagWriter, TYPESTORE
clock = TYPESTORE.types['rosgraph_msgs/msg/Clock']
stamp = TYPESTORE.types['builtin_interfaces/msg/Time']
out = BagWriter(sys.argv[1], sys.argv[2]).open()
conn = out.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
for k in range(int(sys.argv[3])):
    out.write(conn, k * 10_000_000, clock(stamp(*divmod(k * 10_000_000, 10**9))))
    if k == int(sys.argv[3]) - 1:
        time.sleep(0.6)                         # past FLUSH_PERIOD_S: the next write flushes
out.write(conn, 10**9 * 3600, clock(stamp(3600, 0)))
print(out.safe_count, flush=True)
time.sleep(60)
"""


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_whose_writer_was_killed_9_is_readable(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / 'bag'
    proc = subprocess.Popen([sys.executable, '-c', _WRITER, str(bag), storage, '3000'],
                            stdout=subprocess.PIPE, text=True)
    try:
        safe = int(proc.stdout.readline())          # type: ignore[union-attr]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert safe >= 3000 and not (bag / 'metadata.yaml').exists()
    with pytest.warns(BagWarning, match='no metadata.yaml'):
        source = open_bag(bag)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', BagWarning)
        stamps = [t for _, _, t, _ in source.messages()]
    assert stamps[:3000] == [k * 10_000_000 for k in range(3000)]


def test_a_full_disk_stops_the_writer_with_one_line_and_keeps_what_is_safe(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bag = tmp_path / 'bag'
    out = BagWriter(bag).open()
    conn = out.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    clock = TYPESTORE.types['rosgraph_msgs/msg/Clock']
    stamp = TYPESTORE.types['builtin_interfaces/msg/Time']
    storage = out._writer.storage                   # type: ignore[union-attr]

    class FillingDisk:
        """The bag file on a disk that is full after 300 kB."""

        def __init__(self, bio: object) -> None:
            self.bio, self.written = bio, 0

        def write(self, data: bytes) -> int:
            self.written += len(data)
            if self.written > 300_000:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return self.bio.write(data)                # type: ignore[attr-defined]

        def __getattr__(self, name: str) -> object:
            return getattr(self.bio, name)
    monkeypatch.setattr(storage, 'bio', FillingDisk(storage.bio))
    with pytest.raises(BagWriteError) as info:
        for k in range(100_000):
            out.write(conn, k * 10_000_000, clock(stamp(*divmod(k * 10_000_000, 10**9))))
    line = str(info.value)
    assert line.startswith(f'cannot write the bag {bag}: No space left on device; ')
    assert line.endswith(f'{out.safe_count} messages are safe in it') and out.safe_count > 1000
    with pytest.raises(BagWriteError):               # every later write refused at once
        out.write(conn, 0, clock(stamp(0, 0)))
    out.close()                                      # already reported: no second error
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', BagWarning)
        run = read_run(bag)
    assert run.steps == out.safe_count
    assert np.all(np.diff(run.t) > 0)
