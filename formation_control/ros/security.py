"""DDS Security (SROS2) for ``run --secure KEYSTORE``: is it there, and its environment.

No rclpy here: the orchestrator asks before it starts anything. Fast DDS carries its
security plugins inside its library (``builtin.PKI-DH`` authentication, ``builtin.AES-GCM-GMAC``
cryptography); a build without them (the PyPI wheels) cannot run SROS2, and nodes started
with ``ROS_SECURITY_ENABLE=true`` would fail one by one. So the library the nodes will load
is looked for on the dynamic loader's path and searched for the plugin name.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

#: The authentication plugin's name, present in every Fast DDS built with security.
PLUGIN_MARK = b'builtin.PKI-DH'
#: File names of Fast DDS's library (2.x: fastrtps, 3.x: fastdds).
LIBRARY_PREFIXES = ('libfastrtps.so', 'libfastdds.so')
_CHUNK = 1 << 20


def fastdds_libraries(env: Mapping[str, str] | None = None) -> list[Path]:
    """Fast DDS libraries on ``LD_LIBRARY_PATH`` and under each ``AMENT_PREFIX_PATH``/lib."""
    env = os.environ if env is None else env
    dirs = [d for d in env.get('LD_LIBRARY_PATH', '').split(os.pathsep) if d]
    dirs += [str(Path(p) / 'lib') for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
             if p]
    found: list[Path] = []
    for directory in dict.fromkeys(dirs):
        try:
            names = sorted(os.listdir(directory))
        except OSError:
            continue
        for name in names:
            path = (Path(directory) / name).resolve()
            if name.startswith(LIBRARY_PREFIXES) and path.is_file() and path not in found:
                found.append(path)
    return found


def has_security_plugins(library: Path) -> bool:
    """Whether ``library`` holds the DDS Security plugins (read in 1 MiB chunks)."""
    tail = b''
    with open(library, 'rb') as stream:
        while chunk := stream.read(_CHUNK):
            if PLUGIN_MARK in tail + chunk:
                return True
            tail = chunk[-len(PLUGIN_MARK):]
    return False


def support_problem(libraries: Iterable[Path]) -> str | None:
    """Why SROS2 cannot run with these libraries (None: it can)."""
    libraries = list(libraries)
    if not libraries:
        return 'no Fast DDS library found on LD_LIBRARY_PATH or AMENT_PREFIX_PATH'
    without = [lib for lib in libraries if not has_security_plugins(lib)]
    if without:
        return (f'the loaded Fast DDS ({without[0]}) is built without DDS Security (no '
                f'{PLUGIN_MARK.decode()} plugin); SROS2 needs a ROS 2 install built with it')
    return None


def keystore_problem(keystore: Path) -> str | None:
    """Why ``keystore`` is not an SROS2 keystore (None: it looks like one)."""
    if not keystore.is_dir():
        return f'{keystore}: not a directory'
    if not (keystore / 'enclaves').is_dir():
        return (f'{keystore}: no enclaves/ directory (make the keystore with '
                '`ros2 security create_keystore`)')
    return None


def security_environment(keystore: Path) -> dict[str, str]:
    """Return the variables that make every node of the run use ``keystore``, enforced."""
    return {'ROS_SECURITY_KEYSTORE': str(keystore.resolve()), 'ROS_SECURITY_ENABLE': 'true',
            'ROS_SECURITY_STRATEGY': 'Enforce'}
