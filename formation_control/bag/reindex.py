"""``formation-control bag reindex BAG``: a readable bag again after any death of its writer.

The counterpart of ``ros2 bag reindex``: the messages are read from the data files
(sequentially, up to the last complete MCAP chunk or committed sqlite3 row, when the index
or ``metadata.yaml`` is damaged or missing: :mod:`.source`) and written into a new bag
with its index and ``metadata.yaml``, which takes the bag's place; the original directory
is kept next to it as ``BAG.orig``. Importable without rclpy.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

from formation_control.bag.source import BagError, open_bag
from formation_control.bag.writer import SCENARIO_QOS, BagWriter
from formation_control.ros.names import SCENARIO_TOPIC


def reindex(path: str | Path) -> tuple[int, int, Path]:
    """Rebuild the bag at ``path``; return (messages, topics, where the original went)."""
    path = Path(path)
    source = open_bag(path)
    tmp = path.with_name(path.name + '.reindexing')
    backup = path.with_name(path.name + '.orig')
    for other in (tmp, backup):
        if other.exists():
            raise BagError(str(other), 'exists already; move it away first')
    skipped: dict[str, str] = {}
    with BagWriter(tmp, source.storage or 'mcap') as out:
        for key, value in source.custom.items():
            out.set_custom_data(key, value)
        for topic, msgtype, stamp, data in source.messages():
            if topic in skipped:
                continue
            try:
                conn = out.add_topic(topic, msgtype,
                                     [SCENARIO_QOS] if topic == SCENARIO_TOPIC else [])
            except ValueError as exc:
                skipped[topic] = str(exc)
                continue
            out.write_raw(conn, stamp, data)
    for topic, why in skipped.items():
        warnings.warn(f'{path}: {topic} not kept: {why}', stacklevel=2)
    path.rename(backup)
    tmp.rename(path)
    return out.message_count, len(out.topics), backup


def command(args: argparse.Namespace) -> int:
    """Run ``bag reindex`` (BagError, one line, if the bag cannot be read at all)."""
    count, topics, backup = reindex(args.bag)
    print(f'reindexed {args.bag}: {count} messages on {topics} topics; the original is in '
          f'{backup}')
    return 0
