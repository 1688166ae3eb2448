"""The MCAP chunk walk (wheel_power_manager.io.mcap_chunks) against rosbags' reader: the same
messages in the same order, and the same error after the same messages, on chunked and
unchunked files, uncompressed, lz4 and zstd chunks, overlapping and unsorted chunks,
damaged chunks."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import lz4.frame
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from wheel_power_manager.io import mcap_chunks
from wheel_power_manager.io.bag_reader import BagReader
from wheel_power_manager.io.mcap_chunks import fast_batches

try:
    from compression import zstd as _zstd  # type: ignore[import-not-found]
except ImportError:
    from backports import zstd as _zstd  # type: ignore[no-redef]

MAGIC = b"\x89MCAP0\r\n"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
COMPRESS: dict[str, Callable[[bytes], bytes]] = {
    "": lambda b: b, "lz4": lambda b: bytes(lz4.frame.compress(b)),
    "zstd": lambda b: bytes(_zstd.compress(b))}


def _str(s: str) -> bytes:
    raw = s.encode()
    return struct.pack("<I", len(raw)) + raw


def _rec(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _string_msg(text: str) -> bytes:
    return b"\x00\x01\x00\x00" + _str(text + "\x00")


#: (channel id, log time, payload) of one message
Msg = tuple[int, int, bytes]


def write_mcap(path: Path, chunks: Sequence[Sequence[Msg]], *, compression: str = "",
               chunked: bool = True, damage: Callable[[bytearray, list[int]], None] | None = None
               ) -> Path:
    """A ros2-profile MCAP with two std_msgs/String channels; each inner list one chunk
    (chunk bounds from its messages), or, unchunked, every message in the data section."""
    schema = _rec(0x03, struct.pack("<H", 1) + _str("std_msgs/msg/String") + _str("ros2msg")
                  + _str("string data"))
    channels = [_rec(0x04, struct.pack("<HH", cid, 1) + _str(topic) + _str("cdr")
                     + struct.pack("<I", 0)) for cid, topic in ((1, "/a"), (2, "/b"))]
    out = bytearray(MAGIC + _rec(0x01, _str("ros2") + _str("test")) + schema + b"".join(
        channels))
    index: list[bytes] = []
    starts: list[int] = []
    for msgs in chunks:
        records = bytearray()
        offsets: dict[int, list[tuple[int, int]]] = {}
        for cid, t, data in msgs:
            offsets.setdefault(cid, []).append((t, len(records)))
            records += _rec(0x05, struct.pack("<HIQQ", cid, 0, t, t) + data)
        if not chunked:
            out += records
            continue
        lo, hi = min(t for _, t, _ in msgs), max(t for _, t, _ in msgs)
        comp = COMPRESS[compression](bytes(records))
        body = (struct.pack("<QQQI", lo, hi, len(records), zlib.crc32(records))
                + _str(compression) + struct.pack("<Q", len(comp)) + comp)
        start = len(out)
        starts.append(start)
        out += _rec(0x06, body)
        chunk_len = len(out) - start
        mi_offsets = {}
        mi_start = len(out)
        for cid, entries in sorted(offsets.items()):
            mi_offsets[cid] = len(out)
            flat = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            out += _rec(0x07, struct.pack("<HI", cid, len(flat)) + flat)
        mi_map = b"".join(struct.pack("<HQ", c, o) for c, o in mi_offsets.items())
        index.append(_rec(0x08, struct.pack("<QQQQ", lo, hi, start, chunk_len)
                          + struct.pack("<I", len(mi_map)) + mi_map
                          + struct.pack("<Q", len(out) - mi_start) + _str(compression)
                          + struct.pack("<QQ", len(comp), len(records))))
    out += _rec(0x0F, struct.pack("<I", 0))
    summary = len(out) if chunked else 0
    if chunked:
        out += schema + b"".join(channels) + b"".join(index)
    out += _rec(0x02, struct.pack("<QQI", summary, 0, 0)) + MAGIC
    if damage is not None:
        damage(out, starts)
    path.write_bytes(bytes(out))
    return path


def _payloads(n: int, cid: int, t0: int, step: int) -> list[Msg]:
    return [(cid, t0 + i * step, _string_msg(f"m{cid}-{i}-" + "x" * (i % 7))) for i in range(n)]


def _interleaved(n: int, t0: int) -> list[Msg]:
    return sorted(_payloads(n, 1, t0, 10) + _payloads(n, 2, t0 + 5, 10), key=lambda m: m[1])


def _read(reader: Reader, fast: bool, conns: Sequence[Any], start: int | None,
          stop: int | None) -> tuple[list[tuple[int, int, bytes]], str]:
    """(messages as (channel, time, bytes), the error raised after them or "")."""
    got: list[tuple[int, int, bytes]] = []
    try:
        if fast:
            batches = fast_batches(reader, conns, start, stop)
            assert batches is not None
            for batch in batches:
                got += [(c.id, t, bytes(d)) for c, t, d in batch]
        else:
            for c, t, d in reader.messages(conns, start, stop):
                got.append((c.id, t, bytes(d)))
    except Exception as exc:  # the comparison is of what each raises
        return got, f"{type(exc).__name__}: {exc}"
    return got, ""


def assert_same_as_rosbags(path: Path, *, expect_messages: bool = True) -> None:
    with Reader(path) as reader:
        conns = list(reader.connections)
        t0, t1 = reader.start_time, reader.end_time
        mid = (t0 + t1) // 2
        for sel in (conns, conns[:1], conns[1:]):
            for start, stop in ((None, None), (mid, None), (None, mid), (t0 + 7, mid + 3),
                                (t1 + 10, None)):
                ref = _read(reader, False, sel, start, stop)
                got = _read(reader, True, sel, start, stop)
                assert got == ref, (sel, start, stop)
        if expect_messages:
            assert _read(reader, False, conns, None, None)[0]


CHUNKS = [_interleaved(40, 1_000), _interleaved(30, 2_000), _interleaved(50, 3_000)]


@pytest.mark.parametrize("compression", ["", "lz4", "zstd"])
def test_chunked_files_read_as_rosbags_reads_them(tmp_path: Path, compression: str) -> None:
    path = write_mcap(tmp_path / "c.mcap", CHUNKS, compression=compression)
    assert_same_as_rosbags(path)
    with Reader(path) as reader:
        batches = fast_batches(reader, reader.connections, None, None)
        assert batches is not None
        # a chunk's messages come in one batch
        assert [len(b) for b in batches] == [len(c) for c in CHUNKS]


def test_unchunked_file_is_read_by_rosbags(tmp_path: Path) -> None:
    assert_same_as_rosbags(write_mcap(tmp_path / "u.mcap", CHUNKS, chunked=False))


def test_overlapping_and_unsorted_chunks_keep_rosbags_order(tmp_path: Path,
                                                            monkeypatch: Any) -> None:
    # chunk 2 overlaps chunk 1 in time; chunk 3's messages are not in time order; chunk 4
    # starts at the time chunk 3 starts; chunk order in the file is not time order
    overlap = [_interleaved(30, 1_000), _interleaved(30, 1_150),
               list(reversed(_interleaved(20, 5_000))), _interleaved(5, 5_000),
               _interleaved(10, 500)]
    loads: list[int] = []
    msgsrc = mcap_chunks._mcap.msgsrc

    def counted(chunk: Any, *args: Any) -> Any:
        loads.append(chunk.chunk_start_offset)
        return msgsrc(chunk, *args)

    monkeypatch.setattr(mcap_chunks._mcap, "msgsrc", counted)
    path = write_mcap(tmp_path / "o.mcap", overlap)
    assert_same_as_rosbags(path)
    for chunks, merged in ((path, True), (write_mcap(tmp_path / "s.mcap", CHUNKS), False)):
        loads.clear()
        with Reader(chunks) as reader:
            assert _read(reader, True, reader.connections, None, None)[0]
        # the overlap goes through rosbags' merge; chunks in time order do not
        assert bool(loads) == merged
    # equal times across channels and chunks
    ties = [[(1, 100, _string_msg("a")), (2, 100, _string_msg("b"))],
            [(2, 100, _string_msg("c")), (1, 200, _string_msg("d"))]]
    assert_same_as_rosbags(write_mcap(tmp_path / "t.mcap", ties))


def _flip_byte(where: Callable[[list[int]], int]) -> Callable[[bytearray, list[int]], None]:
    def damage(out: bytearray, starts: list[int]) -> None:
        out[where(starts)] ^= 0xFF
    return damage


@pytest.mark.parametrize("compression", ["", "lz4", "zstd"])
def test_damaged_chunk_raises_what_rosbags_raises_after_the_same_messages(
        tmp_path: Path, compression: str) -> None:
    # a byte inside the second chunk's data (a checksum mismatch or a decompression error)
    damage = _flip_byte(lambda starts: starts[1] + 9 + 40 + len(compression) + 30)
    path = write_mcap(tmp_path / "d.mcap", CHUNKS, compression=compression, damage=damage)
    with Reader(path) as reader:
        ref = _read(reader, False, reader.connections, None, None)
        assert ref[1] and len(ref[0]) == len(CHUNKS[0])
    assert_same_as_rosbags(path)


def test_irregular_record_inside_a_chunk_goes_through_rosbags(tmp_path: Path) -> None:
    def long_record(out: bytearray, starts: list[int]) -> None:
        # the first record of the second chunk claims to run past the chunk; the checksum
        # (of the records) is cleared so that the bytes reach the record walk
        body = starts[1] + 9
        struct.pack_into("<I", out, body + 24, 0)
        first = body + 40  # the first record: opcode, then its length
        struct.pack_into("<Q", out, first + 1, 10**6)
    path = write_mcap(tmp_path / "i.mcap", CHUNKS, damage=long_record)
    with Reader(path) as reader:
        assert _read(reader, False, reader.connections, None, None)[1]
    assert_same_as_rosbags(path)


def test_rosbags_written_bags_multi_chunk_and_zstd(tmp_path: Path) -> None:
    String = TYPESTORE.types["std_msgs/msg/String"]
    for mode in (CompressionMode.NONE, CompressionMode.STORAGE):
        bag = tmp_path / f"bag_{mode.name}"
        writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
        if mode != CompressionMode.NONE:
            writer.set_compression(mode, CompressionFormat.ZSTD)
        with writer:
            a = writer.add_connection("/a", String.__msgtype__, typestore=TYPESTORE)
            b = writer.add_connection("/b", String.__msgtype__, typestore=TYPESTORE)
            for i in range(300):  # ~3 MB: several 1 MiB chunks
                data = TYPESTORE.serialize_cdr(String(data="y" * 10_000 + str(i)),
                                               String.__msgtype__)
                writer.write(a if i % 3 else b, 1_000 + 7 * i, data)
        assert_same_as_rosbags(bag)
        with Reader(bag) as reader:
            batches = fast_batches(reader, reader.connections, None, None)
            assert batches is not None and len(list(batches)) >= 3


def test_bag_reader_batches_equal_its_messages_and_rosbags(tmp_path: Path) -> None:
    path = write_mcap(tmp_path / "c.mcap", CHUNKS, compression="lz4")
    with Reader(path) as reader:
        ref = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    with BagReader([path]) as br:
        flat = [(m.topic, m.t_ns, m.data) for b in br.batches() for m in b]
        assert flat == ref
        assert [(m.topic, m.t_ns, m.data) for m in br.messages()] == ref
        assert not br.issues


def test_not_an_mcap_reader_is_left_to_rosbags(tmp_path: Path) -> None:
    db3 = Path(__file__).parent / "data" / "bags" / "drive_8x8_db3"
    with Reader(db3) as reader:
        assert fast_batches(reader, reader.connections, None, None) is None


def test_another_rosbags_release_is_read_by_rosbags_itself(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """The chunk walk leans on rosbags 0.11.9's reader internals: under any other release
    it stands aside (None) and rosbags reads the bag."""
    path = write_mcap(tmp_path / "c.mcap", CHUNKS)
    with Reader(path) as reader:
        assert fast_batches(reader, reader.connections, None, None) is not None
        monkeypatch.setattr("wheel_power_manager.io.rosbags_internals.USABLE", False)
        assert fast_batches(reader, reader.connections, None, None) is None
