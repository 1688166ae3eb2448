"""The MCAP message path of :class:`~.bag_writer.BagWriter`: every message is framed by
compiled code (:mod:`.mcap_kernels`) into a staging buffer that holds the current chunk's
messages, with their index (channel, time, offset) in a numpy table.

A replay writes ~8 messages per control cycle: the input copies as they arrive, and the
cycle's outputs, which the recorder hands over as values (:mod:`.bag_staged`) rather than as
bytes.  Framed and indexed by one Python step per message — the framing ``pack``, a list
append for the chunk's index, the counts — a message cost ~1.3 µs (cold code between two
control cycles); here a cycle's outputs are one compiled call and the chunk's index is built
from the table in a few numpy calls when the chunk closes.

The bytes are those ``McapWriter.write`` gives message by message (rosbags 0.11.9
internals; test_replay_io compares them over several chunks): the messages go into the
current chunk in the order they were put, and a chunk is closed right after the message
that takes it past ``McapWriter``'s size limit.  What is staged is moved into the chunk
(``flush``) before anything else touches the file (a topic added, the counts read, the bag
closed), so what the writer reports is always up to date.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import BagError
from .mcap_kernels import (
    BAD_BASE,
    BAD_SPACE,
    CHUNK_BYTES,
    N_STATE,
    RECORD_HEAD,
    SPLIT,
    ST_BASE,
    ST_NI,
    ST_POS,
    ST_REBASE,
    ST_SPLIT_NI,
    ST_SPLIT_POS,
    stage_raw,
)

#: an MCAP Message record: opcode, record length, channel id, sequence, log and publish time
MCAP_MESSAGE = struct.Struct("<BQHIQQ")
#: rosbags closes an MCAP chunk once it is larger than this (storage_mcap.McapWriter.write)
MCAP_CHUNK_BYTES = CHUNK_BYTES
#: the staging buffer's size: a chunk and a margin for the put that closes it (grown for a
#: larger message)
STAGE_BYTES = 2**20 + 2**17
#: records indexed per chunk at most, first guess (grown as needed)
INDEX_ROWS = 2**15

ChannelWriter = Callable[[int, bytes], None]
MultiWriter = Callable[[int, Sequence[int], Sequence[bytes]], None]
FixedWriter = Callable[[int, Sequence[bytes]], None]
#: a chunk's index: channel ids, times, offsets (in the order of the records)
ChunkIndex = tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]


class StagedPlan(tuple[int, ...]):
    """The channel ids of the messages compiled code stages at once (one each)."""

    __slots__ = ()


class McapQueue:
    """The staged messages of one open MCAP bag (``writer``: rosbags' ``Writer``)."""

    def __init__(self, writer: Any, counts: dict[str, int], path: str) -> None:
        self._w = writer
        self._storage = writer.storage
        self._counts = counts
        self._path = path
        #: False once the bag is closed (BagWriter sets it: a flag, not a call per put)
        self.open = True
        self._topics: dict[int, str] = {}
        #: the current chunk's records not yet in its BytesIO, and their index
        self.stage: npt.NDArray[np.uint8] = np.empty(STAGE_BYTES, dtype=np.uint8)
        self.index: npt.NDArray[np.int64] = np.empty((3, INDEX_ROWS), dtype=np.int64)
        self.state: npt.NDArray[np.int64] = np.zeros(N_STATE, dtype=np.int64)
        self.state[ST_SPLIT_POS] = -1
        # stage[0]'s offset in the chunk is read from the chunk before the first put, and
        # after each flush (something else may write to the chunk then, e.g. a channel)
        self.state[ST_REBASE] = 1
        #: the index of what earlier flushes moved into the current chunk
        self._moved: list[ChunkIndex] = []
        storage = self._storage
        # every chunk closes through here, with its index (BagWriter's closer)
        from .bag_writer import close_mcap_chunk

        storage.close_chunk = lambda: close_mcap_chunk(storage, self._take_index())

    # -- puts ---------------------------------------------------------------------------------
    def single(self, cid: int, topic: str) -> ChannelWriter:
        self._topics[cid] = topic
        put_raw = self.put_raw

        def put(t_ns: int, data: bytes) -> None:
            # put_raw's usual case inline (an input copied: ~2 per cycle, a Python call
            # less each); anything else goes through put_raw, which checks and raises
            if self.open and type(data) is bytes:
                code = stage_raw(self.stage, self.state, self.index, cid, t_ns, data)
                if code == 0:
                    return
                if code == SPLIT:
                    self.close_split()
                    return
            put_raw(cid, t_ns, data)

        return put

    def multi(self, cids: Sequence[int], topics: Sequence[str]) -> MultiWriter:
        for cid, topic in zip(cids, topics, strict=True):
            self._topics[cid] = topic
        all_cids = tuple(cids)

        def put(t_ns: int, indices: Sequence[int], datas: Sequence[bytes]) -> None:
            if len(indices) != len(datas):
                raise BagError(f"{self._path}: {len(datas)} messages for {len(indices)} "
                               f"topics")
            self._check_open()
            for i, data in zip(indices, datas, strict=True):
                self.put_raw(all_cids[i], t_ns, data)

        return put

    def fixed(self, cids: Sequence[int], topics: Sequence[str]) -> FixedWriter:
        """A writer of one message on each of ``cids`` at once: ``put(t_ns, cdrs)``."""
        for cid, topic in zip(cids, topics, strict=True):
            self._topics[cid] = topic
        plan = tuple(cids)
        k = len(plan)

        def put(t_ns: int, datas: Sequence[bytes]) -> None:
            if len(datas) != k:
                raise BagError(f"{self._path}: {len(datas)} messages for {k} topics")
            self._check_open()
            for cid, data in zip(plan, datas, strict=True):
                self.put_raw(cid, t_ns, data)

        return put

    def put_raw(self, cid: int, t_ns: int, data: bytes) -> None:
        """One message of CDR bytes on channel ``cid``."""
        if not self.open:
            raise BagError(f"{self._path}: bag is not open for writing")
        if type(data) is not bytes:
            data = bytes(data)  # (a memoryview, a bytearray: the kernel takes bytes)
        code = stage_raw(self.stage, self.state, self.index, cid, t_ns, data)
        for _ in range(3):  # (again after making room or reading the chunk's offset)
            if code == 0:
                return
            if code == SPLIT:
                self.close_split()
                return
            self.settle(code, RECORD_HEAD + len(data), 1)
            code = stage_raw(self.stage, self.state, self.index, cid, t_ns, data)
        raise BagError(f"{self._path}: cannot stage a message (code {code})")

    def settle(self, code: int, size: int, records: int) -> None:
        """After a compiled put that returned BAD_BASE or BAD_SPACE: make what it needs."""
        if code == BAD_BASE:
            self._set_base()
        elif code == BAD_SPACE:
            self.reserve(size, records)
        else:
            raise BagError(f"{self._path}: cannot stage a message (code {code})")

    def _check_open(self) -> None:
        if not self.open:
            raise BagError(f"{self._path}: bag is not open for writing")

    # -- compiled puts (bag_staged) -------------------------------------------------------------
    def staged(self, cids: Sequence[int], topics: Sequence[str]) -> StagedPlan:
        """The plan of puts staged by compiled code on ``cids`` (one message each)."""
        for cid, topic in zip(cids, topics, strict=True):
            self._topics[cid] = topic
        return StagedPlan(cids)

    def reserve(self, size: int, records: int) -> None:
        """Room for ``size`` more bytes and ``records`` more records on the stage (moving
        what is staged into the chunk when there is not, growing the stage for a larger
        message)."""
        self._check_open()
        if self.state[ST_REBASE]:
            self._set_base()
        st = self.state
        if st[ST_POS] + size > len(self.stage) or st[ST_NI] + records > self.index.shape[1]:
            self.flush()
            self._set_base()
            if size > len(self.stage):
                self.stage = np.empty(size + STAGE_BYTES, dtype=np.uint8)
            if records > self.index.shape[1]:
                self.index = np.empty((3, records + INDEX_ROWS), dtype=np.int64)

    # -- chunks -------------------------------------------------------------------------------
    def _set_base(self) -> None:
        self.state[ST_BASE] = self._storage.chunk.bio.tell()
        self.state[ST_REBASE] = 0

    def close_split(self) -> None:
        """A record took the chunk past its size: the chunk ends after it, the records
        after it start the next one."""
        st = self.state
        end, n = int(st[ST_SPLIT_POS]), int(st[ST_SPLIT_NI])
        self._move(end, n)
        self._storage.close_chunk()  # (the new chunk starts empty)
        pos, ni = int(st[ST_POS]), int(st[ST_NI])
        self.stage[:pos - end] = self.stage[end:pos]
        self.index[:, :ni - n] = self.index[:, n:ni]
        st[ST_POS], st[ST_NI], st[ST_BASE], st[ST_SPLIT_POS] = pos - end, ni - n, 0, -1

    def flush(self) -> None:
        """Move every message put into the current chunk."""
        st = self.state
        if st[ST_SPLIT_POS] >= 0:
            self.close_split()
        self._move(int(st[ST_POS]), int(st[ST_NI]))
        st[ST_POS] = st[ST_NI] = 0
        st[ST_REBASE] = 1

    def _move(self, end: int, n: int) -> None:
        """stage[:end] and the first ``n`` records' index into the current chunk, counted."""
        if not n and not end:
            return
        chunk = self._storage.chunk
        try:
            chunk.bio.write(self.stage.data[:end])
        except Exception as exc:  # (a BytesIO: memory)
            raise BagError(f"{self._path}: cannot write messages: {exc}") from exc
        if not n:
            return
        cids, ts, offs = (row[:n].copy() for row in self.index)
        self._moved.append((cids, ts, offs))
        self._times(chunk, int(ts.min()), int(ts.max()))
        w, storage, counts, topics = self._w, self._storage, self._counts, self._topics
        if int(cids.min()) >= 0 and int(cids.max()) < 2**16:
            # (channel ids are small: counted in one pass, not sorted as np.unique does)
            per_id = np.bincount(cids)
            ids = np.flatnonzero(per_id)
            k = per_id[ids]
        else:
            ids, k = np.unique(cids, return_counts=True)
        for cid, c in zip(ids.tolist(), k.tolist(), strict=True):
            storage.channel_stats[cid] += c
            w.counts[cid] += c
            counts[topics[cid]] += c

    def _take_index(self) -> ChunkIndex | None:
        """The index of the chunk being closed (what was moved into it), and a fresh one."""
        moved, self._moved = self._moved, []
        if not moved:
            return None
        if len(moved) == 1:
            return moved[0]
        cids, ts, offs = (np.concatenate(parts) for parts in zip(*moved, strict=True))
        return cids, ts, offs

    def _times(self, chunk: Any, lo: int, hi: int) -> None:
        """The first and last message times of the chunk, the file and the bag."""
        w, storage = self._w, self._storage
        if lo < chunk.message_start_time:
            chunk.message_start_time = lo
        if hi > chunk.message_end_time:
            chunk.message_end_time = hi
        if lo < storage.message_start_time:
            storage.message_start_time = lo
        if hi > storage.message_end_time:
            storage.message_end_time = hi
        if lo < w.min_timestamp:
            w.min_timestamp = lo
        if hi > w.max_timestamp:
            w.max_timestamp = hi
