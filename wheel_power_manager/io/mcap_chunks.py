"""A faster message loop over the chunks of an indexed MCAP file opened by rosbags.

rosbags' ``McapReader.messages`` costs ~4 µs per message in Python objects (a ``BytesIO``
and a ``Msg`` per record, a heap merge of every chunk with sentinel entries).  A replay
reads a few hundred messages per second of bag, so this module walks each chunk's
decompressed bytes with ``struct.unpack_from`` instead, and yields exactly what rosbags
would, in the same order:

- the same chunks (rosbags' selection by time range and channel), decompressed and checked
  by rosbags' own ``read_exact`` and ``decompress`` in the same order, so a damaged chunk
  raises the same error after the same messages;
- a chunk's messages sorted by log time (stable), then the chunks merged by (log time,
  chunk offset), which for chunks that follow each other in time is their concatenation.
  Where that does not hold (overlapping chunks, a message beyond its chunk's declared end)
  the rest of the file goes through rosbags' own merge, from the point where they differ;
- anything irregular inside a chunk (a record running past its end, a short message record)
  makes that chunk go through rosbags' ``msgsrc``, which raises what rosbags raises.

Anything else — unchunked files, sqlite3, per-message compression, another reader
implementation — is read by rosbags itself (:func:`fast_messages` returns None).
test_mcap_chunks compares both on chunked, unchunked, lz4/zstd and damaged files.
"""

from __future__ import annotations

import heapq
import struct
from collections.abc import Collection, Iterator
from typing import Any

from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader
from rosbags.rosbag2 import storage_mcap as _mcap
from rosbags.rosbag2.reader import DirectoryReader

from . import rosbags_internals

#: opcode + record length
_RECORD = struct.Struct("<BQ")
#: a Message record's opcode, length, channel and log time (its sequence skipped)
_MESSAGE_HEAD = struct.Struct("<BQH4xQ")
_MESSAGE_OP = 0x05

Item = tuple[Connection, int, bytes]


def fast_batches(reader: Reader, conns: Collection[Connection], start: int | None,
                 stop: int | None) -> Iterator[list[Item]] | None:
    """``reader.messages(conns, start, stop)`` through the chunk walk, in batches (a
    chunk's messages, or fewer), or None when the bag is not one it reads (rosbags reads
    it then).  A read error is raised between two batches, after the messages rosbags
    yields before it."""
    storage = getattr(reader, "storage", None)
    if not conns or not reader.is_open or not rosbags_internals.USABLE:
        return None
    if type(storage) is _mcap.McapReader:
        return _storage_messages(storage, {c.id: c for c in conns}, list(conns), start, stop)
    if type(storage) is not DirectoryReader:
        return None
    if storage.metadata.compression_mode == "message" or not all(
            type(s) is _mcap.McapReader for s in storage.storages):
        return None
    return _directory_messages(storage, conns, start, stop)


def _directory_messages(directory: DirectoryReader, conns: Collection[Connection],
                        start: int | None, stop: int | None) -> Iterator[list[Item]]:
    """``DirectoryReader.messages`` (rosbags 0.11.9): the storage files one after the
    other, each storage connection mapped to the caller's."""
    for storage in directory.storages:
        connmap: dict[int, Connection] = {
            x.id: conn
            for x in storage.connections
            if (conn := next((y for y in conns
                              if y.topic == x.topic and y.msgtype == x.msgtype
                              and y.ext == x.ext
                              and (not x.digest or not y.digest or y.digest == x.digest)),
                             None)) is not None
        }
        storage_conns = [x for x in storage.connections if x.id in connmap]
        if not storage_conns:
            continue
        # (the walk hands out the caller's connections: no second pass over the messages)
        yield from _storage_messages(storage, connmap, storage_conns, start, stop)


def _storage_messages(storage: Any, channel_map: dict[int, Connection],
                      storage_conns: list[Connection], start: int | None,
                      stop: int | None) -> Iterator[list[Item]]:
    """``McapReader.messages`` of one file (``storage_conns``), each message with
    ``channel_map[its channel id]`` for its connection."""
    if not storage.chunks:
        # unchunked: rosbags' scan, one message at a time (an error may come after any)
        for conn, t_ns, data in storage.messages(storage_conns, start, stop):
            yield [(channel_map[conn.id], t_ns, data)]
        return
    assert storage.bio
    # rosbags' chunk selection, in file order
    chosen = [x for x in storage.chunks
              if (start is None or start < x.message_end_time + 1)
              and (stop is None or x.message_start_time < stop)
              and any(x.channel_count.get(cid, 0) for cid in channel_map)]
    # the order the merge takes the chunks up in: by first time, then file offset
    order = sorted(chosen, key=lambda x: (x.message_start_time, x.chunk_start_offset))
    for i, chunk in enumerate(order):
        lo = chunk.message_start_time if start is None else start
        hi = chunk.message_end_time + 1 if stop is None else stop
        items = _chunk_items(chunk, channel_map, lo, hi, storage.bio)
        nxt = order[i + 1] if i + 1 < len(order) else None
        # Concatenation equals the merge while every message of this chunk comes before
        # the next chunk's first time (its sentinel in rosbags' heap), and the chunks'
        # first times increase strictly (no tie between sentinels).
        if nxt is None or (nxt.message_start_time > chunk.message_start_time and (
                not items or items[-1][1] < nxt.message_start_time)):
            if items:
                yield items
            continue
        # from here on, rosbags' merge: this chunk's sorted messages (already loaded) and
        # the other chunks lazily, as rosbags would load them
        rest = [_mcap.msgsrc(x, channel_map,
                             x.message_start_time if start is None else start,
                             x.message_end_time + 1 if stop is None else stop, storage.bio)
                for x in order[i + 1:]]
        head = (_mcap.Msg(t, chunk.chunk_start_offset, c, d) for c, t, d in items)
        for t, offset, c, d in heapq.merge(head, *rest):
            if offset:
                assert c is not None and d is not None
                yield [(c, t, d)]
        return


def _chunk_items(chunk: Any, channel_map: dict[int, Connection], lo: int, hi: int,
                 bio: Any) -> list[Item]:
    """The chunk's messages on ``channel_map`` with ``lo <= t < hi``, sorted by time
    (stable), as rosbags' ``msgsrc`` loads them."""
    read_exact = _mcap.read_exact
    bio.seek(chunk.chunk_start_offset + 9 + 24)
    (crc,) = struct.unpack("<I", read_exact(bio, 4))
    bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    raw = _mcap.decompress(read_exact(bio, chunk.compressed_size), chunk.compression,
                           chunk.uncompressed_size, crc)
    items = _walk(raw, channel_map, lo, hi)
    if items is None:
        # something irregular: rosbags decides (its error, or its reading of the bytes)
        loaded = list(_mcap.msgsrc(chunk, channel_map, lo, hi, bio))[1:]
        return [(m.connection, m.timestamp, m.data) for m in loaded
                if m.connection is not None and m.data is not None]
    prev = -(2**63)
    for _, t, _ in items:
        if t < prev:
            items.sort(key=lambda m: m[1])  # stable, as rosbags' sorted()
            break
        prev = t
    return items


def _walk(raw: bytes, channel_map: dict[int, Connection], lo: int,
          hi: int) -> list[Item] | None:
    """The message records of a decompressed chunk; None when a record is irregular."""
    end = len(raw)
    pos = 0
    out: list[Item] = []
    append = out.append
    unpack_record = _RECORD.unpack_from
    unpack_message = _MESSAGE_HEAD.unpack_from
    get = channel_map.get
    try:
        while pos < end:
            if raw[pos] == _MESSAGE_OP:
                # one unpack for the record's length, channel and log time (a record too
                # short for it is irregular either way: size < 22, or beyond the end)
                _, size, cid, t_ns = unpack_message(raw, pos)
                nxt = pos + 9 + size
                if nxt > end or size < 22:
                    return None
                conn = get(cid)
                if conn is not None and lo <= t_ns < hi:
                    append((conn, t_ns, raw[pos + 31:nxt]))
            else:
                _, size = unpack_record(raw, pos)
                nxt = pos + 9 + size
                if nxt > end:
                    return None
            pos = nxt
    except struct.error:
        return None
    return out
