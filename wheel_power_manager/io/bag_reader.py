"""Read rosbag2 bags (sqlite3 ``.db3`` and MCAP) with ``rosbags``, one or several merged in
time order.

What a replay needs from a recording, and what real recordings get wrong:

- Types come from the ROS 2 Jazzy store, and any type the store lacks is registered from the
  definition the bag itself carries (``can_msgs/msg/Frame`` as ros2_socketcan records it).
  A type with no usable definition is an *unknown type*: its topic is reported and skipped.
- A bag that rosbags refuses (a truncated MCAP has no footer) is opened by walking its
  records (:mod:`.mcap_salvage`); an error in the middle of a bag ends that bag's stream
  with a message (MCAP: the walk resumes after the damaged part), never the whole replay.
- A directory without ``metadata.yaml`` is read through its single storage file.

Every such event is an :class:`BagIssue` in :attr:`BagReader.issues`, worded for a user.
Times are nanoseconds of the bag's receive clock (``t_ns``).

Speed: an indexed MCAP file's messages come through :mod:`.mcap_chunks` (rosbags' messages
and order, a chunk at a time, ~1 µs per message instead of ~4), :meth:`BagReader.batches`
hands them out in lists (made in one pass over the chunk walk's items); at start-up
``metadata.yaml`` is read through libyaml (:mod:`.bag_metadata`, ~0.4 ms instead of ~10)
and the typestore generates only the message code it calls (:mod:`.typestore_lazy`).  One
bag's opening and reading is :mod:`.bag_source`.
"""

from __future__ import annotations

import heapq
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ..errors import BagError
from .bag_source import STORAGE_SUFFIXES, BagIssue, BagSource, describe
from .typestore_lazy import make_lazy

__all__ = ["STORAGE_SUFFIXES", "BagIssue", "BagMessage", "BagReader", "BagTopic",
           "normalize_topic"]

#: messages per batch when several bags are merged
_MERGED_BATCH = 256


@dataclass(frozen=True)
class BagTopic:
    """One topic of the merged bags, under its (remapped) replay name."""

    name: str
    source_name: str
    msgtype: str
    count: int
    #: the definition as stored (or generated from the store), for copying into a new bag
    msgdef: str
    rihs01: str
    decodable: bool


class BagMessage(NamedTuple):
    """One recorded message: receive time, topic (remapped), type and CDR bytes."""

    t_ns: int
    topic: str
    msgtype: str
    data: bytes
    #: index of the bag it came from, in the order the paths were given
    source: int


def normalize_topic(name: str) -> str:
    """``wheel_states`` and ``/wheel_states`` are the same topic to a user."""
    return name if name.startswith("/") else "/" + name


class BagReader:
    """One or several rosbag2 bags, merged in receive-time order.

    ``topics``: only these topics (recorded names) are read; ``remap``: recorded name →
    replay name (``ros2 bag play --remap`` semantics).  Use as a context manager.
    """

    def __init__(self, paths: Sequence[str | Path], *, topics: Collection[str] | None = None,
                 remap: Mapping[str, str] | None = None,
                 typestore: Typestore | None = None) -> None:
        if not paths:
            raise BagError("no bag given")
        self.paths = [Path(p) for p in paths]
        self.topic_filter = None if topics is None else {normalize_topic(t) for t in topics}
        self.remap = {normalize_topic(k): normalize_topic(v) for k, v in (remap or {}).items()}
        # (the message code generated as needed: start-up)
        self.typestore = make_lazy(typestore if typestore is not None
                                   else get_typestore(Stores.ROS2_JAZZY))
        self.issues: list[BagIssue] = []
        self._sources: list[BagSource] = []
        self._conns: list[list[Connection]] = []
        self.topics: dict[str, BagTopic] = {}
        self._failed_types: set[str] = set()

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        try:
            for i, p in enumerate(self.paths):
                src = BagSource(p, i, self.issues)
                self._sources.append(src)
                src.open()
                self._conns.append(self._select(src))
        except BaseException:
            self.close()
            raise
        if self.topic_filter is not None:
            missing = self.topic_filter - {normalize_topic(c.topic) for s in self._sources
                                           for c in s.connections}
            for t in sorted(missing):
                self.issues.append(BagIssue(", ".join(map(str, self.paths)), "missing_topic",
                                            "requested topic is not in any bag", t))

    def close(self) -> None:
        for s in self._sources:
            try:
                s.close()
            except Exception as exc:  # closing must not hide the error that got us here
                s.issue("read_error", f"error while closing: {describe(exc)}")
        self._sources.clear()
        self._conns.clear()

    # -- metadata ----------------------------------------------------------------------------
    @property
    def start_ns(self) -> int:
        starts = [s.start_ns for s in self._sources if s.end_ns > s.start_ns]
        return min(starts) if starts else 0

    @property
    def end_ns(self) -> int:
        return max((s.end_ns for s in self._sources), default=0)

    @property
    def duration_s(self) -> float:
        return max(self.end_ns - self.start_ns, 0) / 1e9

    def _select(self, src: BagSource) -> list[Connection]:
        """The connections of ``src`` the replay reads: filtered, typed, registered."""
        chosen = []
        for c in src.connections:
            name = normalize_topic(c.topic)
            if self.topic_filter is not None and name not in self.topic_filter:
                continue
            replay_name = self.remap.get(name, name)
            ok = self._ensure_type(src, c)
            msgdef, rihs = self._definition(c) if ok else ("", "")
            prev = self.topics.get(replay_name)
            if prev is not None and prev.msgtype != c.msgtype:
                src.issue("type_conflict", f"recorded as {c.msgtype} here but as {prev.msgtype} "
                          f"in another bag; skipped", replay_name)
                continue
            count = c.msgcount + (prev.count if prev else 0)
            self.topics[replay_name] = BagTopic(replay_name, name, c.msgtype, count, msgdef,
                                                rihs, ok)
            if ok:
                chosen.append(c)
        return chosen

    def _ensure_type(self, src: BagSource, c: Connection) -> bool:
        ts = self.typestore
        if c.msgtype in ts.fielddefs:
            return True
        if c.msgtype in self._failed_types:
            return False
        text = c.msgdef.data
        why = "no definition stored in the bag and not a ROS 2 Jazzy type"
        if text and c.msgdef.format != MessageDefinitionFormat.NONE:
            try:
                types = (get_types_from_msg(text, c.msgtype)
                         if c.msgdef.format == MessageDefinitionFormat.MSG
                         else get_types_from_idl(text))
                ts.register(types)
                if c.msgtype in ts.fielddefs:
                    return True
                why = "the stored definition does not define it"
            except Exception as exc:  # rosbags raises TypesysError or parser errors
                why = f"the stored definition does not parse ({describe(exc)})"
        self._failed_types.add(c.msgtype)
        src.issue("unknown_type", f"unknown message type {c.msgtype}: {why}; topic skipped",
                  normalize_topic(c.topic))
        return False

    def _definition(self, c: Connection) -> tuple[str, str]:
        try:
            msgdef, _ = self.typestore.generate_msgdef(c.msgtype, ros_version=2)
            return msgdef, self.typestore.hash_rihs01(c.msgtype)
        except Exception:  # a definition we can decode but not re-generate: copy as stored
            return c.msgdef.data, c.digest

    # -- messages ----------------------------------------------------------------------------
    def messages(self, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Every selected message of every bag with ``start_ns <= t_ns < stop_ns``, merged in
        time order (ties: the earlier bag first, then recorded order)."""
        for batch in self.batches(start_ns, stop_ns):
            yield from batch

    def batches(self, start_ns: int | None = None,
                stop_ns: int | None = None) -> Iterator[list[BagMessage]]:
        """:meth:`messages` in lists of consecutive messages (of a few hundred or thousand
        from one bag; fewer when several bags are merged)."""
        if len(self._sources) == 1:
            # one bag needs no merge (no sort key, a generator level less per message)
            yield from self._plain(self._sources[0], self._conns[0], start_ns, stop_ns)
            return
        streams = [self._stream(s, conns, start_ns, stop_ns)
                   for s, conns in zip(self._sources, self._conns, strict=True)]
        merged = (msg for _, _, _, msg in heapq.merge(*streams))
        while batch := list(islice(merged, _MERGED_BATCH)):
            yield batch

    def _stream(self, src: BagSource, conns: list[Connection], start_ns: int | None,
                stop_ns: int | None) -> Iterator[tuple[int, int, int, BagMessage]]:
        """The messages of one bag with their merge key (time, bag, recorded order)."""
        index = src.index
        seq = 0
        for batch in self._plain(src, conns, start_ns, stop_ns):
            for msg in batch:
                yield msg.t_ns, index, seq, msg
                seq += 1

    def _plain(self, src: BagSource, conns: list[Connection], start_ns: int | None,
               stop_ns: int | None) -> Iterator[list[BagMessage]]:
        # the replay name and type of each connection, worked out once
        names: dict[int, tuple[str, str]] = {}
        for c in conns:
            name = normalize_topic(c.topic)
            names[id(c)] = (self.remap.get(name, name), c.msgtype)
        index = src.index
        get = names.get
        # tuple.__new__: a NamedTuple's own __new__ is a Python function (a frame more per
        # message); the same tuple
        new = tuple.__new__
        for batch in src.item_batches(conns, start_ns, stop_ns):
            out: list[BagMessage] = []
            append = out.append
            for conn, t_ns, data in batch:
                # (a connection not seen: its name worked out here)
                name, msgtype = get(id(conn)) or self._name_type(conn)
                append(new(BagMessage, (t_ns, name, msgtype, data, index)))
            yield out

    def _name_type(self, conn: Connection) -> tuple[str, str]:
        return self._replay_name(conn), conn.msgtype

    def _replay_name(self, conn: Connection) -> str:
        name = normalize_topic(conn.topic)
        return self.remap.get(name, name)

    def deserialize(self, msg: BagMessage) -> Any:
        """The message as a rosbags dataclass (same field names as rclpy messages)."""
        return self.typestore.deserialize_cdr(msg.data, msg.msgtype)

    def source_path(self, index: int) -> str:
        return str(self.paths[index])
