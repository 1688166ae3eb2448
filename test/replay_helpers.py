"""Helpers shared by the test_replay_* files: the committed test bags, reading a bag back,
writing small custom bags."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from wheel_power_manager.io.bag_writer import BagWriter

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / "test" / "data" / "bags"
DB3 = BAGS / "drive_8x8_db3"
MCAP = BAGS / "drive_8x8_mcap"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def read_all(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, t_ns, raw) of every message, as rosbags reads the bag."""
    with Reader(path) as r:
        return [(c.topic, t, bytes(d)) for c, t, d in r.messages()]


def topic_counts(path: Path) -> dict[str, int]:
    with Reader(path) as r:
        return {c.topic: c.msgcount for c in r.connections}


def decode_topic(path: Path, topic: str) -> list[tuple[int, Any]]:
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [(t, TYPESTORE.deserialize_cdr(d, c.msgtype))
                for c, t, d in r.messages(connections=conns)]


def copy_bag(sources: Iterable[Path], dest: Path, *, storage: str = "mcap",
             edit: Any = None, raw_edit: Any = None, extra: Any = None,
             topics: Iterable[str] | None = None) -> Path:
    """Copy the messages of ``sources`` (merged in time order) into a new bag.

    ``edit(topic, t_ns, msg) -> msg | None`` may change or drop a decoded message,
    ``raw_edit(topic, t_ns, data) -> bytes`` change its bytes; ``extra(writer)`` may add
    topics/messages before the copy; ``topics`` keeps only those.
    """
    from wheel_power_manager.io.bag_reader import BagReader

    keep = None if topics is None else tuple(topics)
    with BagReader(list(sources), topics=keep) as reader, BagWriter(
            dest, storage=storage, typestore=reader.typestore) as w:
        for t in reader.topics.values():
            w.add_topic(t.name, t.msgtype)
        if extra is not None:
            extra(w)
        for m in reader.messages():
            if edit is None:
                data = raw_edit(m.topic, m.t_ns, m.data) if raw_edit is not None else m.data
                w.write_raw(m.topic, m.t_ns, data)
                continue
            msg = edit(m.topic, m.t_ns, reader.deserialize(m))
            if msg is not None:
                w.write(m.topic, m.t_ns, msg)
    return dest


def storage_file(bag: Path) -> Path:
    files = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    assert len(files) == 1, files
    return files[0]
