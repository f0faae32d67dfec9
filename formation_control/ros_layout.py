"""Lay out the files ``ros2 run`` needs in a prefix that pip installed into.

``pip install -e .`` does not install ``data_files`` and ignores ``setup.cfg``'s
``script_dir``, so an editable install into a virtual environment lacks the ament
index marker, ``share/formation_control/package.xml`` and the node executables
under ``lib/formation_control/``. This module writes them::

    python -m formation_control.ros_layout --prefix .venv

It installs, under PREFIX:

* ``share/ament_index/resource_index/packages/formation_control`` (empty marker),
* ``share/formation_control/package.xml`` and ``share/formation_control/config/*``
  (config files no longer in the source tree are removed),
* ``lib/formation_control/<node>``: ``#!/bin/sh`` shims that ``exec`` the console
  script ``PREFIX/bin/<node>`` which pip generated.

Running it again changes nothing that is already up to date (idempotent).
"""

from __future__ import annotations

import argparse
import os
import stat
import sys
from collections.abc import Sequence
from pathlib import Path

from formation_control.ros.names import NODE_EXECUTABLES

PACKAGE_NAME = 'formation_control'
__all__ = ['CONFIG_PATTERNS', 'NODE_EXECUTABLES', 'install_layout', 'main']

#: Glob patterns (relative to the source tree) of files installed to share/<pkg>/config.
CONFIG_PATTERNS: tuple[str, ...] = ('config/*.yaml', 'config/*.rviz', 'config/*.xml')


def default_source() -> Path:
    """Return the source tree holding ``package.xml`` (the repository root)."""
    return Path(__file__).resolve().parent.parent


def shim_text(prefix: Path, name: str) -> str:
    """Return the text of the shell shim for executable ``name`` under ``prefix``."""
    target = prefix / 'bin' / name
    return f'#!/bin/sh\nexec "{target}" "$@"\n'


def _write_if_changed(path: Path, data: bytes, mode: int | None = None) -> bool:
    """Write ``data`` to ``path`` unless it already holds it; return whether it wrote."""
    path.parent.mkdir(parents=True, exist_ok=True)
    changed = not path.is_file() or path.read_bytes() != data
    if changed:
        tmp = path.with_name(f'.{path.name}.tmp')
        tmp.write_bytes(data)
        os.replace(tmp, path)
    if mode is not None and stat.S_IMODE(path.stat().st_mode) != mode:
        path.chmod(mode)
        changed = True
    return changed


def install_layout(prefix: Path, source: Path | None = None) -> list[Path]:
    """Install the ament index marker, share files and node shims into ``prefix``.

    Return the paths that were created or updated (empty when all were current).
    Raise FileNotFoundError when ``source`` has no ``package.xml``.
    """
    prefix = Path(prefix).absolute()
    source = Path(source) if source is not None else default_source()
    package_xml = source / 'package.xml'
    if not package_xml.is_file():
        raise FileNotFoundError(f'no package.xml in source tree {source}')

    changed: list[Path] = []

    def put(path: Path, data: bytes, mode: int | None = None) -> None:
        if _write_if_changed(path, data, mode):
            changed.append(path)

    put(prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE_NAME, b'')

    share = prefix / 'share' / PACKAGE_NAME
    put(share / 'package.xml', package_xml.read_bytes())
    wanted: set[str] = set()
    for pattern in CONFIG_PATTERNS:
        for src in sorted(source.glob(pattern)):
            if src.is_file():
                wanted.add(src.name)
                put(share / 'config' / src.name, src.read_bytes())
    config_dir = share / 'config'
    if config_dir.is_dir():
        for stale in sorted(config_dir.iterdir()):
            if stale.is_file() and stale.name not in wanted:
                stale.unlink()
                changed.append(stale)

    lib = prefix / 'lib' / PACKAGE_NAME
    for name in NODE_EXECUTABLES:
        put(lib / name, shim_text(prefix, name).encode(), 0o755)
    return changed


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse the command line."""
    parser = argparse.ArgumentParser(
        prog='python -m formation_control.ros_layout',
        description='Install the ament index marker, share/ files and lib/ node shims '
        'that `ros2 run` needs into a prefix populated by `pip install -e`.',
    )
    parser.add_argument(
        '--prefix',
        type=Path,
        default=Path(sys.prefix),
        help='install prefix, e.g. the virtual environment (default: %(default)s)',
    )
    parser.add_argument(
        '--source',
        type=Path,
        default=None,
        help='source tree holding package.xml and config/ (default: the repository root)',
    )
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line interface; return the exit status."""
    args = _parse_args(argv)
    try:
        changed = install_layout(args.prefix, args.source)
    except (FileNotFoundError, OSError) as exc:
        print(f'ros_layout: error: {exc}', file=sys.stderr)
        return 1
    prefix = args.prefix.absolute()
    for name in NODE_EXECUTABLES:
        if not (prefix / 'bin' / name).exists():
            print(
                f'ros_layout: warning: {prefix / "bin" / name} does not exist yet '
                '(run `pip install -e .` first)',
                file=sys.stderr,
            )
    print(f'ros_layout: {len(changed)} file(s) updated under {prefix}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
