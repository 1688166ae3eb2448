"""The replay's input path after its speed pass against the forms it replaces: the MCAP
record walk (one unpack per message record) against the two-unpack walk, the readers'
one-pass batches against their messages, the batch parse + decode against decoding one
message at a time (samples, stamp checks and drop tallies), the odometry parser that keeps
a layout against the function."""

from __future__ import annotations

import random
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from replay_helpers import DB3, MCAP, copy_bag, read_all

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.io import mcap_chunks
from wheel_power_manager.io.bag_cdr import OdometryParser, parse_odometry_speed
from wheel_power_manager.io.bag_inputs import InputRouter
from wheel_power_manager.io.bag_reader import BagMessage, BagReader
from wheel_power_manager.io.bag_replay import _read_ahead
from wheel_power_manager.replay.events import ImuSample, WheelSample

VEHICLE = load_vehicle("man_10t_8x8")
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<BQHIQQ")


def walk_before(raw: bytes, channel_map: dict[int, Any], lo: int,
                hi: int) -> list[tuple[Any, int, bytes]] | None:
    """The record walk as it was (a record header, then the message header)."""
    end, pos, out = len(raw), 0, []
    try:
        while pos < end:
            op, size = _RECORD.unpack_from(raw, pos)
            nxt = pos + 9 + size
            if nxt > end:
                return None
            if op == 0x05:
                if size < 22:
                    return None
                _, _, cid, _, t_ns, _ = _MESSAGE.unpack_from(raw, pos)
                conn = channel_map.get(cid)
                if conn is not None and lo <= t_ns < hi:
                    out.append((conn, t_ns, raw[pos + 31:nxt]))
            pos = nxt
    except struct.error:
        return None
    return out


def _message(cid: int, t: int, payload: bytes) -> bytes:
    return _RECORD.pack(0x05, 22 + len(payload)) + struct.pack("<HIQQ", cid, 7, t, t) + payload


def _chunk(rng: random.Random) -> bytes:
    """Message records (some of an unused channel), other records, and now and then a
    damaged end: a record header cut short, a length past the end, a too-short message."""
    out = b""
    for _ in range(rng.randint(0, 12)):
        kind = rng.random()
        if kind < 0.7:
            out += _message(rng.choice((1, 2, 3)), rng.randint(0, 100), rng.randbytes(
                rng.randint(0, 40)))
        else:
            out += _RECORD.pack(rng.choice((0x03, 0x04, 0x07)), 5) + rng.randbytes(5)
    damage = rng.random()
    if damage < 0.1:
        out += _message(1, 5, b"abc")[:rng.randint(1, 30)]  # cut inside its header
    elif damage < 0.2:
        out += _RECORD.pack(0x05, 10**6) + b"\x00" * 30  # runs past the chunk
    elif damage < 0.3:
        out += _RECORD.pack(0x05, rng.randint(0, 21)) + b"\x00" * rng.randint(0, 40)
    elif damage < 0.35:
        out += bytes([0x05])  # an opcode alone
    return out


def test_record_walk_equals_the_walk_it_replaces() -> None:
    rng = random.Random(7)
    channel_map: dict[int, Any] = {1: "a", 2: "b"}
    irregular = regular = 0
    for _ in range(3000):
        raw = _chunk(rng)
        lo, hi = rng.choice(((0, 101), (20, 80), (50, 50)))
        want = walk_before(raw, channel_map, lo, hi)
        assert mcap_chunks._walk(raw, channel_map, lo, hi) == want
        irregular += want is None
        regular += bool(want)
    assert irregular > 300 and regular > 1000  # both kinds were tried


@pytest.mark.parametrize("bags", [[MCAP], [DB3], [DB3, MCAP]])
def test_reader_batches_are_its_messages_and_rosbags(bags: list[Path]) -> None:
    with BagReader(bags) as r:
        batches = list(r.batches())
        flat = [m for b in batches for m in b]
        assert all(type(m) is BagMessage for m in flat)
        src = r._sources[0]
        items = [i for b in src.item_batches(r._conns[0], None, None) for i in b]
        assert [(t, c, d) for c, t, d in items] == [
            i for b in src.batches(r._conns[0], None, None) for i in b]
    if len(bags) == 1:
        assert [(m.topic, m.t_ns, m.data) for m in flat] == read_all(bags[0])
        assert {m.source for m in flat} == {0}
    else:
        ref = sorted([(t, i, k, topic, d) for i, b in enumerate(bags)
                      for k, (topic, t, d) in enumerate(read_all(b))])
        assert [(m.t_ns, m.source, m.topic, m.data) for m in flat] == [
            (t, i, topic, d) for t, i, _, topic, d in ref]
    with BagReader(bags) as r:
        assert [tuple(m) for m in r.messages()] == [tuple(m) for m in flat]


def _same_event(a: Any, b: Any) -> bool:
    if type(a) is not type(b) or len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray)
                    and np.array_equal(x, y, equal_nan=True)):
                return False
        elif x != y and not (x != x and y != y):  # NaN stamps do not occur; NaN == NaN
            return False
    return True


def _decode_all(msgs: list[BagMessage], deserialize: Any, batched: bool
                ) -> tuple[list[list[Any]], InputRouter]:
    with BagReader([MCAP]) as r:
        topics = r.topics
    router = InputRouter(VEHICLE, topics, deserialize=deserialize)
    events: list[list[Any]] = []
    if batched:
        for batch in _read_ahead(iter([msgs])):
            for m, fast in zip(batch, router.parse_ahead(batch), strict=True):
                events.append(router.decode_parsed(m, fast))
    else:
        events = [router.decode(m) for m in msgs]
    return events, router


def test_batch_parse_and_decode_equal_decoding_one_by_one(tmp_path: Path) -> None:
    # stamps going backwards and repeating (dropped by the fast path's inlined check)
    def edit(topic: str, t_ns: int, msg: Any) -> Any:
        k = t_ns // 10_000_000 % 1000
        stamp = msg.header.stamp if topic in ("/wheel_states", "/imu/data") else None
        if stamp is not None and k in (300, 301, 302):
            stamp.sec -= 1
        elif stamp is not None and k in (420, 640) and stamp.nanosec >= 10_000_000:
            stamp.nanosec -= 10_000_000  # the previous wheel message's stamp
        return msg

    bag = copy_bag([MCAP], tmp_path / "stamps", edit=edit)
    with BagReader([bag]) as r:
        msgs = list(r.messages())
        batched, rb = _decode_all(msgs, r.deserialize, True)
        single, rs = _decode_all(msgs, r.deserialize, False)
    assert len(batched) == len(single) == len(msgs)
    for a, b in zip(batched, single, strict=True):
        assert len(a) == len(b) and all(_same_event(x, y) for x, y in zip(a, b, strict=True))
    kinds = {type(e) for evs in batched for e in evs}
    assert {WheelSample, ImuSample} <= kinds
    assert rb.dropped == rs.dropped
    assert {kind for _, kind in rb.dropped} >= {"backwards", "duplicate_stamp"}
    assert rb.summary() == rs.summary()


def test_fast_path_drops_are_the_slow_paths() -> None:
    """Samples of the fast parsers, out of order: the same tallies and notes as the same
    messages through rosbags and the adapters (the fast parsers switched off)."""
    with BagReader([MCAP]) as r:
        msgs = [m for m in r.messages() if m.topic in ("/wheel_states", "/imu/data")][:400]
        # every 50th message again: a repeated stamp, then one going backwards
        shuffled = []
        for k, m in enumerate(msgs):
            shuffled.append(m)
            if k % 50 == 49:
                shuffled += [m, msgs[k - 3]]
        fast, rf = _decode_all(shuffled, r.deserialize, True)
        router = InputRouter(VEHICLE, r.topics, deserialize=r.deserialize)
        slow = [router.decode_parsed(m, None) for m in shuffled]
    assert [len(e) for e in fast] == [len(e) for e in slow]
    assert rf.dropped == router.dropped
    assert sum(t.count for t in rf.dropped.values()) == 2 * (400 // 50)


def test_odometry_parser_equals_the_function_on_every_message_and_damage() -> None:
    with BagReader([MCAP]) as r:
        odoms = [m.data for m in r.messages() if m.msgtype == "nav_msgs/msg/Odometry"]
    assert len(odoms) > 50
    rng = random.Random(3)
    sample = odoms[10]
    at = len(sample) - 8 * (36 + 6) + 0  # twist.twist.linear.x: after pose and its cov.
    assert struct.unpack_from("<d", sample, at)[0] == parse_odometry_speed(sample)[1]  # type: ignore[index]

    def damaged(d: bytes) -> bytes:
        b = bytearray(d)
        kind = rng.randrange(8)
        if kind == 0:
            struct.pack_into("<I", b, 8, 1_000_000_000 + rng.randrange(5))  # nanosec
        elif kind == 1:
            struct.pack_into("<d", b, at, rng.choice((float("nan"), float("inf"), 1e9)))
        elif kind == 2:
            struct.pack_into("<ii", b, 4, 0, 0)  # an unset stamp
        elif kind == 3:
            b[1] = 0  # big-endian CDR
        elif kind == 4:
            return bytes(b[:-rng.randint(1, 20)])
        elif kind == 5:
            b[17] ^= 0x20  # another frame_id
        elif kind == 6:
            return bytes(b) + b"\x00" * rng.randint(1, 9)
        return bytes(b)

    parser = OdometryParser()
    stream = [odoms[i % len(odoms)] if rng.random() < 0.6 else damaged(odoms[i % len(odoms)])
              for i in range(2000)]
    accepted = 0
    for d in stream:
        want = parse_odometry_speed(d)
        assert parser.parse(d) == want
        accepted += want is not None
    assert 900 < accepted < 1900
    assert parser._known is not None  # the known layout was taken
