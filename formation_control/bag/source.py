"""The raw messages of a bag, trusting nothing in it: one line naming the file if damaged.

:func:`open_bag` reads ``metadata.yaml`` with the package's bounded YAML loader, then the
data files with ``rosbags``. A bag it cannot read raises one :class:`BagError` naming the
file and the problem. An MCAP bag whose index or ``metadata.yaml`` is damaged or missing
(a recorder killed -9, a full disk, a truncated copy) is read again sequentially, record
by record (the ``mcap`` library's stream reader, bounded record sizes), up to its last
complete chunk; a warning says how many bytes were lost. Importable without rclpy.
"""

from __future__ import annotations

import sqlite3
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Reader

from formation_control.core.config import ConfigError, load_yaml_file, one_line

METADATA = 'metadata.yaml'
#: Largest MCAP record read when recovering a damaged file [bytes] (the writer's chunks
#: are at most about 1 MiB).
MAX_RECORD_BYTES = 64 * 2**20


class BagError(ConfigError):
    """A bag that cannot be read; ``key`` is the file, ``reason`` what is wrong with it."""


class BagWarning(UserWarning):
    """Something in a bag was damaged or out of place but the rest was read."""


@dataclass
class BagSource:
    """What :func:`open_bag` found: the bag's custom metadata and its messages."""

    path: Path
    storage: str
    custom: dict[str, str] = field(default_factory=dict)
    recovered: bool = False          # read sequentially (index or metadata damaged)
    _messages: Any = None

    def messages(self) -> Iterator[tuple[str, str, int, bytes]]:
        """Yield ``(topic, msgtype, log time [ns], CDR bytes)`` in bag order."""
        yield from self._messages()


def _metadata(path: Path) -> dict[str, Any] | None:
    """Return ``metadata.yaml``'s ``rosbag2_bagfile_information`` (None if absent)."""
    meta = path / METADATA
    if not meta.exists():
        return None
    try:
        data = load_yaml_file(meta)
    except ConfigError as exc:
        raise BagError(str(meta), exc.reason) from None
    info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(str(meta), 'not rosbag2 metadata (no rosbag2_bagfile_information '
                       'mapping); rebuild it with: formation-control bag reindex '
                       f'{path}')
    return info


def _custom(info: dict[str, Any] | None) -> dict[str, str]:
    custom = info.get('custom_data') if info else None
    if not isinstance(custom, dict):
        return {}
    return {str(k): str(v) for k, v in custom.items() if isinstance(v, str | int | float)}


def mcap_files(path: Path, info: dict[str, Any] | None) -> list[Path]:
    """Return the MCAP files of a bag: those metadata names, else every ``*.mcap``."""
    names = info.get('relative_file_paths') if info else None
    if isinstance(names, list) and names and all(isinstance(n, str) for n in names):
        files = [path / Path(n).name for n in names]
        if all(f.is_file() for f in files):
            return files
    return sorted(path.glob('*.mcap'))


def open_bag(path: str | Path) -> BagSource:
    """Open a bag directory for reading; BagError (one line) if it cannot be read."""
    path = Path(path)
    if not path.is_dir():
        raise BagError(str(path), 'not a bag directory' if path.exists() else
                       'no such bag directory')
    info = _metadata(path)
    custom = _custom(info)
    storage = str(info.get('storage_identifier', '')) if info else ''
    if info is None:
        files = mcap_files(path, None) or sorted(path.glob('*.db3'))
        if not files:
            raise BagError(str(path), 'not a rosbag2 bag (no metadata.yaml and no .mcap or '
                           '.db3 file)')
        warnings.warn(f'{path}: no {METADATA} (recorder killed?); reading '
                      f'{", ".join(f.name for f in files)} sequentially; run: '
                      f'formation-control bag reindex {path}', BagWarning, stacklevel=2)
        return _recovering(path, files, custom)
    try:
        with Reader(path):     # opens every file and its index: damage shows here
            pass
    except Exception as exc:   # noqa: BLE001 (any damage in any file: one line)
        if storage != 'mcap' or not mcap_files(path, info):
            raise BagError(str(path), f'cannot read the bag: {_what(exc)}') from None
        return _recovering(path, mcap_files(path, info), custom)   # warns what it lost

    def messages() -> Iterator[tuple[str, str, int, bytes]]:
        try:
            with Reader(path) as reader:
                for conn, stamp, data in reader.messages():
                    yield conn.topic, conn.msgtype, int(stamp), bytes(data)
        except Exception as exc:   # noqa: BLE001 (a damaged page or chunk: one line)
            raise BagError(str(path), f'cannot read the bag: {_what(exc)}') from None
    return BagSource(path, storage, custom, False, messages)


def _what(exc: BaseException) -> str:
    text = one_line(str(exc), 160)
    return f'{type(exc).__name__}: {text}' if text else type(exc).__name__


def _recovering(path: Path, files: list[Path], custom: dict[str, str]) -> BagSource:
    def messages() -> Iterator[tuple[str, str, int, bytes]]:
        for file in files:
            yield from (read_sqlite_file(file) if file.suffix == '.db3' else
                        read_mcap_file(file))
    storage = 'sqlite3' if files and files[0].suffix == '.db3' else 'mcap'
    return BagSource(path, storage, custom, True, messages)


def read_sqlite_file(file: Path) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield the messages of one rosbag2 sqlite3 file (its committed rows), in write order."""
    try:
        db = sqlite3.connect(f'file:{file}', uri=True)
    except sqlite3.Error as exc:
        raise BagError(str(file), f'cannot open the database: {_what(exc)}') from None
    try:
        topics = {int(tid): (str(name), str(msgtype)) for tid, name, msgtype in
                  db.execute('SELECT id, name, type FROM topics')}
        rows = db.execute('SELECT topic_id, timestamp, data FROM messages ORDER BY id')
        for tid, stamp, data in rows:
            if tid in topics and isinstance(data, bytes) and isinstance(stamp, int):
                yield (*topics[tid], stamp, data)
    except sqlite3.Error as exc:
        raise BagError(str(file), f'cannot read the database: {_what(exc)}') from None
    finally:
        db.close()


def read_mcap_file(file: Path) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield the messages of one MCAP file up to its last complete record (chunk).

    Warns (:class:`BagWarning`) with the number of bytes lost when the file ends early or
    is damaged; BagError if not even its header can be read.
    """
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    size = file.stat().st_size
    with file.open('rb') as stream:
        reader = StreamReader(stream, record_size_limit=MAX_RECORD_BYTES)
        good, count = 0, 0
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ''))
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, msgtype = channels[record.channel_id]
                    count += 1
                    yield topic, msgtype, int(record.log_time), bytes(record.data)
                good = stream.tell()
        except Exception as exc:   # noqa: BLE001 (a truncated or damaged file)
            if good == 0 and count == 0 and not channels:
                raise BagError(str(file), f'not a readable MCAP file: {_what(exc)}') from None
            lost = size - good
            warnings.warn(f'{file}: damaged or truncated ({_what(exc)}); recovered {count} '
                          f'messages, lost the last {lost} of {size} bytes', BagWarning,
                          stacklevel=2)
