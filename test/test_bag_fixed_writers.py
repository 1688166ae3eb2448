"""The recorder's per-cycle writers and encoders against their references: fixed-plan
writers (BagWriter.fixed_channels) against rosbags' Writer.write message by message, puts of
several messages across chunk boundaries at times out of order; the joined-values
DiagnosticStatus encoder against the typestore."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
from replay_helpers import DB3, MCAP, TYPESTORE, read_all
from rosbags.rosbag2 import StoragePlugin, Writer

from wheel_power_manager.errors import BagError
from wheel_power_manager.io.bag_reader import BagReader
from wheel_power_manager.io.bag_templates import DiagnosticStatusEncoder
from wheel_power_manager.io.bag_writer import BagWriter


def _plan() -> tuple[list[str], dict[str, str], list[list[tuple[str, int, bytes]]]]:
    """Puts of one message per topic (the inputs' payloads, in order), at times that go
    back and forth."""
    with BagReader([DB3, MCAP]) as r:
        types = {t.name: t.msgtype for t in r.topics.values()}
        msgs = list(r.messages())
    names = sorted(types)
    by_topic = {t: [m for m in msgs if m.topic == t] for t in names}
    # every topic's payloads in turn, the short lists repeated, until ~2 chunks are full
    rounds = max(len(v) for v in by_topic.values())
    puts = []
    for k in range(rounds):
        t_ns = 10**18 + 10**6 * k + (-1) ** k * 7_000_000 * (k % 5)
        puts.append([(t, t_ns, by_topic[t][k % len(by_topic[t])].data)
                     for t in names])
    return names, types, puts


def test_fixed_writers_write_the_bytes_rosbags_writes(tmp_path: Path) -> None:
    names, types, puts = _plan()
    ours, ref = tmp_path / "ours" / "bag", tmp_path / "ref" / "bag"
    ours.parent.mkdir()
    ref.parent.mkdir()
    with BagWriter(ours, typestore=TYPESTORE) as w:
        for t in names:
            w.add_topic(t, types[t])
        every = w.fixed_channels(names)
        pair = w.fixed_channels(names[:2])
        one = w.channel(names[-1])
        for k, put in enumerate(puts):
            if k % 3 == 0:
                pair(put[0][1], [d for _, _, d in put[:2]])  # a list, not a tuple
                one(put[0][1] - 5, put[-1][2])
            else:
                every(put[0][1], tuple(d for _, _, d in put))
    rw = Writer(ref, version=9, storage_plugin=StoragePlugin.MCAP)
    rw.open()
    conns = {t: rw.add_connection(t, types[t], typestore=TYPESTORE) for t in names}
    for k, put in enumerate(puts):
        if k % 3 == 0:
            for t, t_ns, d in put[:2]:
                rw.write(conns[t], t_ns, d)
            rw.write(conns[names[-1]], put[0][1] - 5, put[-1][2])
        else:
            for t, t_ns, d in put:
                rw.write(conns[t], t_ns, d)
    rw.close()
    assert (ours / "bag.mcap").stat().st_size > 2 * 2**20  # several chunks
    assert (ours / "bag.mcap").read_bytes() == (ref / "bag.mcap").read_bytes()
    assert (ours / "metadata.yaml").read_text() == (ref / "metadata.yaml").read_text()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_fixed_writers_check_counts_and_refuse_a_closed_bag(tmp_path: Path,
                                                            storage: str) -> None:
    data = b"\x00\x01\x00\x00" + bytes(12)
    w = BagWriter(tmp_path / "bag", storage=storage, typestore=TYPESTORE)
    w.open()
    for t in ("/a", "/b"):
        w.add_topic(t, "std_msgs/msg/Float64MultiArray")
    put = w.fixed_channels(["/a", "/b"])
    put(1000, (data, data))
    with pytest.raises(BagError):
        put(2000, (data,))
    assert w.counts == {"/a": 1, "/b": 1}
    w.close()
    with pytest.raises(BagError):
        put(3000, (data, data))
    assert read_all(tmp_path / "bag") == [("/a", 1000, data), ("/b", 1000, data)]


def test_joined_status_encoder_equals_the_typestore() -> None:
    types = TYPESTORE.types
    status_t = types["diagnostic_msgs/msg/DiagnosticStatus"]
    kv_t = types["diagnostic_msgs/msg/KeyValue"]
    keys = ("strategy", "status", "n", "long", "μ", "k6")
    enc = DiagnosticStatusEncoder("wheel_power: allocation", "hw", keys)
    enc.CACHE = 8  # the bounded struct cache cleared several times
    rng = random.Random(7)
    alphabet = "ab0.-ü€"
    for k in range(300):
        values = tuple("".join(rng.choice(alphabet) for _ in range(rng.choice(
            (0, 1, 2, 3, 4, 5, 7, 8, 255, 256, 300)))) for _ in keys)
        level, message = k % 4, "m" * (k % 9)
        msg = status_t(level=np.uint8(level), name="wheel_power: allocation",
                       message=message, hardware_id="hw",
                       values=[kv_t(key=key, value=v) for key, v in zip(keys, values,
                                                                        strict=True)])
        want = bytes(TYPESTORE.serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticStatus"))
        assert enc.encode_joined(level, message, "\x00".join(values)) == want
        assert enc.encode(level, message, values) == want
    assert len(enc._packers) <= 8
    # a NUL inside a value cannot be split back: the joined form declines
    assert enc.encode_joined(0, "", "\x00".join(("a\x00b", "", "", "", "", ""))) is None
    assert enc.encode_joined(0, "", "too\x00few") is None
