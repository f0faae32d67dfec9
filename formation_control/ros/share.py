"""Where the package's data files are: the source tree, or the installed share directory.

``config/`` holds the paper scenario (the default of every ``--config``) and the Fast DDS
profile the runs use on one host. A source checkout (editable install) reads them from the
repository; an installed package (wheel, colcon) from ``share/formation_control/config``
under its prefix or under the ament index. Importable without rclpy.
"""

from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = 'formation_control'
#: The scenario every command uses without ``--config``.
PAPER_SCENARIO = 'paper.yaml'
#: Fast DDS timing profile of the localhost runs (``FASTRTPS_DEFAULT_PROFILES_FILE``).
FASTDDS_PROFILE = 'fastdds_localhost.xml'

_SOURCE_CONFIG = Path(__file__).resolve().parent.parent.parent / 'config'


def config_file(name: str) -> Path | None:
    """Return ``config/<name>`` from the source tree or an installed share dir, or None."""
    for directory in (_SOURCE_CONFIG, Path(sys.prefix) / 'share' / PACKAGE / 'config'):
        if (directory / name).is_file():
            return directory / name
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = Path(get_package_share_directory(PACKAGE)) / 'config' / name
    except Exception:  # no ament index, or the package is not in it  # noqa: BLE001
        return None
    return installed if installed.is_file() else None


def default_config() -> Path:
    """Return the paper scenario (its installed path even if missing: the error names it)."""
    return config_file(PAPER_SCENARIO) or (
        Path(sys.prefix) / 'share' / PACKAGE / 'config' / PAPER_SCENARIO)
