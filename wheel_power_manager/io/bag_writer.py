"""Write a new rosbag2 (MCAP by default, or sqlite3) that any ROS 2 tool can read.

Messages are serialized with the rosbags typestore (ROS 2 Jazzy standard types, plus any
type registered from an input bag's own definitions, e.g. ``can_msgs/msg/Frame``).  rclpy
messages are accepted too and serialized with ``rclpy.serialization`` (imported only then).

Writing is the replay's hottest I/O (~8 messages per control cycle), so
:meth:`BagWriter.channel` hands out a per-topic writer that skips rosbags' per-message
checks (a scan of the connection list) and, for MCAP, has compiled code frame and index the
record in a staging buffer (:mod:`.bag_journal`; :meth:`BagWriter.staged_channels` for
the replay's outputs, framed from their values) — the same bytes rosbags' ``McapWriter``
produces (tested).  ``metadata.yaml`` and the QoS profiles are written through
:func:`.bag_metadata.fast_metadata_dump` (ruamel's output, ~40 ms less per bag).

A recording must survive the replay failing half-way: :meth:`BagWriter.close` always writes
the index and ``metadata.yaml`` — the context manager closes (never aborts) on an exception —
and a sqlite3 bag is committed every few thousand messages so even a killed process leaves
the messages up to the last commit.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from ..errors import BagError
from . import rosbags_internals
from .bag_journal import ChunkIndex, McapQueue, StagedPlan
from .bag_metadata import fast_metadata_dump
from .typestore_lazy import make_lazy

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
#: a sqlite3 bag is committed this often (messages), bounding what a kill can lose
_SQLITE_COMMIT_EVERY = 5000

#: writes one serialized message on one topic: (receive time ns, CDR bytes)
ChannelWriter = Callable[[int, bytes], None]
#: writes messages at one time on several topics: (receive time ns, topic indices, CDRs)
MultiWriter = Callable[[int, Sequence[int], Sequence[bytes]], None]
#: writes one message on each of a fixed list of topics at one time: (receive time ns, CDRs)
FixedWriter = Callable[[int, Sequence[bytes]], None]


class BagWriter:
    """A rosbag2 being written at ``path`` (a directory that must not exist yet)."""

    def __init__(self, path: str | Path, *, storage: str = "mcap",
                 typestore: Typestore | None = None,
                 custom_data: Mapping[str, str] | None = None) -> None:
        if storage not in STORAGES:
            raise BagError(f"unknown storage {storage!r}; use one of {sorted(STORAGES)}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; choose another output or remove it")
        self.storage = storage
        self.typestore = make_lazy(typestore if typestore is not None
                                   else get_typestore(Stores.ROS2_JAZZY))
        self._custom = dict(custom_data or {})
        self._writer: Writer | None = None
        self._conns: dict[str, Connection] = {}
        self._types: dict[str, str] = {}
        self._counts: dict[str, int] = {}
        #: the queue of an MCAP bag's messages (None: written one by one through rosbags)
        self._queue: McapQueue | None = None
        self._since_commit = 0
        self._closed = False
        self._puts: dict[str, ChannelWriter] = {}

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def counts(self) -> dict[str, int]:
        """Messages written, by topic."""
        self._sync_counts()
        return self._counts

    def _sync_counts(self) -> None:
        if self._queue is not None:
            self._queue.flush()

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    def open(self) -> None:
        with fast_metadata_dump():  # (the QoS profiles rosbags writes: start-up)
            self._open()

    def _open(self) -> None:
        writer = Writer(self.path, version=9, storage_plugin=STORAGES[self.storage])
        for k, v in self._custom.items():
            writer.set_custom_data(k, v)
        try:
            writer.open()
        except Exception as exc:  # rosbags WriterError, OSError
            raise BagError(f"cannot create bag {self.path}: {exc}") from exc
        self._writer = writer
        if self._queue is not None:
            self._queue.open = True

    def set_custom_data(self, key: str, value: str) -> None:
        """Free-form key/value stored in metadata.yaml (replay settings, issues...)."""
        self._custom[key] = value
        if self._writer is not None:
            self._writer.set_custom_data(key, value)

    def add_topic(self, topic: str, msgtype: str, *, msgdef: str | None = None,
                  rihs01: str | None = None) -> None:
        """Declare a topic (idempotent).  Without ``msgdef`` the definition comes from the
        typestore, so the bag carries the full definition of every type it holds."""
        w = self._require_open()
        self._sync_counts()  # the queued messages go before anything else is written
        if topic in self._conns:
            if self._types[topic] != msgtype:
                raise BagError(f"{self.path}: topic {topic} already has type "
                               f"{self._types[topic]}, not {msgtype}")
            return
        try:
            with fast_metadata_dump():  # (its QoS profiles: ~0.5 ms a topic through ruamel)
                if msgdef is not None and rihs01:
                    conn = w.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01)
                else:
                    conn = w.add_connection(topic, msgtype, typestore=self.typestore)
        except Exception as exc:  # WriterError, unknown type in the store
            raise BagError(f"{self.path}: cannot add topic {topic} ({msgtype}): {exc}") from exc
        self._conns[topic] = conn
        self._types[topic] = msgtype
        self._counts[topic] = 0

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Serialize ``msg`` (a rosbags or rclpy message) and write it at ``t_ns``."""
        msgtype = getattr(msg, "__msgtype__", None)
        if isinstance(msgtype, str):
            if topic not in self._conns:
                self.add_topic(topic, msgtype)
            data = bytes(self.typestore.serialize_cdr(msg, msgtype))
        else:
            from rclpy.serialization import serialize_message

            if topic not in self._conns:
                raise BagError(f"{self.path}: declare {topic} with add_topic before writing "
                               f"rclpy messages to it")
            data = serialize_message(msg)
        self.write_raw(topic, t_ns, data)

    def write_raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """Write already-serialized CDR bytes on a declared topic."""
        self.channel(topic)(int(t_ns), data)

    def channel(self, topic: str) -> ChannelWriter:
        """The writer of one declared topic: ``put(t_ns, cdr_bytes)`` (``t_ns`` an int).
        Valid while the bag is open."""
        put = self._puts.get(topic)
        if put is not None:
            return put
        w = self._require_open()
        conn = self._conns.get(topic)
        if conn is None:
            raise BagError(f"{self.path}: topic {topic} was not declared")
        if self._puts_are_mcap:
            put = self._mcap_queue(w).single(conn.id, topic)
        else:
            put = self._plain_channel(w, conn, topic)
        self._puts[topic] = put
        return put

    def channels(self, topics: Sequence[str]) -> MultiWriter:
        """A writer of several declared topics at once: ``put(t_ns, indices, cdrs)`` writes
        each ``cdrs[k]`` on ``topics[indices[k]]``, in that order — the same bytes as one
        ``channel`` call per message, for less work per message (a cycle's outputs)."""
        singles = [self.channel(t) for t in topics]
        w = self._require_open()
        if self._puts_are_mcap:
            return self._mcap_queue(w).multi([self._conns[t].id for t in topics], topics)

        def put(t_ns: int, indices: Sequence[int], datas: Sequence[bytes]) -> None:
            for i, data in zip(indices, datas, strict=True):
                singles[i](t_ns, data)

        return put

    def fixed_channels(self, topics: Sequence[str]) -> FixedWriter:
        """A writer of one message on each of ``topics`` at once: ``put(t_ns, cdrs)`` writes
        ``cdrs[k]`` on ``topics[k]``, in that order — :meth:`channels` with the indices
        fixed (a cycle's commands, its status topics)."""
        singles = [self.channel(t) for t in topics]
        w = self._require_open()
        if self._puts_are_mcap:
            return self._mcap_queue(w).fixed([self._conns[t].id for t in topics], topics)

        def put(t_ns: int, datas: Sequence[bytes]) -> None:
            if len(datas) != len(singles):
                raise BagError(f"{self.path}: {len(datas)} messages for {len(singles)} "
                               f"topics")
            for single, data in zip(singles, datas, strict=True):
                single(t_ns, data)

        return put

    def staged_channels(self, topics: Sequence[str]) -> tuple[McapQueue, StagedPlan] | None:
        """For compiled code that frames the MCAP records of one message on each of
        ``topics`` itself (:mod:`.mcap_kernels`): the queue whose staging buffer takes them
        and the plan to commit them with; None when this bag's messages are not framed here
        (sqlite3, compression)."""
        for t in topics:
            self.channel(t)  # (declared, and the bag open)
        w = self._require_open()
        if not self._puts_are_mcap:
            return None
        queue = self._mcap_queue(w)
        return queue, queue.staged([self._conns[t].id for t in topics], topics)

    def _mcap_queue(self, w: Writer) -> McapQueue:
        if self._queue is None:
            self._queue = McapQueue(w, self._counts, str(self.path))
        return self._queue

    @property
    def _puts_are_mcap(self) -> bool:
        """Whether messages are framed here (MCAP, uncompressed, the pinned rosbags release
        whose McapWriter internals the stage writes into)."""
        w = self._require_open()
        return (rosbags_internals.USABLE and self.storage == "mcap"
                and w.compression_mode == CompressionMode.NONE
                and hasattr(w.storage, "chunk") and hasattr(w.storage, "channel_stats"))

    def _plain_channel(self, w: Writer, conn: Connection, topic: str) -> ChannelWriter:
        counts = self.counts
        sqlite = self.storage == "sqlite3"

        def put(t_ns: int, data: bytes) -> None:
            if self._writer is None:
                raise BagError(f"{self.path}: bag is not open for writing")
            try:
                w.write(conn, t_ns, data)
            except Exception as exc:  # WriterError, sqlite3.Error, OSError (disk full)
                raise BagError(f"{self.path}: cannot write to {topic}: {exc}") from exc
            counts[topic] += 1
            self._since_commit += 1
            if sqlite and self._since_commit >= _SQLITE_COMMIT_EVERY:
                self._commit()

        return put

    def _commit(self) -> None:
        # rosbags keeps one sqlite3 transaction for the whole bag; commit it in pieces.
        storage = getattr(self._writer, "storage", None)
        conn = getattr(storage, "conn", None)
        if conn is not None:
            conn.commit()
        self._since_commit = 0

    def close(self) -> None:
        """Write the index and metadata.yaml.  Safe to call twice and after a failure."""
        w = self._writer
        if w is None or self._closed:
            self._set_closed()
            return
        failed: BagError | None = None
        try:
            self._sync_counts()  # the queued messages
        except BagError as exc:
            failed = exc  # still finish the bag with what it has
        self._set_closed()
        self._closed = True
        try:
            with fast_metadata_dump():  # (metadata.yaml twice: ~40 ms through ruamel)
                w.close()
        except Exception as exc:
            raise BagError(f"{self.path}: cannot finish the bag: {exc}") from exc
        if failed is not None:
            raise failed

    def _set_closed(self) -> None:
        self._writer = None
        if self._queue is not None:
            self._queue.open = False  # its writers refuse messages from now on

    def _require_open(self) -> Writer:
        if self._writer is None:
            raise BagError(f"{self.path}: bag is not open for writing")
        return self._writer


def close_mcap_chunk(storage: Any, index: ChunkIndex | None) -> None:
    """``McapWriter.close_chunk`` of rosbags 0.11.9, byte for byte, with the message index
    from ``index`` (the chunk's records: channel, time, offset, in order; McapQueue) and any
    messages rosbags itself put in ``chunk.msgs``, packed per channel in numpy."""
    chunk = storage.chunk
    size = chunk.bio.tell()
    data: bytes | memoryview
    if storage.compression == "":
        # uncompressed (rosbags' compressor is the identity then): the chunk's bytes as
        # they are, without copying its megabyte first
        data = chunk.bio.getbuffer()
    else:
        data = storage.compressor(chunk.bio.getvalue())
    n_data = len(data)
    comp = storage.compression.encode()
    head = (struct.pack("<QQQII", chunk.message_start_time, chunk.message_end_time, size, 0,
                        len(comp)) + comp + struct.pack("<Q", n_data))
    out = storage.bio
    chunk_start = out.tell()
    out.write(struct.pack("<BQ", 0x06, len(head) + n_data))
    out.write(head)
    try:
        out.write(data)
    finally:
        if isinstance(data, memoryview):
            data.release()  # (the chunk's BytesIO is free again)
    chunk_end = out.tell()
    cids, ts, offs = _chunk_index(chunk.msgs, index)
    offsets: list[tuple[int, int]] = []
    # the message index: by channel, in the order of each channel's first message (rosbags'
    # dict order), each channel's (time, offset) pairs in record order
    for cid, pairs in _by_channel(cids, ts, offs):
        offsets.append((cid, out.tell()))
        out.write(struct.pack("<BQHI", 0x07, 6 + pairs.nbytes, cid, pairs.nbytes))
        out.write(pairs.tobytes())
    index_rec = BytesIO()
    index_rec.write(struct.pack("<QQQQI", chunk.message_start_time, chunk.message_end_time,
                                chunk_start, chunk_end - chunk_start, len(offsets) * 10))
    for cid, offset in offsets:
        index_rec.write(struct.pack("<HQ", cid, offset))
    index_rec.write(struct.pack("<QI", out.tell() - chunk_end, len(comp)) + comp)
    index_rec.write(struct.pack("<QQ", n_data, size))
    storage.chunks.append(index_rec)
    storage.chunk = type(chunk)(2**63 - 1, 0, BytesIO(), defaultdict(list))


def _by_channel(cids: npt.NDArray[np.int64], ts: npt.NDArray[np.int64],
                offs: npt.NDArray[np.int64]) -> list[tuple[int, npt.NDArray[np.uint64]]]:
    """Each channel of ``cids`` (in the order of its first record) with its records'
    (time, offset) pairs as little-endian uint64, in record order."""
    n = len(cids)
    if not n:
        return []
    if int(cids.min()) >= 0 and int(cids.max()) < 2**16:
        # (MCAP channel ids are uint16: a stable sort of 16-bit keys is numpy's radix sort,
        # ~20x faster on a chunk's ~10^4 records than a mask per channel)
        c16 = cids.astype(np.uint16)
        order = np.argsort(c16, kind="stable")
        run = c16[order]
        starts = np.flatnonzero(np.concatenate(([True], run[1:] != run[:-1])))
        ends = np.append(starts[1:], n)
        pairs = np.empty((n, 2), dtype="<u8")
        pairs[:, 0] = ts[order]
        pairs[:, 1] = offs[order]
        # (the first record of a channel's run is its first in the chunk: a stable sort)
        return [(int(run[starts[j]]), pairs[starts[j]:ends[j]])
                for j in np.argsort(order[starts], kind="stable").tolist()]
    out: list[tuple[int, npt.NDArray[np.uint64]]] = []
    ids, first = np.unique(cids, return_index=True)
    for cid in ids[np.argsort(first)].tolist():
        sel = cids == cid
        block = np.empty((int(np.count_nonzero(sel)), 2), dtype="<u8")
        block[:, 0] = ts[sel]
        block[:, 1] = offs[sel]
        out.append((cid, block))
    return out


def _chunk_index(msgs: Mapping[int, list[tuple[int, int]]], index: ChunkIndex | None
                 ) -> ChunkIndex:
    """``index`` and the (time, offset) lists of ``msgs`` by channel as one index in
    record order (the offsets' order)."""
    if not any(msgs.values()):
        if index is None:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, empty
        return index
    rows = [(cid, t, off) for cid, pairs in msgs.items() for t, off in pairs]
    extra = np.array(rows, dtype=np.int64).reshape(-1, 3).T
    if index is not None:
        extra = np.concatenate((np.vstack(index), extra), axis=1)
    order = np.argsort(extra[2], kind="stable")
    cids, ts, offs = extra[:, order]
    return cids, ts, offs
