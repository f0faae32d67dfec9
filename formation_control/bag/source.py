"""The raw messages of a bag, trusting nothing in it: one line naming the file if damaged.

:func:`open_bag` reads ``metadata.yaml`` with the package's bounded YAML loader, then the
data files with ``rosbags``. A bag it cannot read raises one :class:`BagError` naming the
file and the problem. An MCAP bag whose index or ``metadata.yaml`` is damaged or missing
(a recorder killed -9, a full disk, a truncated copy) is read again sequentially, record
by record (bounded record sizes, every field bounds-checked), up to its last
complete chunk; a warning says how many bytes were lost. Importable without rclpy.
"""

from __future__ import annotations

import mmap
import sqlite3
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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


class _TruncatedError(Exception):
    """The file ends inside a record."""


_MAGIC = b'\x89MCAP0\r\n'
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _FOOTER = 0x03, 0x04, 0x05, 0x06, 0x02


def _records(data: memoryview) -> Iterator[tuple[int, memoryview]]:
    """Yield the (opcode, body) of each complete record of an MCAP record stream."""
    at = 0
    while at < len(data):
        if len(data) - at < 9:
            raise _TruncatedError(f'a record header cut at byte {at}')
        opcode, length = data[at], int.from_bytes(data[at + 1:at + 9], 'little')
        if length > MAX_RECORD_BYTES or at + 9 + length > len(data):
            raise _TruncatedError(f'a record of {length} bytes at byte {at} that the file '
                                  'does not hold')
        yield opcode, data[at + 9:at + 9 + length]
        at += 9 + length


class _Fields:
    """Little-endian fields of one MCAP record body, bounds-checked."""

    def __init__(self, body: memoryview) -> None:
        self.body, self.at = body, 0

    def take(self, n: int) -> memoryview:
        if n < 0 or self.at + n > len(self.body):
            raise ValueError('a field runs past its record')
        self.at += n
        return self.body[self.at - n:self.at]

    def uint(self, n: int) -> int:
        return int.from_bytes(self.take(n), 'little')

    def string(self) -> str:
        return bytes(self.take(self.uint(4))).decode('utf-8', errors='replace')


def _chunk_records(body: memoryview) -> memoryview:
    from rosbags.rosbag2.storage_mcap import decompress

    fields = _Fields(body)
    fields.take(16)                                  # message start and end time
    size, crc = fields.uint(8), fields.uint(4)
    compression = fields.string()
    if size > MAX_RECORD_BYTES:
        raise ValueError(f'a chunk of {size} bytes uncompressed')
    data = bytes(fields.take(fields.uint(8)))
    return memoryview(decompress(data, compression, size, crc))


def read_mcap_file(file: Path) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield the messages of one MCAP file up to its last complete record (chunk).

    Warns (:class:`BagWarning`) with the number of bytes lost when the file ends early or
    is damaged; BagError if not even its header can be read.
    """
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    size = file.stat().st_size
    with file.open('rb') as stream:
        if size < len(_MAGIC) or stream.read(len(_MAGIC)) != _MAGIC:
            raise BagError(str(file), 'not a readable MCAP file (no MCAP magic at its start)')
        mapped = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
    data = memoryview(mapped)
    good, count, problem = 8, 0, ''
    try:
        for opcode, body in _records(data[8:]):
            inner = _records(_chunk_records(body)) if opcode == _CHUNK else [(opcode, body)]
            batch = []
            for code, rec in inner:
                fields = _Fields(rec)
                if code == _SCHEMA:
                    sid = fields.uint(2)
                    schemas[sid] = fields.string()
                elif code == _CHANNEL:
                    cid, sid = fields.uint(2), fields.uint(2)
                    channels[cid] = (fields.string(), schemas.get(sid, ''))
                elif code == _MESSAGE:
                    cid = fields.uint(2)
                    fields.take(4)                   # sequence
                    stamp = fields.uint(8)
                    fields.take(8)                   # publish time
                    if cid in channels:
                        batch.append((*channels[cid], stamp, bytes(rec[fields.at:])))
            for message in batch:                    # a chunk counts only when it is whole
                count += 1
                yield message
            good += 9 + len(body)
            if opcode == _FOOTER:
                return
        problem = 'no footer'
    except _TruncatedError as exc:
        problem = str(exc)
    except Exception as exc:   # noqa: BLE001 (a damaged chunk: keep what came before)
        problem = _what(exc)
    if count == 0 and not channels:
        raise BagError(str(file), f'not a readable MCAP file ({problem})')
    warnings.warn(f'{file}: damaged or truncated ({problem}); recovered {count} messages, '
                  f'lost the last {size - good} of {size} bytes', BagWarning, stacklevel=2)
