"""Build script for the formation_control ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = 'formation_control'

# formation_control.ros.names.NODE_EXECUTABLES (a build script does not import the package it
# builds; test/test_packaging.py checks that the two lists are the same)
NODE_EXECUTABLES = ('leader_node', 'follower_node', 'plant_node', 'recorder_node', 'markers_node')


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
    entry_points={
        'console_scripts': [
            f'formation-control = {PACKAGE_NAME}.cli:main',
            *(f'{name} = {PACKAGE_NAME}.nodes.{name}:main' for name in NODE_EXECUTABLES),
        ],
    },
)
