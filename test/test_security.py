"""``run --secure KEYSTORE``: refused in one line where Fast DDS has no DDS Security."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from formation_control.ros import security
from formation_control.tools.run import options as run_options


def test_the_loaded_fast_dds_is_found_and_judged_by_its_plugins() -> None:
    """The PyPI wheels' library has no plugins (refused); a full install's may have them."""
    libraries = security.fastdds_libraries()
    assert libraries, os.environ.get('LD_LIBRARY_PATH')
    problem = security.support_problem(libraries)
    if all(not security.has_security_plugins(lib) for lib in libraries):
        assert problem is not None and 'DDS Security' in problem
    else:
        assert problem is None or 'DDS Security' in problem


def test_a_library_with_the_plugin_name_counts_as_secure(tmp_path: Path) -> None:
    secure = tmp_path / 'libfastrtps.so.9'
    # the name straddles the 1 MiB read boundary: the search must see across chunks
    secure.write_bytes(b'\0' * ((1 << 20) - 5) + security.PLUGIN_MARK + b'\0' * 10)
    plain = tmp_path / 'libfastdds.so.3'
    plain.write_bytes(b'\0' * 100)
    assert security.has_security_plugins(secure) and not security.has_security_plugins(plain)
    found = security.fastdds_libraries({'LD_LIBRARY_PATH': str(tmp_path)})
    assert set(found) == {secure.resolve(), plain.resolve()}
    assert security.support_problem([secure]) is None
    assert str(plain) in (security.support_problem([secure, plain]) or '')
    assert 'no Fast DDS library' in (security.support_problem([]) or '')


def test_keystore_must_have_enclaves(tmp_path: Path) -> None:
    assert 'not a directory' in (security.keystore_problem(tmp_path / 'none') or '')
    assert 'enclaves' in (security.keystore_problem(tmp_path) or '')
    (tmp_path / 'enclaves').mkdir()
    assert security.keystore_problem(tmp_path) is None
    env = security.security_environment(tmp_path)
    assert env == {'ROS_SECURITY_KEYSTORE': str(tmp_path.resolve()),
                   'ROS_SECURITY_ENABLE': 'true', 'ROS_SECURITY_STRATEGY': 'Enforce'}


def test_secure_option_is_parsed() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    run_options.add_arguments(parser)
    parsed = run_options.RunOptions.from_args(parser.parse_args(['--secure', '/ks']))
    assert parsed.secure == Path('/ks')


@pytest.mark.parametrize('enclaves', [False, True])
def test_run_secure_is_refused_in_one_line_before_anything_starts(tmp_path: Path,
                                                                  enclaves: bool) -> None:
    keystore = tmp_path / 'keystore'
    keystore.mkdir()
    if enclaves:
        (keystore / 'enclaves').mkdir()
    record = tmp_path / 'rec'
    env = dict(os.environ, ROS_LOG_DIR=str(tmp_path / 'log'),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out = subprocess.run([sys.executable, '-m', 'formation_control', 'run', '--secure',
                          str(keystore), '--record', str(record)],
                         capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith('formation-control run: --secure refused: ')
    if enclaves and security.support_problem(security.fastdds_libraries()) is None:
        pytest.skip('this Fast DDS has DDS Security: --secure would run')
    assert ('DDS Security' if enclaves else 'enclaves') in lines[0]
    assert not record.exists()
