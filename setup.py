"""Build script for the formation_control ament_python package."""

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.develop import develop
from setuptools.command.install_scripts import install_scripts

PACKAGE_NAME = 'formation_control'

# formation_control.ros.names.NODE_EXECUTABLES (a build script does not import the package it
# builds; test/test_packaging.py checks that the two lists are the same)
NODE_EXECUTABLES = ('leader_node', 'follower_node', 'plant_node', 'recorder_node', 'markers_node')

#: The command line, also put on PATH in an ament (colcon) install: see _cli_on_path.
CLI = 'formation-control'
CLI_SHIM = f"""#!/bin/sh
# {CLI} of a colcon (ament_python) install: setup.cfg puts the console scripts into
# lib/{PACKAGE_NAME}/, where ros2 run finds the nodes but a shell does not (setup.py).
exec "$(dirname "$(readlink -f "$0")")/../lib/{PACKAGE_NAME}/{CLI}" "$@"
"""


def _cli_on_path(scripts_dir: str) -> str | None:
    """Write ``PREFIX/bin/formation-control`` when the scripts went to ``PREFIX/lib/<pkg>``.

    That is the ament layout (setup.cfg's ``install_scripts``, which colcon passes on):
    ``ros2 run`` finds the nodes there, but PATH does not; colcon puts ``PREFIX/bin`` on
    PATH when it exists. A wheel or pip install (scripts already in ``bin/``) gets nothing.
    Return the path written, or None.
    """
    scripts = Path(scripts_dir)
    if scripts.parts[-2:] != ('lib', PACKAGE_NAME) or not (scripts / CLI).is_file():
        return None
    shim = scripts.parent.parent / 'bin' / CLI
    shim.parent.mkdir(parents=True, exist_ok=True)
    shim.write_text(CLI_SHIM)
    shim.chmod(0o755)
    return str(shim)


class InstallScripts(install_scripts):
    """``setup.py install`` (colcon build): the console scripts, and the CLI on PATH."""

    def run(self) -> None:
        """Install the scripts, then the shim (recorded with them, for uninstall)."""
        super().run()
        shim = _cli_on_path(self.install_dir)
        if shim is not None:
            self.outfiles.append(shim)


class Develop(develop):
    """``setup.py develop`` of setuptools < 80 (colcon build --symlink-install): the same."""

    def install_wrapper_scripts(self, dist: object) -> None:
        """Install the scripts into ``script_dir``, then the shim."""
        super().install_wrapper_scripts(dist)
        _cli_on_path(self.script_dir)


def _data_files() -> list[tuple[str, list[str]]]:
    """Return the ament index marker, package.xml and config files to install."""
    files = [
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE_NAME}']),
        (f'share/{PACKAGE_NAME}', ['package.xml']),
    ]
    config = sorted(glob('config/*.yaml') + glob('config/*.rviz') + glob('config/*.xml'))
    if config:
        files.append((f'share/{PACKAGE_NAME}/config', config))
    return files


setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    description='Neurodynamics- and observer-based distributed formation control (ROS 2)',
    maintainer='formation_control maintainers',
    maintainer_email='maintainers@formation-control.invalid',
    license='Apache-2.0',
    python_requires='>=3.11',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE_NAME: ['py.typed']},
    data_files=_data_files(),
    install_requires=['numpy', 'scipy', 'pyyaml', 'rosbags', 'matplotlib'],
    zip_safe=True,
    cmdclass={'install_scripts': InstallScripts, 'develop': Develop},
    entry_points={
        'console_scripts': [
            f'formation-control = {PACKAGE_NAME}.cli:main',
            *(f'{name} = {PACKAGE_NAME}.nodes.{name}:main' for name in NODE_EXECUTABLES),
        ],
    },
)
