"""Packaging: package.xml, setup.py entry points, the ament layout and lint."""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from formation_control import ros_layout

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = 'formation_control'
NODES = ('leader_node', 'follower_node', 'plant_node', 'recorder_node')
EXEC_DEPENDS = {
    'rclpy',
    'nav_msgs',
    'geometry_msgs',
    'sensor_msgs',
    'std_msgs',
    'rosgraph_msgs',
    'visualization_msgs',
    'diagnostic_msgs',
    'python3-numpy',
    'python3-yaml',
}


def _package_xml() -> ET.Element:
    return ET.parse(ROOT / 'package.xml').getroot()


def _console_scripts(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Return setup.py's console_scripts, running setup() only up to option parsing."""
    pytest.importorskip('setuptools')  # imported first, it supplies distutils on any Python
    from distutils.core import run_setup

    monkeypatch.chdir(ROOT)
    dist = run_setup(str(ROOT / 'setup.py'), script_args=['--name'], stop_after='init')
    scripts = dist.entry_points['console_scripts']
    return {name.strip(): target.strip() for name, target in (s.split('=', 1) for s in scripts)}


def test_package_xml_is_format_3_ament_python() -> None:
    root = _package_xml()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert root.findtext('version') == '0.1.0'
    assert root.findtext('license') == 'Apache-2.0'
    assert root.find('maintainer') is not None
    assert root.findtext('export/build_type') == 'ament_python'


def test_package_xml_exec_depends() -> None:
    root = _package_xml()
    depends = {e.text for e in root.findall('exec_depend')}
    assert EXEC_DEPENDS <= depends, EXEC_DEPENDS - depends
    tests = {e.text for e in root.findall('test_depend')}
    assert {'ament_flake8', 'ament_pep257', 'python3-pytest'} <= tests


def test_setup_py_names_node_executables(monkeypatch: pytest.MonkeyPatch) -> None:
    from formation_control.ros.names import NODE_EXECUTABLES

    scripts = _console_scripts(monkeypatch)
    assert scripts['formation-control'] == f'{PACKAGE}.cli:main'
    for name in NODES:
        assert scripts[name] == f'{PACKAGE}.nodes.{name}:main'
    # setup.py keeps its own list (a build script does not import the package): the same
    assert set(scripts) - {'formation-control'} == set(NODE_EXECUTABLES)


def test_setup_py_version_matches_package_xml() -> None:
    import formation_control

    assert formation_control.__version__ == _package_xml().findtext('version')
    assert f"version='{formation_control.__version__}'" in (ROOT / 'setup.py').read_text()


def test_ros_layout_shims_and_idempotence(tmp_path: Path) -> None:
    prefix = tmp_path / 'prefix'
    first = ros_layout.install_layout(prefix, ROOT)
    assert first
    marker = prefix / 'share/ament_index/resource_index/packages' / PACKAGE
    assert marker.is_file() and marker.read_bytes() == b''
    share_xml = prefix / 'share' / PACKAGE / 'package.xml'
    assert share_xml.read_bytes() == (ROOT / 'package.xml').read_bytes()
    for name in NODES:
        shim = prefix / 'lib' / PACKAGE / name
        assert os.access(shim, os.X_OK)
        text = shim.read_text()
        assert text.startswith('#!/bin/sh\n')
        assert f'exec "{prefix.absolute() / "bin" / name}" "$@"' in text
    assert ros_layout.install_layout(prefix, ROOT) == []


def test_ros_layout_shim_execs_console_script(tmp_path: Path) -> None:
    prefix = tmp_path / 'prefix'
    (prefix / 'bin').mkdir(parents=True)
    fake = prefix / 'bin' / 'follower_node'
    fake.write_text('#!/bin/sh\necho "ran $*"\n')
    fake.chmod(0o755)
    ros_layout.install_layout(prefix, ROOT)
    out = subprocess.run(
        [str(prefix / 'lib' / PACKAGE / 'follower_node'), 'a', 'b c'],
        check=True,
        capture_output=True,
        text=True,
    )
    assert out.stdout == 'ran a b c\n'


def test_ros_layout_copies_and_prunes_config(tmp_path: Path) -> None:
    source = tmp_path / 'src'
    (source / 'config').mkdir(parents=True)
    shutil.copy(ROOT / 'package.xml', source / 'package.xml')
    (source / 'config' / 'a.yaml').write_text('a: 1\n')
    (source / 'config' / 'view.rviz').write_text('Panels: []\n')
    (source / 'config' / 'notes.txt').write_text('not installed\n')
    prefix = tmp_path / 'prefix'
    ros_layout.install_layout(prefix, source)
    config = prefix / 'share' / PACKAGE / 'config'
    assert sorted(p.name for p in config.iterdir()) == ['a.yaml', 'view.rviz']
    (source / 'config' / 'a.yaml').unlink()
    ros_layout.install_layout(prefix, source)
    assert sorted(p.name for p in config.iterdir()) == ['view.rviz']


def test_ros_layout_cli_refuses_source_without_package_xml(tmp_path: Path) -> None:
    assert ros_layout.main(['--prefix', str(tmp_path / 'p'), '--source', str(tmp_path)]) == 1


def _venv_prefix() -> Path:
    prefix = Path(sys.prefix)
    marker = prefix / 'share/ament_index/resource_index/packages' / PACKAGE
    if not marker.is_file():
        pytest.skip(
            f'not running inside the project venv: {marker} missing (run `make venv`, '
            'then `.venv/bin/python -m pytest`)'
        )
    return prefix


def test_venv_has_ament_layout() -> None:
    prefix = _venv_prefix()
    assert (prefix / 'share' / PACKAGE / 'package.xml').is_file()
    for name in NODES:
        shim = prefix / 'lib' / PACKAGE / name
        assert shim.is_file(), shim
        assert os.access(shim, os.X_OK), shim
        assert (prefix / 'bin' / name).is_file(), f'console script {name} not installed'
    assert (prefix / 'bin' / 'formation-control').is_file()


def test_venv_ament_index_finds_package() -> None:
    prefix = _venv_prefix()
    ament = pytest.importorskip('ament_index_python.packages')
    env_prefixes = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
    if str(prefix) not in env_prefixes:
        pytest.skip('AMENT_PREFIX_PATH does not name the venv (run through `make test`)')
    share = Path(ament.get_package_share_directory(PACKAGE))
    assert share.resolve() == (prefix / 'share' / PACKAGE).resolve()


def _installed_location() -> str | None:
    try:
        dist = importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        return None
    return str(dist.locate_file(''))


def test_non_editable_install_has_data_files(tmp_path: Path) -> None:
    pytest.importorskip('setuptools')
    before = _installed_location()
    src = tmp_path / 'src'
    # Copy the tree so the build does not leave build/ or *.egg-info in the repository.
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            '.git',
            '.venv',
            'out',
            'build',
            'install',
            'log',
            '*.egg-info',
            '__pycache__',
            '.hypothesis',
            '.pytest_cache',
            '.ruff_cache',
            '.mypy_cache',
        ),
    )
    prefix = tmp_path / 'prefix'
    env = dict(os.environ, PIP_NO_INDEX='1', PIP_DISABLE_PIP_VERSION_CHECK='1')
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'pip',
            'install',
            '--quiet',
            '--no-deps',
            '--no-build-isolation',
            '--no-index',
            # Without this pip uninstalls the venv's editable install of the same name.
            '--ignore-installed',
            '--prefix',
            str(prefix),
            str(src),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert _installed_location() == before, 'pip touched the running environment'
    assert (prefix / 'share/ament_index/resource_index/packages' / PACKAGE).is_file()
    assert (prefix / 'share' / PACKAGE / 'package.xml').is_file()
    for pattern in ros_layout.CONFIG_PATTERNS:
        for cfg in ROOT.glob(pattern):
            assert (prefix / 'share' / PACKAGE / 'config' / cfg.name).is_file(), cfg.name
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}'
    assert (site / 'site-packages' / PACKAGE / 'ros_layout.py').is_file()
    for name in NODES:
        assert (prefix / 'bin' / name).is_file(), name


def test_ruff_check_passes() -> None:
    ruff = Path(sys.executable).with_name('ruff')
    if not ruff.is_file():
        ruff = Path(shutil.which('ruff') or 'ruff')
    if not ruff.is_file():
        pytest.skip('ruff is not installed')
    proc = subprocess.run(
        [ruff, 'check', '--no-cache', '.'], cwd=ROOT, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
