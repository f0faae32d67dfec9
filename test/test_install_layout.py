"""Install layout: the wheel carries the ROS share files, the venv has the ROS executables.

``ros2 run``, ``ros2 launch`` and RViz find a package through the ament index marker and
``share/formation_control``; a wheel installs its data files there (under the prefix).
The wheel is built from a copy of the tree, so the repository gets no build output.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from formation_control import ros_layout

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = 'formation_control'
#: Node executables, the markers node included.
EXECUTABLES = ('leader_node', 'follower_node', 'plant_node', 'recorder_node', 'markers_node')
#: Share files a ROS user needs, relative to the install prefix.
SHARE_FILES = (
    f'share/ament_index/resource_index/packages/{PACKAGE}',
    f'share/{PACKAGE}/package.xml',
    f'share/{PACKAGE}/config/paper.yaml',
    f'share/{PACKAGE}/config/formation.rviz',
)
_COPY_IGNORE = shutil.ignore_patterns('.git', '.venv', 'out', 'build', 'install', 'log',
                                      '*.egg-info', '__pycache__', '.hypothesis',
                                      '.pytest_cache', '.ruff_cache', '.mypy_cache')


@pytest.fixture(scope='module')
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build the wheel (``pip wheel --no-deps --no-build-isolation``) from a copy."""
    pytest.importorskip('setuptools')
    tmp = tmp_path_factory.mktemp('wheel')
    source = tmp / 'src'
    shutil.copytree(ROOT, source, ignore=_COPY_IGNORE)
    env = dict(os.environ, PIP_NO_INDEX='1', PIP_DISABLE_PIP_VERSION_CHECK='1')
    proc = subprocess.run(
        [sys.executable, '-m', 'pip', 'wheel', '--quiet', '--no-deps', '--no-build-isolation',
         '--no-index', '--wheel-dir', str(tmp / 'dist'), str(source)],
        capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (built,) = (tmp / 'dist').glob(f'{PACKAGE}-*.whl')
    return built


def _data_files(wheel: Path) -> set[str]:
    """Paths of the wheel's data files, relative to the install prefix."""
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
    prefix = next(n.split('/', 1)[0] for n in names if '.data/' in n) + '/data/'
    return {n.removeprefix(prefix) for n in names if n.startswith(prefix)}


def test_wheel_has_the_ament_index_marker_and_share_files(wheel: Path) -> None:
    data = _data_files(wheel)
    missing = [f for f in SHARE_FILES if f not in data]
    assert not missing, f'not in {wheel.name}: {missing}; data files are {sorted(data)}'


def test_wheel_share_files_are_the_sources(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
        for relative, source in ((f'share/{PACKAGE}/package.xml', 'package.xml'),
                                 (f'share/{PACKAGE}/config/formation.rviz',
                                  'config/formation.rviz')):
            (name,) = [n for n in names if n.endswith('/data/' + relative)]
            assert archive.read(name) == (ROOT / source).read_bytes(), relative


def test_wheel_has_the_node_entry_points(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as archive:
        (name,) = [n for n in archive.namelist() if n.endswith('.dist-info/entry_points.txt')]
        entry_points = archive.read(name).decode()
    for executable in EXECUTABLES:
        assert f'{executable} = {PACKAGE}.nodes.{executable}:main' in entry_points, executable
    assert f'formation-control = {PACKAGE}.cli:main' in entry_points


def test_wheel_is_typed(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as archive:
        assert f'{PACKAGE}/py.typed' in archive.namelist()


def test_ros_layout_lists_every_node_executable() -> None:
    assert set(EXECUTABLES) <= set(ros_layout.NODE_EXECUTABLES)


def test_venv_lib_has_the_node_executables() -> None:
    prefix = Path(sys.prefix)
    if not (prefix / 'share/ament_index/resource_index/packages' / PACKAGE).is_file():
        pytest.skip(f'not running inside the project venv ({prefix}); run `make venv`')
    for executable in EXECUTABLES:
        path = prefix / 'lib' / PACKAGE / executable
        assert path.is_file() and os.access(path, os.X_OK), path
        assert (prefix / 'bin' / executable).is_file(), f'console script {executable}'
    for relative in SHARE_FILES:
        assert (prefix / relative).is_file(), relative


def test_wheel_does_not_carry_the_colcon_cli_shim(wheel: Path) -> None:
    # pip makes bin/formation-control from the entry point; a data file there would clash
    assert 'bin/formation-control' not in _data_files(wheel)


def test_colcon_style_install_puts_formation_control_on_path(tmp_path: Path) -> None:
    """``setup.py install`` as colcon's ament_python build runs it (setuptools, no network).

    colcon passes setup.cfg's ``install_scripts`` (``$base/lib/formation_control``), so the
    console scripts land where ``ros2 run`` looks; colcon then puts ``PREFIX/bin`` on PATH
    when it exists, which is where setup.py puts a shim for ``formation-control``.
    """
    pytest.importorskip('setuptools')
    source = tmp_path / 'src'
    shutil.copytree(ROOT, source, ignore=_COPY_IGNORE)
    build, prefix = tmp_path / 'build', tmp_path / 'install'
    build.mkdir()
    env = dict(os.environ, PIP_NO_INDEX='1')
    proc = subprocess.run(
        [sys.executable, '-W', 'ignore', 'setup.py', 'egg_info', '--egg-base', str(build),
         'build', '--build-base', str(build / 'build'), 'install', '--prefix', str(prefix),
         '--record', str(build / 'install.log'), '--install-scripts',
         f'$base/lib/{PACKAGE}', '--single-version-externally-managed', 'install_data'],
        cwd=source, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for executable in (*EXECUTABLES, 'formation-control'):
        assert (prefix / 'lib' / PACKAGE / executable).is_file(), executable
    shim = prefix / 'bin' / 'formation-control'
    assert shim.is_file() and os.access(shim, os.X_OK), sorted(p.name for p in prefix.iterdir())
    assert str(shim) in (build / 'install.log').read_text().split()    # uninstalled with it
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}'
    run = subprocess.run([str(shim), '--help'], capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, PYTHONPATH=str(site / 'site-packages')))
    assert run.returncode == 0 and 'usage: formation-control' in run.stdout, run
    # through a symlink too (e.g. from ~/bin)
    link = tmp_path / 'formation-control'
    link.symlink_to(shim)
    assert subprocess.run([str(link), '--help'], capture_output=True, timeout=60,
                          env=dict(os.environ, PYTHONPATH=str(site / 'site-packages'))
                          ).returncode == 0
