"""The read-ahead's JointState and Imu batch parses (wheel_power_manager.io.bag_cdr_batch)
against JointStateParser.parse / parse_imu on each message in order: the same results and
the same parser state, on the test bags' messages and on damaged, out-of-range and
other-layout copies mixed in."""

from __future__ import annotations

import math
import random
import struct

from replay_helpers import DB3, MCAP, TYPESTORE

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.io.bag_cdr import JointStateParser, parse_imu
from wheel_power_manager.io.bag_cdr_batch import MIN_BATCH, parse_imus, parse_joint_states
from wheel_power_manager.io.bag_reader import BagReader

VEHICLE = load_vehicle("man_10t_8x8")


def _joint_states() -> list[bytes]:
    with BagReader([DB3, MCAP]) as r:
        return [m.data for m in r.messages() if m.msgtype == "sensor_msgs/msg/JointState"]


def _parsers(first: bytes, joints: tuple[str, ...]) -> tuple[JointStateParser,
                                                             JointStateParser]:
    names = list(TYPESTORE.deserialize_cdr(first, "sensor_msgs/msg/JointState").name)
    a, b = JointStateParser(joints), JointStateParser(joints)
    a.learn(first, names)
    b.learn(first, names)
    return a, b


def _same(got: list[object], want: list[object]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert (g is None) == (w is None)
        if g is not None and w is not None:
            assert isinstance(g, tuple) and isinstance(w, tuple)
            assert g[0] == w[0]
            for x, y in zip(g[1:], w[1:], strict=True):
                assert x.dtype == y.dtype and x.shape == y.shape
                assert x.tobytes() == y.tobytes()


def _damaged(data: bytes, vel: int, eff: int) -> list[bytes]:
    return [data[:-8], data + b"\x00" * 8,
            data[:8] + struct.pack("<I", 2_000_000_000) + data[12:],  # nanoseconds
            data[:vel] + struct.pack("<d", math.nan) + data[vel + 8:],
            data[:vel] + struct.pack("<d", 1e9) + data[vel + 8:],  # beyond the bound
            data[:eff + 8] + struct.pack("<d", math.inf) + data[eff + 16:],
            data[:eff] + struct.pack("<I", 3) + data[eff + 4:],  # effort count
            data[:4] + bytes(8) + data[12:],  # zero stamp: accepted, stamp None
            b"\x01\x00" + data[2:],  # big-endian marker
            data[:16] + b"X" + data[17:]]  # another frame_id / names


def _layout(p: JointStateParser) -> object:
    lay = p.layout
    return None if lay is None else (*lay[:4], lay[4].format)


def test_batch_parse_equals_parse_in_order() -> None:
    datas = _joint_states()
    assert len(datas) > 100
    rng = random.Random(3)
    for joints in (VEHICLE.joint_names, tuple(reversed(VEHICLE.joint_names)),
                   VEHICLE.joint_names[:1]):
        batch, single = _parsers(datas[0], joints)
        single.parse(datas[0])  # the layout, learnt by a full parse
        batch.parse(datas[0])
        assert batch.layout is not None
        _, _, vel, eff, _ = batch.layout
        mixed = list(datas)
        for _ in range(40):  # damaged copies at random places, some in runs
            k = rng.randrange(len(mixed))
            bad = rng.choice(_damaged(mixed[k], vel, eff))
            mixed[k:k] = [bad] * rng.choice((1, 1, 2, MIN_BATCH + 1))
        for size in (1, MIN_BATCH, 64, len(mixed)):
            for i in range(0, len(mixed), size):
                part = mixed[i:i + size]
                _same(list(parse_joint_states(batch, part)), [single.parse(d) for d in part])
                assert _layout(batch) == _layout(single)


def test_batch_parse_of_a_clean_run_uses_the_layout() -> None:
    datas = _joint_states()
    batch, single = _parsers(datas[0], VEHICLE.joint_names)
    assert batch.parse(datas[0]) is not None and single.parse(datas[0]) is not None
    calls = 0
    parse = batch.parse

    def counted(data: bytes) -> object:
        nonlocal calls
        calls += 1
        return parse(data)

    batch.parse = counted  # type: ignore[method-assign]
    run = datas[1:65]
    _same(list(parse_joint_states(batch, run)), [single.parse(d) for d in run])
    assert calls < len(run) // 4  # the batch read most of them


def _imus() -> list[bytes]:
    with BagReader([DB3, MCAP]) as r:
        return [m.data for m in r.messages() if m.msgtype == "sensor_msgs/msg/Imu"]


def _same_imu(got: list[object], want: list[object]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert (g is None) == (w is None)
        if g is not None and w is not None:
            assert isinstance(g, tuple) and isinstance(w, tuple)
            assert g[0] == w[0]
            for x, y in zip(g[1:], w[1:], strict=True):
                assert (x is None) == (y is None)
                if x is not None:
                    assert x.dtype == y.dtype and x.shape == y.shape
                    assert x.tobytes() == y.tobytes()


def test_imu_batch_parse_equals_parse_imu() -> None:
    datas = _imus()
    assert len(datas) > 100
    data = datas[0]
    # the doubles start after the header, aligned to 8 (the frame_id's length at 12)
    flen = struct.unpack_from("<I", data, 12)[0]
    pos = 16 + flen + (-(16 + flen - 4) & 7)

    def at(k: int, value: float) -> bytes:
        return data[:pos + 8 * k] + struct.pack("<d", value) + data[pos + 8 * (k + 1):]

    bad = [at(25, math.nan), at(14, 1e6), at(28, -1.0), at(16, -1.0),
           at(28, -1.0)[:pos + 8 * 16] + struct.pack("<d", -1.0) + data[pos + 8 * 17:],
           at(27, math.inf), data[:-8], data + b"\x00" * 4, b"\x01\x00" + data[2:],
           data[:8] + struct.pack("<I", 1_500_000_000) + data[12:], data[:4] + bytes(8)
           + data[12:], data[:16] + b"\xff" + data[17:]]
    rng = random.Random(5)
    mixed = list(datas)
    for _ in range(40):
        k = rng.randrange(len(mixed))
        mixed[k:k] = [rng.choice(bad)] * rng.choice((1, 2, MIN_BATCH + 2))
    assert any(parse_imu(b) is None for b in bad) and any(parse_imu(b) for b in bad)
    for size in (1, MIN_BATCH, 64, 256, len(mixed)):
        for i in range(0, len(mixed), size):
            part = mixed[i:i + size]
            _same_imu(list(parse_imus(part)), [parse_imu(d) for d in part])
