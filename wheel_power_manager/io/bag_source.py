"""One bag of a :class:`~.bag_reader.BagReader`: opened with rosbags or, when rosbags
refuses it, by walking its records (:mod:`.mcap_salvage`); its messages read through the
MCAP chunk walk (:mod:`.mcap_chunks`) or rosbags, with the read errors turned into
:class:`BagIssue` s."""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path

from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.rosbag2 import Reader

from ..errors import BagError
from .bag_metadata import fast_metadata
from .mcap_chunks import fast_batches
from .mcap_salvage import SalvageError, SalvageReport, iter_salvaged

#: messages read through rosbags handed out together (a bounded read-ahead)
ROSBAGS_BATCH = 256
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


class BagSource:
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
                raise BagError(f"{self.path}: cannot read bag: {describe(exc)}{hint}") from exc
            self._open_salvage(mcap, exc)

    def _open_rosbags(self, target: Path) -> None:
        reader = Reader(target)
        with fast_metadata():  # metadata.yaml through libyaml (start-up)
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
            raise BagError(f"{self.path}: cannot read bag: {describe(cause)}; "
                           f"not recoverable: {exc}") from exc
        if not counts:
            raise BagError(f"{self.path}: cannot read bag: {describe(cause)}; no message "
                           f"could be recovered")
        self.salvage_file = mcap
        self._salvage_meta = meta
        self.start_ns, self.end_ns = lo, hi + 1
        self.connections = [self._salvaged_connection(cid, counts.get(cid, 0))
                            for cid in sorted(meta.channels)]
        what = "; ".join(meta.problems) or "no index"
        self.issue("truncated", f"rosbags cannot open it ({describe(cause)}); recovered "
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
        for batch in self.batches(conns, start_ns, stop_ns):
            yield from batch

    def batches(self, conns: Collection[Connection], start_ns: int | None,
                stop_ns: int | None) -> Iterator[list[tuple[int, Connection, bytes]]]:
        """:meth:`messages` in lists (an MCAP chunk's messages at a time where
        :mod:`.mcap_chunks` reads the file, else one by one)."""
        for items in self.item_batches(conns, start_ns, stop_ns):
            yield [(t_ns, conn, data) for conn, t_ns, data in items]

    def item_batches(self, conns: Collection[Connection], start_ns: int | None,
                     stop_ns: int | None) -> Iterator[list[tuple[Connection, int, bytes]]]:
        """:meth:`batches` with each message as (connection, time, bytes), the order the
        readers give them in (one pass less per message for :class:`.BagReader`)."""
        if not conns:
            return
        lo = start_ns if start_ns is not None else -(2**63)
        hi = stop_ns if stop_ns is not None else 2**63
        if self.reader is None:
            for item in self._salvaged(conns, lo, hi, resume_after=None):
                yield [(item[1], item[0], item[2])]
            return
        last_ns: int | None = None
        count = 0
        #: messages read through rosbags, not handed out yet
        pending: list[tuple[Connection, int, bytes]] = []
        try:
            # rosbags' own loop unless the chunk walk reads this bag (same messages, order;
            # an error comes between two of its batches, where rosbags raises it)
            fast = fast_batches(self.reader, conns, start_ns, stop_ns)
            if fast is not None:
                for items in fast:
                    last_ns = items[-1][1]
                    count += len(items)
                    yield items
            else:
                for conn, t_ns, data in self.reader.messages(conns, start_ns, stop_ns):
                    last_ns = t_ns
                    count += 1
                    pending.append((conn, t_ns, bytes(data)))
                    if len(pending) >= ROSBAGS_BATCH:
                        batch, pending = pending, []
                        yield batch
                if pending:
                    batch, pending = pending, []
                    yield batch
        except Exception as exc:  # rosbags ReaderError, apsw errors, OSError, struct.error
            if pending:
                yield pending  # read before the error
            where = f"after {count} messages" + (
                f" (bag time {last_ns / 1e9:.3f} s)" if last_ns is not None else "")
            mcap = self._mcap_file(self.path)
            if mcap is not None:
                self.issue("corrupt", f"read error {where}: {describe(exc)}; scanning the "
                           f"rest of the file")
                self.salvage_file = mcap
                for item in self._salvaged(conns, lo, hi, resume_after=last_ns):
                    yield [(item[1], item[0], item[2])]
            else:
                self.issue("read_error", f"read error {where}: {describe(exc)}; the rest "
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


def describe(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
