"""Read what can still be read from a damaged MCAP file.

``rosbags`` needs an MCAP file's footer and summary to open it, so a recording cut short
(power loss, a full disk, a killed recorder) or a file with a damaged chunk is refused whole.
This module walks the records from the start of the file instead and stops at the first
record it cannot frame.  A chunk that is framed but whose content is damaged (bad CRC,
undecodable compression, a record overrunning it) is skipped and the walk goes on with the
next one, so one bad chunk costs about a megabyte of messages, not the rest of the drive.

MCAP record layout (mcap.dev specification): ``opcode u8, length u64 LE, body``; strings are
``u32 length + UTF-8``; byte arrays ``u32 length`` (``u64`` for chunk records).
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_DATA_END = 0x0F
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
#: records beyond this are taken as a damaged length field, not a real record
_MAX_RECORD_BYTES = 1 << 31


class SalvageError(Exception):
    """The file is not an MCAP file at all (no magic, no ros2 header)."""


@dataclass(frozen=True)
class SalvagedSchema:
    id: int
    name: str
    encoding: str
    data: str


@dataclass(frozen=True)
class SalvagedChannel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass
class SalvageReport:
    """What the walk found; filled in as :func:`iter_salvaged` runs."""

    schemas: dict[int, SalvagedSchema] = field(default_factory=dict)
    channels: dict[int, SalvagedChannel] = field(default_factory=dict)
    messages: int = 0
    skipped_chunks: int = 0
    #: byte offset where the walk stopped (the file size when it reached the end)
    stopped_at: int = 0
    #: why it stopped early, or why chunks were skipped; empty for a clean walk
    problems: list[str] = field(default_factory=list)
    complete: bool = False


def _string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise ValueError("string overruns its record")
    return buf[pos + 4:end].decode("utf-8"), end


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        from backports import zstd  # rosbags' own dependency on Python < 3.14

        return bytes(zstd.decompress(data))
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-not-found, import-untyped, unused-ignore]

        return bytes(lz4.frame.decompress(data))
    raise ValueError(f"unsupported chunk compression {compression!r}")


class _Walker:
    def __init__(self, report: SalvageReport) -> None:
        self.report = report

    def records(self, buf: Any, pos: int, end: int) -> Iterator[tuple[int, bytes, int]]:
        """(opcode, body, offset) until ``end`` or the first record that does not frame."""
        while pos < end:
            if pos + 9 > end:
                raise ValueError(f"record header cut off at byte {pos}")
            op = buf[pos]
            (n,) = _U64.unpack_from(buf, pos + 1)
            if n > _MAX_RECORD_BYTES or pos + 9 + n > end:
                raise ValueError(f"record at byte {pos} (opcode 0x{op:02x}, {n} bytes) runs "
                                 f"past the end of the data ({end} bytes)")
            yield op, buf[pos + 9:pos + 9 + n], pos
            pos += 9 + n

    def meta(self, op: int, body: bytes) -> None:
        if op == _OP_SCHEMA:
            (sid,) = _U16.unpack_from(body, 0)
            name, p = _string(body, 2)
            enc, p = _string(body, p)
            data, _ = _string(body, p)
            self.report.schemas.setdefault(sid, SalvagedSchema(sid, name, enc, data))
        elif op == _OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, p = _string(body, 4)
            enc, _ = _string(body, p)
            self.report.channels.setdefault(cid, SalvagedChannel(cid, sid, topic, enc))

    def chunk_messages(self, body: bytes) -> list[tuple[int, int, bytes]]:
        _, _, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
        compression, p = _string(body, _CHUNK_HEAD.size)
        (clen,) = _U64.unpack_from(body, p)
        p += 8
        if p + clen > len(body):
            raise ValueError("chunk data overruns its record")
        raw = _decompress(body[p:p + clen], compression, size)
        if len(raw) != size:
            raise ValueError(f"chunk is {len(raw)} bytes, its header says {size}")
        if crc and zlib.crc32(raw) != crc:
            raise ValueError("chunk CRC mismatch")
        out: list[tuple[int, int, bytes]] = []
        for op, rec, _ in self.records(raw, 0, len(raw)):
            if op == _OP_MESSAGE:
                cid, _, log_ns, _ = _MSG_HEAD.unpack_from(rec, 0)
                out.append((log_ns, cid, rec[_MSG_HEAD.size:]))
            else:
                self.meta(op, rec)
        # A chunk is ordered by log time inside (what rosbag2 readers expect).
        out.sort(key=lambda m: m[0])
        return out


def _summary_meta(buf: Any, walker: _Walker) -> None:
    """Schemas and channels from the summary section, when the footer survived: a damaged
    first chunk (where writers put them) must not make every later message anonymous."""
    foot = len(buf) - len(_MAGIC) - 29
    if foot < len(_MAGIC) or buf[len(buf) - len(_MAGIC):] != _MAGIC or buf[foot] != _OP_FOOTER:
        return
    try:
        (start,) = _U64.unpack_from(buf, foot + 9)
        if not len(_MAGIC) <= start < foot:
            return
        for op, body, _ in walker.records(buf, start, foot):
            if op in (_OP_SCHEMA, _OP_CHANNEL):
                walker.meta(op, body)
    except (ValueError, struct.error, UnicodeDecodeError):
        return  # a damaged summary: the walk finds what it can in the data section


def iter_salvaged(path: str | Path, report: SalvageReport) -> Iterator[tuple[int, int, bytes]]:
    """Yield ``(log_time_ns, channel_id, cdr_bytes)`` from an MCAP file, in file order.

    ``report`` is updated as the walk goes (schemas and channels appear before the messages
    that use them).  Raises :class:`SalvageError` only when the file is not MCAP at all.
    """
    with Path(path).open("rb") as fh:
        if fh.read(len(_MAGIC)) != _MAGIC:
            raise SalvageError("not an MCAP file (bad magic)")
        # mmap: a long recording is walked without being read into memory
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            yield from _walk(mm, report)


def _walk(buf: Any, report: SalvageReport) -> Iterator[tuple[int, int, bytes]]:
    walker = _Walker(report)
    _summary_meta(buf, walker)
    pos = len(_MAGIC)
    try:
        for op, body, offset in walker.records(buf, pos, len(buf)):
            report.stopped_at = offset + 9 + len(body)
            if op == _OP_HEADER:
                profile, _ = _string(body, 0)
                if profile != "ros2":
                    raise SalvageError(f"MCAP profile is {profile!r}, not 'ros2'")
            elif op == _OP_CHUNK:
                try:
                    msgs = walker.chunk_messages(body)
                except (ValueError, struct.error, OSError, UnicodeDecodeError) as exc:
                    report.skipped_chunks += 1
                    report.problems.append(f"chunk at byte {offset} skipped: {exc}")
                    continue
                for m in msgs:
                    report.messages += 1
                    yield m
            elif op == _OP_MESSAGE:
                cid, _, log_ns, _ = _MSG_HEAD.unpack_from(body, 0)
                report.messages += 1
                yield log_ns, cid, body[_MSG_HEAD.size:]
            elif op in (_OP_DATA_END, _OP_FOOTER):
                report.complete = True
                return
            else:
                walker.meta(op, body)
        report.problems.append(f"file ends at byte {len(buf)} without an MCAP footer")
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        report.problems.append(f"stopped at byte {report.stopped_at}: {exc}")
