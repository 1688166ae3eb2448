"""The per-cycle fast paths of the replay against the paths they replace: /diagnostics
serialized by hand against the encoders + typestore, the fixed-layout JointState parse
against the full parse, the lazily counted multi-topic bag writer, the scalar trip update,
the chunked cycles.csv."""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from replay_helpers import DB3, MCAP, TYPESTORE, read_all

from msg_adapters.ros_outputs import diagnostic_array
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.diagnostics import ERROR, OK, WARN, Diagnostic
from wheel_power_manager.io.bag_cdr import JointStateParser
from wheel_power_manager.io.bag_reader import BagReader
from wheel_power_manager.io.bag_replay import ReplayOptions, run_replay
from wheel_power_manager.io.bag_templates import encode_diagnostic_array
from wheel_power_manager.io.bag_writer import BagWriter
from wheel_power_manager.io.msg_convert import RosToRosbags
from wheel_power_manager.replay.report import CycleLog
from wheel_power_manager.ros.trip import PowerSample, TripMonitor

VEHICLE = load_vehicle("man_10t_8x8")


def _reference_diagnostics(diags: list[Diagnostic], t_s: float, hw: str) -> bytes:
    msg = diagnostic_array(diags, t_s, hw)
    for st in msg.status:
        st.name = f"node: {st.name}"
    conv = RosToRosbags(TYPESTORE).convert(msg)
    return bytes(TYPESTORE.serialize_cdr(conv, conv.__msgtype__))


@pytest.mark.parametrize("t_s", [0.0, 1.5, 1.7e9 + 0.123456789, -2.25, math.nan])
def test_diagnostic_array_by_hand_equals_the_reference(t_s: float) -> None:
    # strings of every length modulo 4 (the padding), an empty value list, a non-ASCII
    # message, every level
    cases = [
        [],
        [Diagnostic("a", OK, "")],
        [Diagnostic("estimator", WARN, "wheel 3 stale", (("k", "v"), ("kk", "vvv"))),
         Diagnostic("allocator", ERROR, "μ beyond limit", ()),
         Diagnostic("safety_gate", OK, "ok", tuple((f"key{i}", "x" * i) for i in range(9)))],
        [Diagnostic("x" * n, n % 4, "m" * (7 - n), (("p" * n, "q" * (5 - n)),))
         for n in range(5)],
    ]
    for diags in cases:
        want = _reference_diagnostics(diags, t_s, "veh")
        got = encode_diagnostic_array(t_s, "", [
            (int(d.level), f"node: {d.name}", d.message, "veh", d.values) for d in diags])
        assert got == want, diags


def test_diagnostic_array_by_hand_equals_the_reference_on_random_arrays() -> None:
    # the string blocks are cached: the same strings in every place and padding, repeated
    import random

    rng = random.Random(2)
    words = ["", "a", "ab", "abc", "abcd", "abcde", "μ", "x" * 9, "0.0", "12.5"]
    for _ in range(60):
        diags = [Diagnostic(rng.choice(words[1:]), rng.choice((OK, WARN, ERROR)),
                            rng.choice(words),
                            tuple((rng.choice(words), rng.choice(words))
                                  for _ in range(rng.randint(0, 4))))
                 for _ in range(rng.randint(0, 4))]
        t_s = rng.choice((0.0, 1.7e9 + rng.random(), math.nan))
        want = _reference_diagnostics(diags, t_s, "veh")
        got = encode_diagnostic_array(t_s, "", [
            (int(d.level), f"node: {d.name}", d.message, "veh", d.values) for d in diags])
        assert got == want, diags
    with pytest.raises(ValueError):
        encode_diagnostic_array(0.0, "", [(256, "n", "m", "h", ())])


def test_recorder_uses_the_hand_made_diagnostics(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from wheel_power_manager.io import bag_outputs

    recorders: list[bag_outputs.OutputRecorder] = []
    init = bag_outputs.OutputRecorder.__init__

    def keep(self: bag_outputs.OutputRecorder, *a: object, **k: object) -> None:
        init(self, *a, **k)  # type: ignore[arg-type]
        recorders.append(self)

    monkeypatch.setattr(bag_outputs.OutputRecorder, "__init__", keep)
    run = run_replay(ReplayOptions(bags=(str(MCAP),), start_s=6.0, duration_s=2.0,
                                   plots=False, baselines=(), out_dir=str(tmp_path / "o")))
    assert recorders[-1].fast and recorders[-1]._diag_fast
    assert run.out_bag is not None
    diags = [d for t, _, d in read_all(Path(run.out_bag)) if t == "/diagnostics"]
    assert len(diags) >= 4  # 2 Hz over 2 s: more than the first (reference) message
    for raw in diags:  # every one decodes, with the node prefix and the vehicle
        msg = TYPESTORE.deserialize_cdr(raw, "diagnostic_msgs/msg/DiagnosticArray")
        assert msg.status and all(s.name.startswith("wheel_power_manager: ")
                                  for s in msg.status)
        assert {s.hardware_id for s in msg.status} == {VEHICLE.name}


def test_joint_state_fixed_layout_equals_the_full_parse() -> None:
    with BagReader([DB3, MCAP]) as r:
        msgs = [m for m in r.messages() if m.msgtype == "sensor_msgs/msg/JointState"]
    assert len(msgs) > 100
    names = list(TYPESTORE.deserialize_cdr(msgs[0].data, msgs[0].msgtype).name)
    fast = JointStateParser(VEHICLE.joint_names)
    fast.learn(msgs[0].data, names)
    full = JointStateParser(VEHICLE.joint_names)
    full.learn(msgs[0].data, names)
    used = 0
    for m in msgs:
        if fast._layout is not None and m.data.startswith(fast._layout[0], 12):
            used += 1
        a, b = fast.parse(m.data), full._parse(m.data)
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert a[0] == b[0]
            for x, y in zip(a[1:], b[1:], strict=True):
                assert x.tobytes() == y.tobytes()
    assert used > len(msgs) // 2
    # damaged copies: the fixed layout never accepts what the full parse rejects
    data = msgs[-1].data
    bad = [data[:-8], data + b"\x00" * 8, data[:8] + struct.pack("<I", 2_000_000_000)
           + data[12:]]
    vel = fast._layout[2] if fast._layout is not None else 0
    bad.append(data[:vel] + struct.pack("<d", math.nan) + data[vel + 8:])
    bad.append(data[:vel] + struct.pack("<d", 1e9) + data[vel + 8:])
    for d in bad:
        a, b = fast.parse(d), full._parse(d)
        assert (a is None) == (b is None) and a is None


def test_multi_writer_counts_lazily_but_exactly(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag", typestore=TYPESTORE) as w:
        topics = ["/a", "/b", "/c"]
        for t in topics:
            w.add_topic(t, "std_msgs/msg/Float64MultiArray")
        many = w.channels(topics)
        one = w.channel("/b")
        data = b"\x00\x01\x00\x00" + bytes(12)
        for k in range(50):
            many(k * 1000, (0, 1) if k % 2 else (0, 1, 2), [data] * (2 if k % 2 else 3))
            if k % 5 == 0:
                one(k * 1000 + 1, data)
        assert w.counts == {"/a": 50, "/b": 60, "/c": 25}
        many(10**6, [2], [data])  # a list of indices, not a tuple
        assert w.counts["/c"] == 26
    with BagReader([tmp_path / "bag"]) as r:
        got: dict[str, int] = {}
        for m in r.messages():
            got[m.topic] = got.get(m.topic, 0) + 1
    assert got == {"/a": 50, "/b": 60, "/c": 26}


def _sample(t: float, **kw: float) -> PowerSample:
    base = dict(t_s=t, speed_mps=5.0 + t, engine_w=1e4 * t, wheel_input_w=9e3, output_w=8e3,
                slip_loss_w=300.0, driveline_loss_w=200.0, p_x=0.5 - 0.01 * t, p_mu=0.4)
    base.update(kw)
    return PowerSample(**base)


def test_trip_add_equals_update() -> None:
    samples = [_sample(0.01 * k) for k in range(200)]
    samples[50] = _sample(0.5, engine_w=math.nan)  # skipped
    samples[70] = _sample(0.69, p_x=math.nan)  # integrated, p_x ignored
    samples += [_sample(1.0), _sample(5.0), _sample(4.0), _sample(5.1, p_mu=-0.2)]
    a, b = TripMonitor(VEHICLE.energy), TripMonitor(VEHICLE.energy)
    for s in samples:
        a.update(s)
        b.add(*dataclasses.astuple(s))
    assert all(x == y or (math.isnan(x) and math.isnan(y))
               for x, y in zip(a.values(), b.values(), strict=True))
    assert a.latest == b.latest == samples[-1]
    assert a.levels() == b.levels() == (("trip", OK), ("mobility", ERROR))
    assert a.min_p_mu == -0.2 and a.duration_s > 0.0


def test_cycles_csv_is_complete_when_not_a_whole_chunk(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(CycleLog, "CHUNK", 37)
    run = run_replay(ReplayOptions(bags=(str(MCAP),), start_s=6.0, duration_s=2.0,
                                   plots=False, baselines=(), out_dir=str(tmp_path / "o")))
    assert run.report.cycles > 37 and run.report.cycles % 37
    lines = (tmp_path / "o" / "report" / "cycles.csv").read_text().splitlines()
    assert len(lines) == run.report.cycles + 1
    assert all(len(line.split(",")) == len(lines[0].split(",")) for line in lines)


def test_accel_demand_parser_equals_the_adapter() -> None:
    from msg_adapters.ros_inputs import accel_to_demand, header_time_s
    from wheel_power_manager.io.bag_cdr import parse_accel_demand

    with BagReader([DB3, MCAP]) as r:
        msgs = [m for m in r.messages() if m.msgtype == "geometry_msgs/msg/AccelStamped"]
    assert len(msgs) > 10
    base = TYPESTORE.deserialize_cdr(msgs[0].data, msgs[0].msgtype)
    variants = [m.data for m in msgs]
    for ax, yaw in ((math.nan, 0.0), (0.0, math.inf), (31.0, 0.0), (-30.0, -50.0),
                    (-0.0, 49.9)):
        accel = dataclasses.replace(base.accel, linear=dataclasses.replace(
            base.accel.linear, x=ax), angular=dataclasses.replace(base.accel.angular, z=yaw))
        msg = dataclasses.replace(base, accel=accel)
        variants.append(bytes(TYPESTORE.serialize_cdr(msg, msgs[0].msgtype)))
    variants.append(variants[0][:-3])
    accepted = 0
    for data in variants:
        got = parse_accel_demand(data)
        try:
            ref = TYPESTORE.deserialize_cdr(data, msgs[0].msgtype)
            want = accel_to_demand(ref, 1.0)
        except Exception:  # any rejection (rosbags or the adapter)
            assert got is None
            continue
        if got is None:  # the parser may decline, never disagree
            continue
        accepted += 1
        assert got[0] == header_time_s(ref)
        assert (got[1], got[2]) == (want.accel_x_mps2, want.yaw_accel_radps2)
        assert math.copysign(1.0, got[1]) == math.copysign(1.0, want.accel_x_mps2)
    assert accepted >= len(msgs) + 2


def test_diagnostic_status_encoder_equals_the_typestore() -> None:
    from wheel_power_manager.io.bag_templates import DiagnosticStatusEncoder

    types = TYPESTORE.types
    status_t = types["diagnostic_msgs/msg/DiagnosticStatus"]
    kv_t = types["diagnostic_msgs/msg/KeyValue"]
    keys = ("strategy", "status", "n", "long", "μ")
    enc = DiagnosticStatusEncoder("wheel_power: allocation", "hw", keys)
    for values in (("optimal", "ok", "1.0", "x" * 300, "ü"), ("", "", "", "", ""),
                   ("a", "bb", "ccc", "dddd", "eeeee"), ("nul\x00inside", "1", "2", "3", "4")):
        for level, message in ((0, ""), (2, "fallback: QP failed μ"), (1, "m" * 257)):
            msg = status_t(level=np.uint8(level), name="wheel_power: allocation",
                           message=message, hardware_id="hw",
                           values=[kv_t(key=k, value=v) for k, v in zip(keys, values,
                                                                       strict=True)])
            want = bytes(TYPESTORE.serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticStatus"))
            assert enc.encode(level, message, values) == want, (values, message)


def test_value_bytes_equal_their_concatenation() -> None:
    from wheel_power_manager.io import bag_templates as tpl

    seen: list[object] = []
    run_replay(ReplayOptions(bags=(str(MCAP),), start_s=6.0, duration_s=1.0, plots=False,
                             baselines=()), observer=seen.append)
    assert len(seen) > 10
    for rec in seen:
        out = rec.primary  # type: ignore[attr-defined]
        assert tpl.estimate_bytes(out.estimate) == tpl.estimate_values(out.estimate).tobytes()
        assert tpl.wheels_bytes(out.allocation) == tpl.wheels_values(out.allocation).tobytes()
        e = dataclasses.replace(out.estimate, slip=out.estimate.slip.astype(np.float32),
                                wheel_valid=~out.estimate.wheel_valid)
        assert tpl.estimate_bytes(e) == tpl.estimate_values(e).tobytes()
