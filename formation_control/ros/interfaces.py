"""Message types by name: their Python classes (rclpy) and definitions (the bag typestore).

A recorder or a replay meets any type the ROS graph or a bag names: :func:`message_class`
imports its Python class, :func:`ensure_message_type` makes its definition known to the
``rosbags`` typestore the bags are written with (a type outside ROS 2 Jazzy's common
interfaces is read from ``share/<pkg>/msg/<Name>.msg`` under ``AMENT_PREFIX_PATH``).
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from rosbags.typesys import get_types_from_msg

from formation_control.bag import TYPESTORE, normalise_msgtype

_PRIMITIVE_NODETYPE = 1     # rosbags Nodetype.BASE
_NAME_NODETYPE = 2          # rosbags Nodetype.NAME


def message_class(msgtype: str) -> type:
    """Return the Python class of a message type ``pkg/msg/Name`` (or ``pkg/Name``)."""
    parts = msgtype.split('/')
    package, name = parts[0], parts[-1]
    cls: type = getattr(importlib.import_module(f'{package}.msg'), name)
    return cls


def interface_prefixes() -> list[Path]:
    """Install prefixes where message definitions are looked up, in search order."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    unique: list[Path] = []
    for prefix in prefixes:
        if prefix not in unique:
            unique.append(prefix)
    return unique


def _referenced_names(node: Any) -> Iterable[str]:
    """Message type names referenced by one parsed rosbags field type."""
    kind, detail = node
    if int(kind) == _NAME_NODETYPE:
        yield detail
    elif int(kind) != _PRIMITIVE_NODETYPE:         # array / sequence of something
        yield from _referenced_names(detail[0])


def ensure_message_type(msgtype: str, prefixes: Sequence[Path] | None = None) -> None:
    """Make ``msgtype`` (and what it uses) known to :data:`formation_control.bag.TYPESTORE`.

    Types of the ROS 2 Jazzy typestore are known already; any other is read from
    ``PREFIX/share/<pkg>/msg/<Name>.msg``. Raise ValueError naming the type that is missing.
    """
    prefixes = interface_prefixes() if prefixes is None else list(prefixes)
    found: dict[str, Any] = {}
    pending = [normalise_msgtype(msgtype)]
    while pending:
        name = pending.pop()
        if name in TYPESTORE.types or name in found:
            continue
        package, _, short = name.partition('/msg/')
        if not short:
            raise ValueError(f'{name!r} is not a message type (pkg/msg/Name)')
        for prefix in prefixes:
            path = prefix / 'share' / package / 'msg' / f'{short}.msg'
            if path.is_file():
                break
        else:
            raise ValueError(f'no definition of {name} (looked for share/{package}/msg/'
                             f'{short}.msg under {", ".join(map(str, prefixes))})')
        parsed = get_types_from_msg(path.read_text(), name)
        found.update(parsed)
        for _, fields in parsed.values():
            for _, field_type in fields:
                pending.extend(_referenced_names(field_type))
    if found:
        TYPESTORE.register(found)
