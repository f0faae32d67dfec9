"""Every bad input of docs/bad-input.md, run as a user would, under a memory limit.

Each case runs ``formation-control`` in a child process whose address space is limited to
:data:`AS_LIMIT` (``RLIMIT_AS``, like ``ulimit -v``), so that a regression that allocates
without bound fails here instead of eating the machine, and within :data:`TIMEOUT_S`. A
case passes when the exit status is the expected one, nothing prints a traceback, a
refusal is one line on stderr, and that line says what the table says. With
``WRITE_BAD_INPUT_DOC=1`` the test rewrites docs/bad-input.md from what the cases print;
without it, it checks that the table lists every case.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import re
import resource
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from formation_control.bag import BagWriter, write_run
from formation_control.bag.writer import TYPESTORE
from formation_control.core import engine
from formation_control.core.params import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config' / 'paper.yaml'
PAPER_TEXT = PAPER.read_text()
DOC = ROOT / 'docs' / 'bad-input.md'
AS_LIMIT = 2 * 2**30
TIMEOUT_S = 120.0
FSIZE_LIMIT = 2**20

pytestmark = pytest.mark.slow


def _laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]']
    for i in range(1, levels):
        lines.append(f'a{i}: &a{i} [' + ', '.join([f'*a{i - 1}'] * 9) + ']')
    return '\n'.join(lines) + '\n'


def _scenario(old: str, new: str) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        path = tmp / 'scenario.yaml'
        assert old in PAPER_TEXT
        path.write_text(PAPER_TEXT.replace(old, new, 1))
        return ['simulate', '--config', str(path), '--out', str(tmp / 'out')]
    return setup


def _file(content: bytes | str, command: str = 'simulate') -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        path = tmp / 'scenario.yaml'
        if isinstance(content, str):
            path.write_text(content)
        else:
            path.write_bytes(content)
        return [command, '--config', str(path), '--out', str(tmp / 'out')]
    return setup


def _big_file(size: int) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        path = tmp / 'scenario.yaml'
        with path.open('w') as out:
            out.write(PAPER_TEXT + 'junk: [')
            out.write('1, ' * (size // 3) + '1]\n')
        return ['simulate', '--config', str(path), '--out', str(tmp / 'out')]
    return setup


def _args(*argv: str) -> Callable[[Path], list[str]]:
    return lambda tmp: [a.replace('{tmp}', str(tmp)) for a in argv]


# -- bags ---------------------------------------------------------------------------------

def _small_run() -> object:
    scn = load_scenario(PAPER)
    return engine.run(scn.replace(scenario=dataclasses.replace(scn.scenario, duration=0.5)))


def _bag(damage: Callable[[Path], None] | None = None, storage: str = 'mcap',
         command: str = 'report') -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        bag = write_run(tmp / 'bag', _small_run(), storage)   # type: ignore[arg-type]
        if damage is not None:
            damage(bag)
        if command == 'reindex':
            return ['bag', 'reindex', str(bag)]
        return ['report', str(bag), '--out', str(tmp / 'out')]
    return setup


def _mcap(bag: Path) -> Path:
    return next(bag.glob('*.mcap'))


def _truncate(fraction: float) -> Callable[[Path], None]:
    def damage(bag: Path) -> None:
        file = _mcap(bag)
        os.truncate(file, int(file.stat().st_size * fraction))
    return damage


def _rewrite(change: Callable[[str, int, object], object]) -> Callable[[Path], None]:
    """Rewrite a bag message by message; ``change`` returns a message, bytes, or None."""
    def damage(bag: Path) -> None:
        from rosbags.rosbag2 import Reader

        src = bag.with_name('src')
        bag.rename(src)
        with Reader(src) as reader, BagWriter(bag) as out:
            types = {c.topic: c.msgtype for c in reader.connections}
            for conn, stamp, data in reader.messages():
                msg = TYPESTORE.deserialize_cdr(data, conn.msgtype)
                edited = change(conn.topic, stamp, msg)
                if edited is None:
                    continue
                topic = conn.topic
                if isinstance(edited, tuple):
                    topic, msgtype, edited = edited
                    types[topic] = msgtype
                out.add_topic(topic, types[topic])
                if isinstance(edited, bytes):
                    out.write_raw(topic, stamp, edited)
                else:
                    out.write(topic, stamp, edited)
    return damage


def _far_stamp(topic: str, stamp: int, msg: object) -> object:
    if topic == '/robot_1/cmd_vel' and stamp == 0:
        msg.header.stamp.sec = 2**31 - 1           # type: ignore[attr-defined]
    return msg


def _garbage_message(topic: str, stamp: int, msg: object) -> object:
    if topic == '/robot_2/pose' and stamp == 10_000_000:
        return b'\x00\x01\x00\x00' + b'\xff' * 5
    return msg


def _scenario_text(text: str) -> Callable[[str, int, object], object]:
    def change(topic: str, stamp: int, msg: object) -> object:
        if topic == '/formation/scenario':
            return TYPESTORE.types['std_msgs/msg/String'](text)
        return msg
    return change


def _wrong_type(topic: str, stamp: int, msg: object) -> object:
    if topic == '/robot_3/pose':
        return ('/robot_3/pose', 'std_msgs/msg/String',
                TYPESTORE.types['std_msgs/msg/String']('not a pose'))
    return msg


_KILLED_WRITER = """
import sys, time
from rosbags.rosbag2 import Reader
from formation_control.bag import BagWriter
with Reader(sys.argv[1]) as reader:
    out = BagWriter(sys.argv[2]).open()
    for conn in reader.connections:
        out.add_topic(conn.topic, conn.msgtype)
    for conn, stamp, data in reader.messages():
        out.write_raw(conn.topic, stamp, data)
    time.sleep(0.6)
    out.write_raw(conn.topic, stamp + 1, data)  # newer, past FLUSH_PERIOD_S: all on disk
print('written', flush=True)
time.sleep(60)
"""


def _killed_writer(tmp: Path) -> list[str]:
    """Make a bag whose writer got SIGKILL: no metadata.yaml, no MCAP summary."""
    src = write_run(tmp / 'src', _small_run())     # type: ignore[arg-type]
    proc = subprocess.Popen([sys.executable, '-c', _KILLED_WRITER, str(src), str(tmp / 'bag')],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == 'written\n'
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    return ['report', str(tmp / 'bag'), '--out', str(tmp / 'out')]


def _partial_bag(tmp: Path) -> list[str]:
    """Make the bag of a ``simulate`` stopped by a file-size limit (a full disk)."""
    argv = [sys.executable, '-m', 'formation_control', 'simulate', '--duration', '5', '--out',
            str(tmp / 'run')]
    done = subprocess.run(argv, preexec_fn=_limits(fsize=True), capture_output=True, text=True,
                          timeout=TIMEOUT_S, check=False)
    assert done.returncode == 1, done.stderr
    return ['report', str(tmp / 'run' / 'bag'), '--out', str(tmp / 'out')]


def _many_followers(tmp: Path) -> list[str]:
    scn = load_scenario(PAPER).to_dict()
    scn['followers'] = [copy.deepcopy(f) for f in scn['followers'] * 334]   # 1002, no alias
    import yaml
    path = tmp / 'team.yaml'
    path.write_text(yaml.safe_dump(scn))
    return ['simulate', '--config', str(path), '--out', str(tmp / 'out')]


@dataclasses.dataclass(frozen=True)
class Case:
    """One bad input: what it is, how to make it, what must come out."""

    name: str
    kind: str
    what: str
    setup: Callable[[Path], list[str]]
    status: int
    says: str                       # in the line printed
    fsize: bool = False             # run under the file-size limit too


def _cases() -> list[Case]:
    c = Case
    return [
        # -- config files
        c('laughs', 'config', 'billion-laughs YAML (aliases in scenario.name)',
          _file(_laughs() + PAPER_TEXT.replace('name: paper', 'name: *a8')), 2,
          'YAML aliases are not accepted'),
        c('alias', 'config', 'one alias', _scenario('  speed: 1.0', '  speed: &s 1.0\n  x: *s'),
          2, 'YAML aliases are not accepted'),
        c('big-list', 'config', '50 MB list under an unknown key', _big_file(50 * 2**20), 2,
          'file larger than the 8388608 bytes accepted'),
        c('long-string', 'config', '5 MB string as scenario.name',
          _scenario('name: paper', 'name: ' + 'x' * 5 * 2**20), 2,
          'scenario.name: a string of 5242880 characters, more than the 4096 accepted'),
        c('binary', 'config', 'a binary file', _file(b'\x89PNG\r\n\x1a\n' + bytes(range(256))),
          2, 'not UTF-8 text (byte 0x89 at offset 0)'),
        c('latin1', 'config', 'Latin-1 text', _file('scenario:\n  name: caf\xe9\n'.encode(
            'latin-1')), 2, 'not UTF-8 text'),
        c('nul', 'config', 'a NUL byte', _file('scenario: \x00\n'), 2,
          'unacceptable character #x0000'),
        c('duplicate', 'config', 'a key given twice',
          _scenario('  duration: 30.0', '  duration: 30.0\n  duration: 5.0'), 2,
          "duplicate key 'duration'"),
        c('deep', 'config', '100000 nested lists', _file('[' * 100_000 + ']' * 100_000), 2,
          'nesting depth'),
        c('nested-40', 'config', '40 nested lists under a key',
          _scenario('  seed: 1', '  seed: ' + '[' * 40 + ']' * 40), 2,
          'YAML nested deeper than 32 levels'),
        c('bigint', 'config', 'an integer of 100000 digits',
          _scenario('duration: 30.0', 'duration: ' + '9' * 100_000), 2,
          'Exceeds the limit (4300 digits)'),
        c('invalid', 'config', 'unclosed flow sequence', _file('scenario: [1, 2\n'), 2,
          'not valid YAML'),
        c('tab', 'config', 'a tab as indentation', _file('scenario:\n\tname: x\n'), 2,
          'not valid YAML'),
        c('empty', 'config', 'an empty file', _file(''), 2, 'expected a mapping, got NoneType'),
        c('list', 'config', 'a list at the top level', _file('[1, 2]\n'), 2,
          '(top level): expected a mapping, got list'),
        c('unknown-key', 'config', 'an unknown key',
          _scenario('  seed: 1', '  seed: 1\n  sede: 2'), 2, 'scenario.sede: unknown key'),
        c('huge-key', 'config', 'a 1000-character unknown key',
          _scenario('  seed: 1', '  seed: 1\n  ' + 'k' * 1000 + ': 2'), 2, "'...: unknown key"),
        c('duration-1e6', 'config', 'duration: 1.0e+6',
          _scenario('duration: 30.0', 'duration: 1.0e+6'), 2,
          'scenario.duration: must be in [control_period, 86400.0] s, got 1000000.0'),
        c('duration-inf', 'config', 'duration: .inf',
          _scenario('duration: 30.0', 'duration: .inf'), 2, 'scenario.duration: must be finite'),
        c('duration-nan', 'config', 'duration: .nan',
          _scenario('duration: 30.0', 'duration: .nan'), 2, 'scenario.duration: must be finite'),
        c('duration-string', 'config', 'duration: "30"',
          _scenario('duration: 30.0', 'duration: "30"'), 2,
          "scenario.duration: expected a number, got str '30'"),
        c('period-1e-9', 'config', 'control_period: 1e-9',
          _scenario('control_period: 0.01', 'control_period: 1.0e-9'), 2,
          'scenario.control_period: must be in [0.0001, 1.0] s'),
        c('period-negative', 'config', 'control_period: -0.01',
          _scenario('control_period: 0.01', 'control_period: -0.01'), 2,
          'scenario.control_period: must be positive'),
        c('substeps', 'config', 'plant_substeps: 1000000',
          _scenario('plant_substeps: 10', 'plant_substeps: 1000000'), 2,
          'scenario.plant_substeps: must be <= 1000'),
        c('steps', 'config', 'a day at 10 kHz (8.6e8 steps)',
          _scenario('  duration: 30.0          # [s]\n  control_period: 0.01',
                    '  duration: 86400.0\n  control_period: 0.0001'), 2,
          'more than the 10000000 supported'),
        c('followers', 'config', '1002 followers', _many_followers, 2,
          'followers: expected a list of 1 to 1000 followers'),
        c('missing', 'config', 'no such file', _args('simulate', '--config', '{tmp}/nope.yaml',
                                                     '--out', '{tmp}/out'), 2,
          'cannot read: No such file or directory'),
        c('dev-zero', 'config', '--config /dev/zero', _args('simulate', '--config', '/dev/zero',
                                                            '--out', '{tmp}/out'), 2,
          '/dev/zero: not a regular file'),
        c('directory', 'config', '--config a directory',
          _args('simulate', '--config', '{tmp}', '--out', '{tmp}/out'), 2,
          'cannot read: Is a directory'),
        c('faults-laughs', 'config', 'billion-laughs fault file (run --faults)',
          lambda tmp: (tmp.joinpath('f.yaml').write_text(_laughs()),
                       ['run', '--faults', str(tmp / 'f.yaml'), '--single-process'])[1], 2,
          'YAML aliases are not accepted'),
        # -- command-line options
        c('cli-duration-1e9', 'option', 'simulate --duration 1e9',
          _args('simulate', '--duration', '1e9', '--out', '{tmp}/out'), 2,
          'scenario.duration: must be in [control_period, 86400.0] s, got 1000000000.0'),
        c('cli-duration-inf', 'option', 'simulate --duration inf',
          _args('simulate', '--duration', 'inf', '--out', '{tmp}/out'), 2,
          '--duration: must be finite, got inf'),
        c('cli-duration-nan', 'option', 'simulate --duration nan',
          _args('simulate', '--duration', 'nan', '--out', '{tmp}/out'), 2,
          '--duration: must be finite, got nan'),
        c('cli-duration-negative', 'option', 'simulate --duration -1',
          _args('simulate', '--duration=-1', '--out', '{tmp}/out'), 2,
          '--duration: must be positive, got -1.0'),
        c('run-duration-inf', 'option', 'run --duration inf',
          _args('run', '--duration', 'inf'), 2, '--duration: must be finite, got inf'),
        c('run-duration-1e9', 'option', 'run --duration 1e9 --single-process',
          _args('run', '--duration', '1e9', '--single-process'), 2,
          'scenario.duration: must be in [control_period, 86400.0] s'),
        c('graph-timeout', 'option', 'run --graph-timeout 1e12',
          _args('run', '--graph-timeout', '1e12'), 2, '--graph-timeout: must be <= 86400.0'),
        c('domain-id', 'option', 'run --domain-id 300', _args('run', '--domain-id', '300'), 2,
          '--domain-id: must be in 0..'),
        c('leader-silence', 'option', 'run --leader-silence 5:inf',
          _args('run', '--leader-silence', '5:inf'), 2, '--leader-silence: expected 0 <= START'),
        c('noise-std', 'option', 'compare --noise-std inf',
          _args('compare', '--noise-std', 'inf', '--out', '{tmp}/out'), 2,
          '--noise-std: must be finite'),
        c('scenario-new', 'option', 'scenario new --followers 5000',
          _args('scenario', 'new', '--followers', '5000', '--graph', 'ring', '--formation',
                'line', '--out', '{tmp}/s.yaml'), 2, '--followers: must be in 1..1000'),
        c('replay-rate', 'option', 'replay --rate 1e-9',
          _args('replay', '{tmp}', '--rate', '1e-9'), 2, '--rate: must be in [0.001, 1000.0]'),
        c('replay-min-subscribers', 'option', 'replay --min-subscribers 5000',
          _args('replay', '{tmp}', '--min-subscribers', '5000'), 2,
          '--min-subscribers: must be in 1..1000, got 5000'),
        c('run-secure', 'option', 'run --secure on a directory with no enclaves/',
          _args('run', '--secure', '{tmp}'), 2, 'no enclaves/ directory'),
        c('out-file', 'option', 'simulate --out under a file',
          _args('simulate', '--duration', '0.1', '--out', '/dev/null/x'), 1,
          'Not a directory'),
        # -- bags
        c('bag-truncated', 'bag', 'an MCAP bag cut at 60 %', _bag(_truncate(0.6)), 0,
          'damaged or truncated'),
        c('bag-truncated-header', 'bag', 'an MCAP bag cut to 5 bytes', _bag(_truncate(5e-7)), 2,
          'not a readable MCAP file'),
        c('bag-garbage-mcap', 'bag', 'an MCAP file of random bytes',
          _bag(lambda bag: _mcap(bag).write_bytes(os.urandom(4096))), 2,
          'not a readable MCAP file'),
        c('bag-sqlite-corrupt', 'bag', 'a sqlite3 bag with 8 KiB overwritten',
          _bag(lambda bag: _overwrite(next(bag.glob('*.db3'))), 'sqlite3'), 2,
          'database disk image is malformed'),
        c('bag-metadata-binary', 'bag', 'metadata.yaml of random bytes',
          _bag(lambda bag: (bag / 'metadata.yaml').write_bytes(b'\xff' + os.urandom(3000))), 2,
          'metadata.yaml: not UTF-8 text'),
        c('bag-metadata-yaml', 'bag', 'metadata.yaml not YAML',
          _bag(lambda bag: (bag / 'metadata.yaml').write_text('a: [1\n')), 2,
          'metadata.yaml: not valid YAML'),
        c('bag-metadata-other', 'bag', 'metadata.yaml of something else',
          _bag(lambda bag: (bag / 'metadata.yaml').write_text('a: 1\n')), 2,
          'not rosbag2 metadata'),
        c('bag-metadata-laughs', 'bag', 'billion-laughs metadata.yaml',
          _bag(lambda bag: (bag / 'metadata.yaml').write_text(_laughs())), 2,
          'YAML aliases are not accepted'),
        c('bag-no-metadata', 'bag', 'no metadata.yaml (MCAP)',
          _bag(lambda bag: (bag / 'metadata.yaml').unlink()), 0, 'no metadata.yaml'),
        c('bag-no-metadata-sqlite', 'bag', 'no metadata.yaml (sqlite3)',
          _bag(lambda bag: (bag / 'metadata.yaml').unlink(), 'sqlite3'), 0, 'no metadata.yaml'),
        c('bag-not-a-bag', 'bag', 'report on a directory that is no bag',
          _args('report', '{tmp}', '--out', '{tmp}/out'), 2, 'not a rosbag2 bag'),
        c('bag-missing', 'bag', 'report on no directory',
          _args('report', '{tmp}/nope', '--out', '{tmp}/out'), 2, 'no such bag directory'),
        c('bag-reindex', 'bag', 'bag reindex of a truncated MCAP bag',
          _bag(_truncate(0.6), command='reindex'), 0, 'reindexed'),
        c('bag-reindex-garbage', 'bag', 'bag reindex of random bytes',
          _bag(lambda bag: _mcap(bag).write_bytes(os.urandom(4096)), command='reindex'), 2,
          'not a readable MCAP file'),
        # -- messages (in a bag)
        c('msg-far-stamp', 'message', 'a stamp in 2038 (one cmd_vel)', _bag(_rewrite(_far_stamp)),
          0, "1 messages stamped outside the run's 51 steps ignored"),
        c('msg-garbage', 'message', 'a pose of 9 garbage bytes', _bag(_rewrite(_garbage_message)),
          0, '1 messages that do not decode ignored'),
        c('msg-scenario-laughs', 'message', 'billion laughs on /formation/scenario',
          _bag(_rewrite(_scenario_text(_laughs()))), 2,
          'no usable /formation/scenario in the bag, the metrics need it'),
        c('msg-scenario-period', 'message', 'control_period 1e-9 on /formation/scenario',
          _bag(_rewrite(_scenario_text('scenario: {duration: 1.0e+9, control_period: 1.0e-9}'))),
          2, 'no usable /formation/scenario in the bag, the metrics need it'),
        c('msg-wrong-type', 'message', 'a String on /robot_3/pose', _bag(_rewrite(_wrong_type)), 0,
          "ignoring topic '/robot_3/pose': type 'std_msgs/msg/String'"),
        # -- signals and disk
        c('signal-kill-writer', 'signal', 'report of a bag whose writer got SIGKILL',
          _killed_writer, 0, 'no metadata.yaml (recorder killed?)'),
        c('disk-full', 'disk', 'simulate with a 1 MiB file-size limit (ulimit -f)',
          _args('simulate', '--duration', '5', '--out', '{tmp}/out'), 1,
          'cannot write the bag', fsize=True),
        c('disk-partial-bag', 'disk', 'report of the bag a full disk cut', _partial_bag, 0,
          'recovered'),
    ]


def _overwrite(file: Path) -> None:
    with file.open('r+b') as out:
        out.seek(1024)
        out.write(os.urandom(8192))


def _limits(fsize: bool = False) -> Callable[[], None]:
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))
        if fsize:
            resource.setrlimit(resource.RLIMIT_FSIZE, (FSIZE_LIMIT, FSIZE_LIMIT))
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG, not a kill
    return preexec


CASES = _cases()
PROGRESS = re.compile(r'^\s*\S+ \[[#.]+\]\s+\d+%$')
_RESULTS: dict[str, tuple[int, str]] = {}


def _printed_line(status: int, stderr: str) -> str:
    lines = _lines(stderr)
    if status != 0:
        return lines[-1] if lines else ''
    warned = [x for x in lines if 'warning:' in x]
    return ' / '.join(warned) if warned else (lines[-1] if lines else '')


def _lines(stderr: str) -> list[str]:
    """Return the lines of stderr but the progress bar's (``simulate [###...]  40%``)."""
    return [x for x in stderr.splitlines() if x.strip() and not PROGRESS.match(x)]


@pytest.mark.parametrize('case', CASES, ids=[c.name for c in CASES])
def test_bad_input(case: Case, tmp_path: Path) -> None:
    argv = case.setup(tmp_path)
    env = {**os.environ, 'ROS_DOMAIN_ID': '0'}
    if argv[0] == 'run':
        from dds_support import next_domain_id
        env['ROS_DOMAIN_ID'] = str(next_domain_id())
    done = subprocess.run([sys.executable, '-m', 'formation_control', *argv], env=env,
                          preexec_fn=_limits(case.fsize), capture_output=True, text=True,
                          timeout=TIMEOUT_S, check=False, cwd=tmp_path)
    output = done.stdout + done.stderr
    assert 'Traceback' not in output, output[-3000:]
    assert 'MemoryError' not in output, output[-3000:]
    errors = [x for x in _lines(done.stderr) if 'warning:' not in x]
    if case.status != 0:
        assert len(errors) == 1, done.stderr[-3000:]      # one line (after any warning)
    line = _printed_line(done.returncode, done.stderr)
    if 'reindexed' in case.says:
        line = done.stdout.strip().splitlines()[-1]
    assert done.returncode == case.status, output[-3000:]
    assert case.says in line, line
    _RESULTS[case.name] = (done.returncode, line.replace(str(tmp_path), '$TMP'))


def test_the_table_lists_every_case() -> None:
    """docs/bad-input.md has a row per case (rewritten with WRITE_BAD_INPUT_DOC=1)."""
    if os.environ.get('WRITE_BAD_INPUT_DOC') and len(_RESULTS) == len(CASES):
        DOC.write_text(_table())
    text = DOC.read_text()
    missing = [c.name for c in CASES if f'| `{c.name}` |' not in text]
    assert not missing, f'docs/bad-input.md lacks {missing}; rerun with WRITE_BAD_INPUT_DOC=1'
    assert len(CASES) >= 40


def _table() -> str:
    rows = []
    for c in CASES:
        status, line = _RESULTS[c.name]
        line = line.replace('|', '\\|')
        rows.append(f'| `{c.name}` | {c.kind} | {c.what} | {status} | `{line}` |')
    return HEADER + '\n'.join(rows) + '\n'


HEADER = f"""# Bad input: what each one gets

Every case below is run by `test/test_bad_input_table.py` (marked slow): `formation-control`
in a child process limited to {AS_LIMIT // 2**30} GiB of address space (`RLIMIT_AS`, as
`ulimit -v`) and {TIMEOUT_S:.0f} s, so that a regression fails there instead of eating the
machine. A case passes when the exit status is the one below, nothing prints a traceback, a
refusal is exactly one line on stderr, and the line says what the table says. Exit status 2
is a refused input (a config error or a bad bag), 1 a run that could not finish (a full
disk), 0 a bag read in spite of the damage (the line is the warning). `$TMP` is the case's
temporary directory. Regenerate with
`WRITE_BAD_INPUT_DOC=1 .venv/bin/python -m pytest -q test/test_bad_input_table.py`.

Limits (`formation_control/core/config.py`, `core/limits.py`): YAML files and texts up to
8 MiB, UTF-8 only, no aliases, no key twice, at most 32 levels deep, strings up to 4096
characters; control period in [1e-4, 1] s, duration up to one day, at most 10^7 steps,
steps x followers x 216 bytes within half the available memory, at most 1000 followers,
and for `run` without `--single-process` no more node processes (80 MiB each) than the
available memory holds. Bags (`bag/source.py`, `bag/reader.py`): arrays sized from the
scenario, the custom metadata or the message count, never from a stamp; a truncated MCAP
file is read to its last complete chunk. Messages over DDS are checked by `core/inputs.py`
(test_faults_messages.py); SIGINT/SIGTERM at any moment by test_faults_signals.py.

| case | kind | input | exit | the line printed |
|------|------|-------|------|------------------|
"""
