"""The MCAP message path of :class:`~.bag_writer.BagWriter`: messages are queued and framed
in batches.

A replay writes ~4 messages per control cycle (the input copies as they arrive, the cycle's
outputs), each a few µs of Python through rosbags' ``McapWriter.write`` — and a few µs even
as the minimal framing, because between two messages the whole control cycle runs and the
framing code is cold again.  Queued (one ``list.append`` per message) and framed a few
hundred at a time in one loop, a message costs a fraction of that.

The bytes are those ``McapWriter.write`` gives message by message (rosbags 0.11.9
internals; test_replay_io compares them over several chunks): the messages go into the
current chunk in the order they were put, and a chunk is closed right after the message
that takes it past ``McapWriter``'s size limit.  The queue is flushed before anything else
touches the file (a topic added, the counts read, the bag closed), so what the writer
reports is always up to date.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any

from ..errors import BagError

#: an MCAP Message record: opcode, record length, channel id, sequence, log and publish time
MCAP_MESSAGE = struct.Struct("<BQHIQQ")
#: rosbags closes an MCAP chunk once it is larger than this (storage_mcap.McapWriter.write)
MCAP_CHUNK_BYTES = 2**20
#: messages queued before they are framed (bounded memory: a few hundred kB at most)
QUEUE = 256

ChannelWriter = Callable[[int, bytes], None]
MultiWriter = Callable[[int, Sequence[int], Sequence[bytes]], None]
FixedWriter = Callable[[int, Sequence[bytes]], None]


class McapQueue:
    """Queued messages of one open MCAP bag (``writer``: rosbags' ``Writer``)."""

    def __init__(self, writer: Any, counts: dict[str, int], path: str) -> None:
        self._w = writer
        self._storage = writer.storage
        self._counts = counts
        self._path = path
        #: False once the bag is closed (BagWriter sets it: a flag, not a call per put)
        self.open = True
        #: (receive time, channel ids, CDRs) of each put not framed yet
        self._queue: list[tuple[int, Sequence[int], Sequence[bytes]]] = []
        self._topics: dict[int, str] = {}

    def single(self, cid: int, topic: str) -> ChannelWriter:
        self._topics[cid] = topic
        queue = self._queue
        cids = (cid,)

        def put(t_ns: int, data: bytes) -> None:
            if not self.open:
                raise BagError(f"{self._path}: bag is not open for writing")
            queue.append((t_ns, cids, (data,)))
            if len(queue) >= QUEUE:
                self.flush()

        return put

    def multi(self, cids: Sequence[int], topics: Sequence[str]) -> MultiWriter:
        for cid, topic in zip(cids, topics, strict=True):
            self._topics[cid] = topic
        queue = self._queue
        #: the channel ids of each batch's messages, by its indices
        plans: dict[tuple[int, ...], tuple[int, ...]] = {}
        all_cids = tuple(cids)

        def put(t_ns: int, indices: Sequence[int], datas: Sequence[bytes]) -> None:
            if not self.open:
                raise BagError(f"{self._path}: bag is not open for writing")
            key = indices if isinstance(indices, tuple) else tuple(indices)
            plan = plans.get(key)
            if plan is None:
                plan = plans[key] = tuple(all_cids[i] for i in key)
            if len(plan) != len(datas):
                raise BagError(f"{self._path}: {len(datas)} messages for {len(plan)} topics")
            queue.append((t_ns, plan, tuple(datas)))
            if len(queue) >= QUEUE:
                self.flush()

        return put

    def fixed(self, cids: Sequence[int], topics: Sequence[str]) -> FixedWriter:
        """A writer of one message on each of ``cids`` at once: ``put(t_ns, cdrs)`` (the
        plan fixed once, not looked up per call)."""
        for cid, topic in zip(cids, topics, strict=True):
            self._topics[cid] = topic
        queue = self._queue
        plan = tuple(cids)
        k = len(plan)

        def put(t_ns: int, datas: Sequence[bytes]) -> None:
            if not self.open:
                raise BagError(f"{self._path}: bag is not open for writing")
            if len(datas) != k:
                raise BagError(f"{self._path}: {len(datas)} messages for {k} topics")
            # a tuple is kept as it is (immutable), anything else copied
            queue.append((t_ns, plan, datas if type(datas) is tuple else tuple(datas)))
            if len(queue) >= QUEUE:
                self.flush()

        return put

    def flush(self) -> None:
        """Frame every queued message into the current chunk (closing full chunks)."""
        queue = self._queue
        if not queue:
            return
        w, storage = self._w, self._storage
        pack = MCAP_MESSAGE.pack
        #: puts by their channel ids (counted per put, not per message)
        tally: dict[Sequence[int], int] = {}
        chunk = storage.chunk
        bio = chunk.bio
        msgs = chunk.msgs
        offset = bio.tell()
        parts: list[bytes] = []
        extend = parts.extend
        lo, hi = chunk.message_start_time, chunk.message_end_time
        try:
            for t_ns, cids, datas in queue:
                tally[cids] = tally.get(cids, 0) + 1
                # the put's messages share its time: the chunk's first and last times are
                # updated once per put, after its messages (``start``: where this put's
                # messages in the current chunk begin)
                start = offset
                for cid, data in zip(cids, datas, strict=True):
                    msgs[cid].append((t_ns, offset))
                    n = len(data)
                    extend((pack(5, 22 + n, cid, 0, t_ns, t_ns), data))
                    offset += 31 + n
                    if offset > MCAP_CHUNK_BYTES:
                        if t_ns < lo:
                            lo = t_ns
                        if t_ns > hi:
                            hi = t_ns
                        bio.write(b"".join(parts))
                        parts.clear()
                        self._times(chunk, lo, hi)
                        storage.close_chunk()
                        chunk = storage.chunk  # a new one
                        bio = chunk.bio
                        msgs = chunk.msgs
                        start = offset = bio.tell()
                        lo, hi = chunk.message_start_time, chunk.message_end_time
                if offset != start:  # some of the put's messages are in the current chunk
                    if t_ns < lo:
                        lo = t_ns
                    if t_ns > hi:
                        hi = t_ns
            bio.write(b"".join(parts))
            self._times(chunk, lo, hi)
        except Exception as exc:  # OSError (disk full)
            raise BagError(f"{self._path}: cannot write messages: {exc}") from exc
        finally:
            queue.clear()
            stats, bag_counts, counts, topics = (storage.channel_stats, w.counts, self._counts,
                                                 self._topics)
            for cids, k in tally.items():
                for cid in cids:
                    stats[cid] += k
                    bag_counts[cid] += k
                    counts[topics[cid]] += k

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
