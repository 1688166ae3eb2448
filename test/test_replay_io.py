"""The replay's fast paths against their references: MCAP framing against rosbags' writer,
the CDR input parsers against rosbags + msg_adapters, the output templates against the
encoders serialized by the typestore, the bookkeeping kernels against their numpy forms."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from replay_helpers import DB3, MCAP, TYPESTORE, read_all
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from msg_adapters.ros_inputs import JointStateDecoder, imu_to_reading, odometry_ground_speed_mps
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core.efficiency import power_balance
from wheel_power_manager.errors import InputError
from wheel_power_manager.io import bag_outputs
from wheel_power_manager.io.bag_cdr import JointStateParser, parse_imu, parse_odometry_speed
from wheel_power_manager.io.bag_reader import BagMessage, BagReader
from wheel_power_manager.io.bag_replay import ReplayOptions, run_replay
from wheel_power_manager.io.bag_writer import BagWriter
from wheel_power_manager.replay import kernels
from wheel_power_manager.replay.metrics import SlipTracker

VEHICLE = load_vehicle("man_10t_8x8")
BASE = ReplayOptions(bags=(str(DB3), str(MCAP)), start_s=6.0, duration_s=3.0, plots=False,
                     baselines=())


def _messages() -> list[BagMessage]:
    with BagReader([DB3, MCAP]) as r:
        return list(r.messages())


# --------------------------------------------------------------------------- MCAP framing


def test_mcap_channels_write_the_bytes_rosbags_writes(tmp_path: Path) -> None:
    """channel() and channels() (batches) against rosbags' Writer.write, over 1.4 MB: two
    chunks, one closed by size, one by close(), through the replacement chunk closer."""
    msgs = _messages()
    with BagReader([DB3]) as r:
        types = {t.name: t.msgtype for t in r.topics.values()}
    ours, ref = tmp_path / "ours" / "bag", tmp_path / "ref" / "bag"
    ours.parent.mkdir()
    ref.parent.mkdir()
    names = list(types)
    with BagWriter(ours, typestore=TYPESTORE) as w:
        for t in names:
            w.add_topic(t, types[t])
        many = w.channels(names)
        for k, m in enumerate(msgs):
            if k % 3:
                w.write_raw(m.topic, m.t_ns, m.data)
            else:
                many(m.t_ns, [names.index(m.topic)], [m.data])
    rw = Writer(ref, version=9, storage_plugin=StoragePlugin.MCAP)
    rw.open()
    conns = {t: rw.add_connection(t, types[t], typestore=TYPESTORE) for t in names}
    for m in msgs:
        rw.write(conns[m.topic], m.t_ns, m.data)
    rw.close()
    assert (ours / "bag.mcap").stat().st_size > 2**20
    assert (ours / "bag.mcap").read_bytes() == (ref / "bag.mcap").read_bytes()
    assert (ours / "metadata.yaml").read_text() == (ref / "metadata.yaml").read_text()


def test_sqlite_channels_write_every_message(tmp_path: Path) -> None:
    msgs = _messages()[:300]
    with BagWriter(tmp_path / "bag", storage="sqlite3", typestore=TYPESTORE) as w:
        names = sorted({m.topic for m in msgs})
        types = {m.topic: m.msgtype for m in msgs}
        for t in names:
            w.add_topic(t, types[t])
        many = w.channels(names)
        for m in msgs:
            many(m.t_ns, [names.index(m.topic)], [m.data])
    assert read_all(tmp_path / "bag") == [(m.topic, m.t_ns, m.data) for m in msgs]


# --------------------------------------------------------------------------- input parsers


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True))


def test_parsers_decode_every_test_message_as_the_adapters() -> None:
    joints = JointStateDecoder(VEHICLE.joint_names)
    fast = JointStateParser(VEHICLE.joint_names)
    seen = {"js": 0, "imu": 0, "odom": 0}
    for m in _messages():
        ref: Any = TYPESTORE.deserialize_cdr(m.data, m.msgtype)
        if m.msgtype == "sensor_msgs/msg/JointState":
            if fast.parse(m.data) is None:
                fast.learn(m.data, list(ref.name))
            stamp, speed, torque = fast.parse(m.data) or (None, None, None)
            w = joints.decode(ref)
            assert stamp == w.stamp_s and _same(speed, w.speed_radps)
            assert _same(torque, w.torque_nm)
            seen["js"] += 1
        elif m.msgtype == "sensor_msgs/msg/Imu":
            parsed = parse_imu(m.data)
            assert parsed is not None
            i = imu_to_reading(ref)
            assert parsed[0] == i.stamp_s
            assert _same(parsed[1], i.accel_mps2) and _same(parsed[2], i.gyro_radps)
            seen["imu"] += 1
        elif m.msgtype == "nav_msgs/msg/Odometry":
            assert parse_odometry_speed(m.data) == odometry_ground_speed_mps(ref)
            seen["odom"] += 1
    assert min(seen.values()) > 100


def _joint_state(names: list[str], velocity: list[float], effort: list[float],
                 sec: int = 5, nanosec: int = 250) -> bytes:
    cls = TYPESTORE.types["sensor_msgs/msg/JointState"]
    hdr = TYPESTORE.types["std_msgs/msg/Header"]
    stamp = TYPESTORE.types["builtin_interfaces/msg/Time"]
    msg = cls(header=hdr(stamp=stamp(sec=sec, nanosec=nanosec), frame_id="base_link"),
              name=names, position=np.zeros(0), velocity=np.array(velocity, dtype=float),
              effort=np.array(effort, dtype=float))
    return bytes(TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def test_joint_state_parser_accepts_only_what_the_adapter_accepts() -> None:
    names = list(VEHICLE.joint_names)
    order = names[::-1]  # another joint order than the vehicle's
    speed = [float(i) for i in range(len(names))]
    torque = [100.0 * i for i in range(len(names))]
    p = JointStateParser(VEHICLE.joint_names)
    good = _joint_state(order, speed, torque)
    assert p.parse(good) is None  # names not learned yet
    p.learn(good, order)
    parsed = p.parse(good)
    assert parsed is not None
    assert parsed[0] == pytest.approx(5.00000025)
    assert list(parsed[1]) == speed[::-1] and list(parsed[2]) == torque[::-1]
    no_effort = p.parse(_joint_state(order, speed, []))
    assert no_effort is not None and np.all(np.isnan(no_effort[2]))
    unset = p.parse(_joint_state(order, speed, [], sec=0, nanosec=0))
    assert unset is not None and unset[0] is None  # a zero stamp is "unset"
    bad = [_joint_state(order, [math.nan, *speed[1:]], torque),
           _joint_state(order, [2000.0, *speed[1:]], torque),
           _joint_state(order, speed, [math.inf, *torque[1:]]),
           _joint_state(order, speed[:-1], torque),
           _joint_state(names, speed, torque),  # other names: the adapter decides
           _joint_state(order, speed, torque)[:-8],
           b"\x00\x00" + good[2:]]  # big-endian header: not parsed here
    for data in bad:
        assert p.parse(data) is None


def test_imu_parser_follows_the_covariance_convention() -> None:
    base: Any = TYPESTORE.deserialize_cdr(next(m.data for m in _messages()
                                          if m.msgtype == "sensor_msgs/msg/Imu"),
                                     "sensor_msgs/msg/Imu")

    def imu(**kw: Any) -> bytes:
        return bytes(TYPESTORE.serialize_cdr(dataclasses.replace(base, **kw),
                                             "sensor_msgs/msg/Imu"))

    no_accel = base.linear_acceleration_covariance.copy()
    no_accel[0] = -1.0
    parsed = parse_imu(imu(linear_acceleration_covariance=no_accel))
    assert parsed is not None and parsed[1] is None and parsed[2] is not None
    vec = TYPESTORE.types["geometry_msgs/msg/Vector3"]
    assert parse_imu(imu(linear_acceleration=vec(x=math.nan, y=0.0, z=9.8))) is None
    assert parse_imu(imu(angular_velocity=vec(x=0.0, y=0.0, z=60.0))) is None
    with pytest.raises(InputError):  # and the adapter rejects it, with the reason
        imu_to_reading(dataclasses.replace(base, angular_velocity=vec(x=0.0, y=0.0, z=60.0)))


# --------------------------------------------------------------------------- output templates


class _ReferenceRecorder(bag_outputs.OutputRecorder):
    """Stays on the reference path (encoders → rosbags messages → typestore)."""

    def _build_templates(self, out: Any, ref: dict[str, bytes]) -> bool:
        return False


def test_recorded_outputs_equal_the_reference_path(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    recorders: list[bag_outputs.OutputRecorder] = []
    init = bag_outputs.OutputRecorder.__init__

    def keep(self: bag_outputs.OutputRecorder, *a: Any, **k: Any) -> None:
        init(self, *a, **k)
        recorders.append(self)

    monkeypatch.setattr(bag_outputs.OutputRecorder, "__init__", keep)
    # the whole drive: start-up, cruise, the split-μ stretch (saturated statuses)
    whole = dataclasses.replace(BASE, start_s=0.0, duration_s=None)
    fast = run_replay(dataclasses.replace(whole, out_dir=str(tmp_path / "fast")))
    assert recorders[-1].fast
    staged = recorders[-1]._staged  # (the outputs framed by compiled code, all of them)
    assert staged is not None and staged.active
    from wheel_power_manager.io import bag_replay

    monkeypatch.setattr(bag_replay, "OutputRecorder", _ReferenceRecorder)
    ref = run_replay(dataclasses.replace(whole, out_dir=str(tmp_path / "ref")))
    assert not recorders[-1].fast
    assert fast.out_bag is not None and ref.out_bag is not None
    got, want = read_all(Path(fast.out_bag)), read_all(Path(ref.out_bag))
    assert len(got) == len(want) > 10000
    assert got == want
    statuses = {TYPESTORE.deserialize_cdr(d, "diagnostic_msgs/msg/DiagnosticStatus").message
                for t, _, d in got if t == "/wheel_power/allocation/status"}
    assert len(statuses) > 1, statuses  # more than one kind of status was compared
    shutil.rmtree(tmp_path / "ref")


def test_output_bag_decodes_with_rclpy_types(tmp_path: Path) -> None:
    """Every output topic, through rclpy's C deserializer, with its own message class."""
    import importlib

    from rclpy.serialization import deserialize_message

    run = run_replay(dataclasses.replace(BASE, out_dir=str(tmp_path / "o"), duration_s=0.5))
    assert run.out_bag is not None
    with Reader(Path(run.out_bag)) as r:
        outs = [c for c in r.connections if c.topic.startswith(("/wheel_power/", "/diag"))
                and c.topic != "/wheel_power/accel_demand"]
        assert len(outs) == len(bag_outputs.OUTPUT_TOPICS)
        for c, _, raw in r.messages(connections=outs):
            pkg, _, name = c.msgtype.split("/")
            cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
            msg = deserialize_message(raw, cls)
            ref = TYPESTORE.deserialize_cdr(raw, c.msgtype)
            if hasattr(ref, "data"):
                assert np.array_equal(np.asarray(msg.data), ref.data, equal_nan=True)


# --------------------------------------------------------------------------- kernels


def _old_recorded_balance(held: Any, radius: Any, slip: Any, loads: Any, f: Any,
                          speed: float) -> Any:
    """The engine's numpy form before the kernel."""
    v = VEHICLE
    if not np.all(np.isfinite(held[v.driven])):
        return None
    r = np.where(np.isfinite(radius), radius, v.rolling_radius_m)
    torque = np.where(np.isfinite(held), held, 0.0)
    s = np.clip(np.nan_to_num(slip, nan=0.0), -0.99, 0.99)
    ld = np.where(np.isfinite(loads), loads, 0.0)
    return power_balance(torque / r, s, speed, f * ld, v.efficiency_positive,
                         v.efficiency_negative, v.energy)


def test_recorded_balance_kernel_matches_power_balance() -> None:
    rng = np.random.default_rng(3)
    v = VEHICLE
    e = v.energy
    eta = e.transmission_efficiency if e.kind == "fuel" else e.drive_efficiency
    out = np.empty(kernels.N_BALANCE)
    for k in range(300):
        n = v.n_wheels
        held = rng.normal(0.0, 3000.0, n)
        radius = v.rolling_radius_m * rng.uniform(0.95, 1.05, n)
        slip = rng.normal(0.0, 0.3, n)
        loads = rng.uniform(1e4, 3e4, n)
        if k % 5 == 1:
            radius[k % n] = math.nan
            slip[(k + 1) % n] = math.nan
            loads[(k + 2) % n] = math.nan
            slip[(k + 3) % n] = 1.5
        if k % 7 == 2:
            held[k % n] = math.nan
        f = rng.uniform(0.005, 0.03, n)
        speed = rng.uniform(-5.0, 25.0)
        want = _old_recorded_balance(held, radius, slip, loads, f, speed)
        ok = kernels.recorded_balance(held, v.driven, radius, v.rolling_radius_m, slip, loads,
                                      f, speed, v.efficiency_positive, v.efficiency_negative,
                                      eta, 1e-9, out)
        assert ok == (want is not None)
        if want is not None:
            got = dataclasses.astuple(want)
            assert out == pytest.approx(np.array(got), rel=1e-12, abs=1e-6)


def test_measured_force_and_merge_wheels_kernels() -> None:
    rng = np.random.default_rng(4)
    v = VEHICLE
    for k in range(200):
        held = rng.normal(0.0, 3000.0, v.n_wheels)
        if k % 3 == 0:
            held[k % v.n_wheels] = math.nan
        want = (math.nan if not np.all(np.isfinite(held[v.driven]))
                else float(np.sum(np.where(np.isfinite(held), held, 0.0)
                                  / v.rolling_radius_m)))
        got = kernels.measured_force(held, v.driven, v.rolling_radius_m)
        assert (math.isnan(got) and math.isnan(want)) or got == pytest.approx(want, rel=1e-12)
        s_in, t_in = rng.normal(size=8), rng.normal(size=8)
        s_in[k % 8], t_in[(k * 3) % 8] = math.nan, math.nan
        if k % 4 == 0:
            t_in[:] = math.nan
        speed, torque, hold = np.full(8, 7.0), np.full(8, 7.0), np.full(8, 7.0)
        any_t = kernels.merge_wheels(s_in, t_in, speed, torque, hold)
        assert any_t == bool(np.any(np.isfinite(t_in)))
        assert np.array_equal(speed, np.where(np.isfinite(s_in), s_in, 7.0))
        assert np.array_equal(torque, np.where(np.isfinite(t_in), t_in, 7.0))
        assert np.array_equal(hold, torque)


def test_slip_kernel_matches_the_array_form() -> None:
    rng = np.random.default_rng(5)
    names = VEHICLE.wheel_names
    n = len(names)
    tracker = SlipTracker(names)
    mx, over_s, events, was, tot = np.zeros(n), np.zeros(n), np.zeros(n, int), np.zeros(
        n, bool), np.zeros(n)
    for k in range(500):
        slip = rng.normal(0.0, 0.2, n)
        valid = rng.uniform(size=n) > 0.1
        if k % 9 == 0:
            slip[k % n] = math.nan
        tracker.add(0.01, slip, valid)
        s = np.where(valid & np.isfinite(slip), np.abs(slip), 0.0)
        over = s > 0.2
        mx = np.maximum(mx, s)
        over_s += 0.01 * over
        events += over & ~was
        was = over
        tot += 0.01 * s
    r = tracker.result()
    assert r.max_abs_slip == tuple(mx.tolist())
    assert r.time_over_s == pytest.approx(tuple(over_s.tolist()), rel=1e-12)
    assert r.events == tuple(int(x) for x in events)
    assert r.mean_abs_slip == pytest.approx(tuple((tot / 5.0).tolist()), rel=1e-12)
