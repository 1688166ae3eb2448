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
"""

from __future__ import annotations

import heapq
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ..errors import BagError
from .mcap_salvage import SalvageError, SalvageReport, iter_salvaged

#: the storage files rosbag2 writes
STORAGE_SUFFIXES = (".mcap", ".db3")


@dataclass(frozen=True)
class BagIssue:
    """Something wrong with a bag that the replay worked around (or stopped on)."""

    path: str
    #: truncated, corrupt, unknown_type, read_error, type_conflict, no_metadata, decode_error
    kind: str
    message: str
    topic: str = ""

    def __str__(self) -> str:
        where = f"{self.path}" + (f" [{self.topic}]" if self.topic else "")
        return f"{where}: {self.message}"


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


class _Source:
    """One bag (directory or storage file), opened with rosbags or by salvage."""

    def __init__(self, path: Path, index: int, issues: list[BagIssue]) -> None:
        self.path = path
        self.index = index
        self.issues = issues
        self.reader: Reader | None = None
        self.salvage_file: Path | None = None
        self.connections: list[Connection] = []
        self.start_ns = 0
        self.end_ns = 0
        self._salvage_meta: SalvageReport | None = None

    def issue(self, kind: str, message: str, topic: str = "") -> None:
        self.issues.append(BagIssue(str(self.path), kind, message, topic))

    # -- opening ---------------------------------------------------------------------------
    def open(self) -> None:
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (directory or .mcap/.db3 file)")
        target = self.path
        if self.path.is_dir() and not (self.path / "metadata.yaml").exists():
            files = sorted(p for p in self.path.iterdir() if p.suffix in STORAGE_SUFFIXES)
            if len(files) != 1:
                raise BagError(f"{self.path}: no metadata.yaml and {len(files)} storage files "
                               f"(.mcap/.db3); cannot tell what to read")
            self.issue("no_metadata", f"no metadata.yaml; reading {files[0].name} directly")
            target = files[0]
        try:
            self._open_rosbags(target)
        except Exception as exc:  # rosbags, apsw and OSError all signal a bad file
            mcap = self._mcap_file(target)
            if mcap is None:
                hint = ""
                if "malformed" in str(exc) or "not a database" in str(exc):
                    hint = (" (the sqlite3 file is damaged or truncated; unlike MCAP it cannot "
                            "be read in part)")
                raise BagError(f"{self.path}: cannot read bag: {_describe(exc)}{hint}") from exc
            self._open_salvage(mcap, exc)

    def _open_rosbags(self, target: Path) -> None:
        reader = Reader(target)
        reader.open()
        self.reader = reader
        self.connections = list(reader.connections)
        self.start_ns = reader.start_time if reader.message_count else 0
        self.end_ns = reader.end_time if reader.message_count else 0

    @staticmethod
    def _mcap_file(target: Path) -> Path | None:
        if target.suffix == ".mcap":
            return target
        if target.is_dir():
            files = sorted(target.glob("*.mcap"))
            return files[0] if len(files) == 1 else None
        return None

    def _open_salvage(self, mcap: Path, cause: BaseException) -> None:
        meta = SalvageReport()
        counts: dict[int, int] = {}
        lo, hi = 2**63, -(2**63)
        try:
            for t, cid, _ in iter_salvaged(mcap, meta):
                counts[cid] = counts.get(cid, 0) + 1
                lo, hi = min(lo, t), max(hi, t)
        except (SalvageError, OSError, ValueError) as exc:
            raise BagError(f"{self.path}: cannot read bag: {_describe(cause)}; "
                           f"not recoverable: {exc}") from exc
        if not counts:
            raise BagError(f"{self.path}: cannot read bag: {_describe(cause)}; no message "
                           f"could be recovered")
        self.salvage_file = mcap
        self._salvage_meta = meta
        self.start_ns, self.end_ns = lo, hi + 1
        self.connections = [self._salvaged_connection(cid, counts.get(cid, 0))
                            for cid in sorted(meta.channels)]
        what = "; ".join(meta.problems) or "no index"
        self.issue("truncated", f"rosbags cannot open it ({_describe(cause)}); recovered "
                   f"{sum(counts.values())} messages by scanning the file ({what})")

    def _salvaged_connection(self, cid: int, count: int) -> Connection:
        from rosbags.interfaces import ConnectionExtRosbag2, MessageDefinition

        assert self._salvage_meta is not None
        ch = self._salvage_meta.channels[cid]
        schema = self._salvage_meta.schemas.get(ch.schema_id)
        fmt = MessageDefinitionFormat.NONE
        if schema is not None and schema.data:
            fmt = (MessageDefinitionFormat.MSG if schema.encoding == "ros2msg"
                   else MessageDefinitionFormat.IDL)
        return Connection(cid, ch.topic, schema.name if schema else "", MessageDefinition(
            fmt, schema.data if schema else ""), "", count,
            ConnectionExtRosbag2(ch.message_encoding, []), None)

    def close(self) -> None:
        if self.reader is not None and self.reader.is_open:
            self.reader.close()
        self.reader = None

    # -- reading ---------------------------------------------------------------------------
    def messages(self, conns: Collection[Connection], start_ns: int | None,
                 stop_ns: int | None) -> Iterator[tuple[int, Connection, bytes]]:
        """Messages of ``conns`` in time order; a read error ends (or skips part of) the
        stream with an issue instead of raising."""
        if not conns:
            return
        lo = start_ns if start_ns is not None else -(2**63)
        hi = stop_ns if stop_ns is not None else 2**63
        if self.reader is None:
            yield from self._salvaged(conns, lo, hi, resume_after=None)
            return
        last_ns: int | None = None
        count = 0
        try:
            for conn, t_ns, data in self.reader.messages(conns, start_ns, stop_ns):
                last_ns = t_ns
                count += 1
                yield t_ns, conn, bytes(data)
        except Exception as exc:  # rosbags ReaderError, apsw errors, OSError, struct.error
            where = f"after {count} messages" + (
                f" (bag time {last_ns / 1e9:.3f} s)" if last_ns is not None else "")
            mcap = self._mcap_file(self.path)
            if mcap is not None:
                self.issue("corrupt", f"read error {where}: {_describe(exc)}; scanning the "
                           f"rest of the file")
                self.salvage_file = mcap
                yield from self._salvaged(conns, lo, hi, resume_after=last_ns)
            else:
                self.issue("read_error", f"read error {where}: {_describe(exc)}; the rest "
                           f"of this bag is skipped")

    def _salvaged(self, conns: Collection[Connection], lo: int, hi: int,
                  resume_after: int | None) -> Iterator[tuple[int, Connection, bytes]]:
        assert self.salvage_file is not None
        report = SalvageReport()
        by_topic = {(c.topic, c.msgtype): c for c in conns}
        try:
            for t_ns, cid, data in iter_salvaged(self.salvage_file, report):
                if resume_after is not None and t_ns <= resume_after:
                    continue
                ch = report.channels.get(cid)
                if ch is None or not lo <= t_ns < hi:
                    continue
                schema = report.schemas.get(ch.schema_id)
                conn = by_topic.get((ch.topic, schema.name if schema else ""))
                if conn is not None:
                    yield t_ns, conn, data
        except (SalvageError, OSError, ValueError) as exc:
            self.issue("read_error", f"cannot scan the file: {exc}")
            return
        if report.skipped_chunks and resume_after is None:
            self.issue("corrupt", "; ".join(report.problems))


def _describe(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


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
        self.typestore = typestore if typestore is not None else get_typestore(Stores.ROS2_JAZZY)
        self.issues: list[BagIssue] = []
        self._sources: list[_Source] = []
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
                src = _Source(p, i, self.issues)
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
                s.issue("read_error", f"error while closing: {_describe(exc)}")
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

    def _select(self, src: _Source) -> list[Connection]:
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

    def _ensure_type(self, src: _Source, c: Connection) -> bool:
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
                why = f"the stored definition does not parse ({_describe(exc)})"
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
        if len(self._sources) == 1:
            # one bag needs no merge (no sort key, a generator level less per message)
            yield from self._plain(self._sources[0], self._conns[0], start_ns, stop_ns)
            return
        streams = [self._stream(s, conns, start_ns, stop_ns)
                   for s, conns in zip(self._sources, self._conns, strict=True)]
        for _, _, _, msg in heapq.merge(*streams):
            yield msg

    def _stream(self, src: _Source, conns: list[Connection], start_ns: int | None,
                stop_ns: int | None) -> Iterator[tuple[int, int, int, BagMessage]]:
        """The messages of one bag with their merge key (time, bag, recorded order)."""
        index = src.index
        for seq, msg in enumerate(self._plain(src, conns, start_ns, stop_ns)):
            yield msg.t_ns, index, seq, msg

    def _plain(self, src: _Source, conns: list[Connection], start_ns: int | None,
               stop_ns: int | None) -> Iterator[BagMessage]:
        # the replay name of each connection, worked out once
        names: dict[int, str] = {}
        for c in conns:
            name = normalize_topic(c.topic)
            names[id(c)] = self.remap.get(name, name)
        index = src.index
        for t_ns, conn, data in src.messages(conns, start_ns, stop_ns):
            topic = names.get(id(conn))
            if topic is None:
                name = normalize_topic(conn.topic)
                topic = self.remap.get(name, name)
            yield BagMessage(t_ns, topic, conn.msgtype, data, index)

    def deserialize(self, msg: BagMessage) -> Any:
        """The message as a rosbags dataclass (same field names as rclpy messages)."""
        return self.typestore.deserialize_cdr(msg.data, msg.msgtype)

    def source_path(self, index: int) -> str:
        return str(self.paths[index])
