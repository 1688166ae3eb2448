"""The driveline codec: round trips, strict encoding, E2E on receive, configuration."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from msg_adapters.can_codec import (
    CommandFrame,
    DriveFault,
    DrivelineCodec,
    DriveState,
    DriveStatus,
    Heartbeat,
    SuiteState,
    _reader,
    default_map_path,
)
from msg_adapters.can_frames import drive_status
from msg_adapters.can_layout import (
    LayoutDecodeError,
    LayoutEncodeError,
    MessageLayout,
    build_layout,
)
from msg_adapters.can_map import can_map_from_dict, load_can_map
from msg_adapters.e2e import E2EStatus
from wheel_power_manager.errors import CanError, ConfigError

MAP = default_map_path()
W4 = ("a1_left", "a1_right", "a2_left", "a2_right")


def _decode_all(rx: DrivelineCodec, msgs: tuple[can.Message, ...], t_s: float
                ) -> list[CommandFrame]:
    out = []
    for m in msgs:
        d = rx.decode(m, t_s)
        assert isinstance(d, CommandFrame)
        out.append(d)
    return out


def _torques(frames: list[CommandFrame], n: int) -> np.ndarray:
    t = np.full(n, np.nan)
    for f in frames:
        t[list(f.wheel_index)] = f.torque_nm
    return t


@functools.cache
def _pair(fd: bool) -> tuple[DrivelineCodec, DrivelineCodec]:
    """One sender/receiver pair per variant, used in lockstep across examples."""
    return DrivelineCodec.from_yaml(MAP, fd=fd), DrivelineCodec.from_yaml(MAP)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.lists(st.floats(-16000.0, 16000.0), min_size=8, max_size=8), st.booleans())
def test_command_round_trip_8_wheels(torque: list[float], fd: bool) -> None:
    tx, rx = _pair(fd)
    msgs = tx.encode_command(torque)
    assert len(msgs) == (1 if fd else 3)
    assert all(m.is_fd == fd and len(m.data) == (20 if fd else 8) for m in msgs)
    got = _torques(_decode_all(rx, msgs, 0.0), 8)
    # int16 at 0.5 N·m: the round trip is within half a step
    np.testing.assert_allclose(got, torque, atol=0.25 + 1e-9)


def test_default_layout_is_documented() -> None:
    c = DrivelineCodec.from_yaml(MAP)
    assert c.command_ids == (0x100, 0x101, 0x102)
    assert c.status_ids == tuple(range(0x200, 0x208))
    assert c.heartbeat_id == 0x180
    assert DrivelineCodec.from_yaml(MAP, fd=True).command_ids == (0x110,)
    msgs = c.encode_command([100.0, -100.0, 0.5, 0, 0, 0, 0, 0])
    # byte 2-3: wheel a1_left, int16 LE, 0.5 N·m per bit → 200 = 0x00C8
    assert msgs[0].data[2:4] == bytes([0xC8, 0x00])
    assert msgs[0].data[4:6] == (-200).to_bytes(2, "little", signed=True)
    assert msgs[0].data[1] & 0x10  # enable bit


@pytest.mark.parametrize("bad", [16000.5, -16000.5, 1e9, math.nan, math.inf, -math.inf])
def test_out_of_range_torque_is_an_error_never_a_wrap(bad: float) -> None:
    c = DrivelineCodec.from_yaml(MAP)
    t = np.zeros(8)
    t[5] = bad
    with pytest.raises(CanError):
        c.encode_command(t)
    first_ok = DrivelineCodec.from_yaml(MAP)
    _decode_all(first_ok, c.encode_command(np.zeros(8)), 0.0)
    with pytest.raises(CanError):
        c.encode_command(t)
    assert [f.e2e for f in _decode_all(first_ok, c.encode_command(np.zeros(8)), 0.01)] == \
        [E2EStatus.OK] * 3
    with pytest.raises(CanError):
        c.encode_command(np.zeros(7))
    # no counter advanced on the failed cycle: every next frame is consecutive
    rx = DrivelineCodec.from_yaml(MAP)
    assert len(_decode_all(rx, c.encode_command(np.zeros(8)), 0.0)) == 3
    second = _decode_all(rx, c.encode_command(np.zeros(8)), 0.01)
    assert [f.e2e for f in second] == [E2EStatus.OK] * 3


def test_vehicle_with_fewer_wheels_uses_a_subset() -> None:
    tx = DrivelineCodec.from_yaml(MAP, wheel_names=W4)
    rx8 = DrivelineCodec.from_yaml(MAP)
    msgs = tx.encode_command([1.0, 2.0, 3.0, 4.0])
    assert len(msgs) == 3  # frame 3 carries only absent wheels, still sent (as zeros)
    got = _torques(_decode_all(rx8, msgs, 0.0), 8)
    np.testing.assert_array_equal(got, [1, 2, 3, 4, 0, 0, 0, 0])
    rx4 = DrivelineCodec.from_yaml(MAP, wheel_names=W4)
    f = _decode_all(rx4, msgs, 0.0)
    assert f[2].wheel_index == () and f[1].wheel_index == (3,)
    assert rx4.status_ids == (0x200, 0x201, 0x202, 0x203)
    with pytest.raises(ConfigError):
        DrivelineCodec.from_yaml(MAP, wheel_names=("a1_left", "a9_left"))


def test_status_and_heartbeat_round_trip() -> None:
    drive = DrivelineCodec.from_yaml(MAP)
    suite = DrivelineCodec.from_yaml(MAP)
    m = drive.encode_status(3, speed_radps=-12.34, torque_nm=-2500.5, temperature_c=87.0,
                            state=DriveState.TIMEOUT, faults=DriveFault.CMD_TIMEOUT)
    s = suite.decode(m, 1.0)
    assert isinstance(s, DriveStatus)
    assert (s.wheel_index, s.speed_radps, s.torque_nm, s.temperature_c) == (3, -12.34, -2500.5,
                                                                             87.0)
    assert s.state is DriveState.TIMEOUT and s.faults == DriveFault.CMD_TIMEOUT
    # a measurement beyond the signal range saturates (a report, not a command)
    s2 = suite.decode(drive.encode_status(3, speed_radps=1e4, torque_nm=0.0), 1.01)
    assert isinstance(s2, DriveStatus) and s2.speed_radps == pytest.approx(327.67)
    with pytest.raises(CanError):
        drive.encode_status(3, speed_radps=math.nan, torque_nm=0.0)
    with pytest.raises(CanError):
        drive.encode_status(42, speed_radps=0.0, torque_nm=0.0)
    hb = drive.decode(suite.encode_heartbeat(SuiteState.DEGRADED, tx_errors=999), 0.0)
    assert isinstance(hb, Heartbeat)
    assert hb.state is SuiteState.DEGRADED and hb.n_wheels == 8 and hb.tx_errors == 255


def test_receive_rejects_corrupt_repeated_and_copied_frames() -> None:
    tx = DrivelineCodec.from_yaml(MAP)
    rx = DrivelineCodec.from_yaml(MAP)
    first = tx.encode_command(np.full(8, 10.0))
    _decode_all(rx, first, 0.0)
    nxt = tx.encode_command(np.full(8, 20.0))
    corrupt = bytearray(nxt[0].data)
    corrupt[3] ^= 0x01
    assert rx.decode(can.Message(arbitration_id=0x100, data=corrupt, is_extended_id=False),
                     0.01) is None
    assert rx.last_rejected == (0x100, E2EStatus.BAD_CRC)
    assert rx.decode(first[1], 0.01) is None  # replayed old frame: stale counter
    copied = can.Message(arbitration_id=0x101, data=nxt[0].data, is_extended_id=False)
    assert rx.decode(copied, 0.01) is None  # right CRC for 0x100, not for 0x101
    assert rx.decode(can.Message(arbitration_id=0x102, data=b"\x00" * 5,
                                 is_extended_id=False), 0.01) is None
    assert rx.decode(nxt[0], 0.01) is not None
    assert rx.decode(nxt[0], 0.02) is None  # repeated
    assert rx.decode(can.Message(arbitration_id=0x7FF, data=bytes(8),
                                 is_extended_id=False), 0.0) is None  # foreign ID: ignored
    c = rx.rx_counters()
    assert c["WPM_TORQUE_CMD_1"].by_status[E2EStatus.BAD_CRC] == 1
    assert c["WPM_TORQUE_CMD_1"].by_status[E2EStatus.REPEATED] == 1
    assert c["WPM_TORQUE_CMD_2"].rejected == 2  # stale counter + copied frame (bad CRC)
    assert c["WPM_TORQUE_CMD_3"].by_status[E2EStatus.BAD_LENGTH] == 1
    assert rx.rx_rejected == 5
    zero = _decode_all(rx, tx.zero_command(), 0.03)
    assert all(not f.enable and set(f.torque_nm) == {0.0} for f in zero)


def _map_dict() -> dict[str, object]:
    raw = yaml.safe_load(MAP.read_text())
    raw["dbc"] = str(MAP.parent / raw["dbc"])
    return raw  # type: ignore[no-any-return]


def test_config_errors(tmp_path: Path) -> None:
    raw = _map_dict()
    raw["codec"]["e2e"]["crc_signal"] = "TORQUE_A"  # type: ignore[index]
    with pytest.raises(ConfigError, match="E2E"):
        DrivelineCodec(can_map_from_dict(raw))
    raw = _map_dict()
    raw["codec"]["commands"]["classic"].pop()  # type: ignore[index]
    with pytest.raises(ConfigError, match="command slot"):
        DrivelineCodec(can_map_from_dict(raw))
    raw = _map_dict()
    del raw["codec"]
    with pytest.raises(ConfigError, match="codec"):
        DrivelineCodec(can_map_from_dict(raw))
    raw = _map_dict()
    del raw["codec"]["commands"]["fd"]  # type: ignore[index]
    with pytest.raises(ConfigError, match="fd"):
        DrivelineCodec(can_map_from_dict(raw), fd=True)


# ---------------------------------------------------------------- fast layout vs cantools
MAPS = ("wpm_driveline_map.yaml", "rav4_wheel_speeds_map.yaml", "rivian_axle_torque_map.yaml")


@functools.cache
def _messages() -> list[tuple[str, object, MessageLayout | None]]:
    """Every message of every DBC the shipped maps use, with its fast layout (or None)."""
    out: list[tuple[str, object, MessageLayout | None]] = []
    for name in MAPS:
        for m in load_can_map(MAP.parent / name).db.messages:
            out.append((f"{name}:{m.name}", m, build_layout(m)))
    return out


def _outcome(fn: Callable[[], object]) -> object:
    try:
        return fn()
    except Exception as exc:  # the error class is part of the contract
        return type(exc).__mro__[1] if isinstance(exc, LayoutEncodeError | LayoutDecodeError) \
            else type(exc)


def _random_values(m: Any, rng: np.random.Generator) -> dict[str, float]:
    vals: dict[str, float] = {}
    for s in m.signals:
        lo, hi = s.minimum, s.maximum
        if lo is None or hi is None or lo > hi:
            lo, hi = s.offset, s.offset + s.scale * ((1 << min(s.length, 52)) - 1)
        if rng.random() < 0.3:  # an exact raw step, as commands usually are
            v = float(s.conversion.raw_to_scaled(
                s.conversion.numeric_scaled_to_raw(rng.uniform(lo, hi)), False))
        else:
            v = float(rng.uniform(lo, hi))
        if rng.random() < 0.05:  # just out of range, on either side: must raise, never wrap
            v = hi + abs(s.scale) if rng.random() < 0.5 else lo - abs(s.scale)
        vals[s.name] = v
    return vals


def test_layout_covers_the_shipped_dbcs() -> None:
    msgs = _messages()
    covered = [n for n, _, lay in msgs if lay is not None]
    assert all(lay is not None and lay.can_encode for n, _, lay in msgs
               if n.startswith("wpm_driveline"))  # the per-cycle frames never use cantools
    assert len(covered) >= 0.9 * len(msgs)


def test_layout_encode_matches_cantools_strict_byte_for_byte() -> None:
    rng = np.random.default_rng(11)
    n_checked = 0
    for name, m, lay in _messages():
        if lay is None or not lay.can_encode:
            continue
        msg: Any = m
        for _ in range(25):
            vals = _random_values(msg, rng)
            want = _outcome(lambda: bytes(msg.encode(vals, scaling=True, padding=False,
                                                     strict=True)))
            got = _outcome(lambda: lay.encode(vals))
            assert got == want, (name, vals)
            n_checked += 1
        for bad in (math.nan, math.inf, -math.inf, 1e300) if msg.signals else ():
            vals = _random_values(msg, rng)
            vals[msg.signals[-1].name] = bad
            want = _outcome(lambda: msg.encode(vals, scaling=True, padding=False, strict=True))
            assert isinstance(want, type) and _outcome(lambda: lay.encode(vals)) is want, name
        # a missing or an unknown signal is an EncodeError, as with cantools
        vals = _random_values(msg, rng)
        vals["NO_SUCH_SIGNAL"] = 0.0
        assert isinstance(_outcome(lambda: lay.encode(vals)), type)
    assert n_checked > 2000


def test_layout_decode_matches_cantools() -> None:
    rng = np.random.default_rng(12)
    for name, m, lay in _messages():
        if lay is None:
            continue
        msg: Any = m
        for _ in range(25):
            data = rng.integers(0, 256, msg.length, dtype=np.uint8).tobytes()
            want = msg.decode(data, decode_choices=False, scaling=True)
            got = lay.decode(data)
            assert got == want and [type(v) for v in got.values()] == \
                [type(want[k]) for k in got], name
            names = [s.name for s in msg.signals][::-1]
            assert lay.reader(names)(data) == [want[k] for k in names]
        for bad in (b"", bytes(msg.length - 1), bytes(msg.length + 1)):
            assert _outcome(lambda: msg.decode(bad, decode_choices=False, allow_excess=False)) is \
                _outcome(lambda: lay.decode(bad)), name


def _cantools_only(c: DrivelineCodec) -> DrivelineCodec:
    """The same codec with the fast layouts switched off: the cantools reference path."""
    names = [c._status_sig[k] for k in ("speed", "torque", "temperature", "state", "faults")]
    c._layouts = dict.fromkeys(c._layouts)
    c._status_readers = {fid: _reader(c._dbc_message(fid), None, names)
                         for fid in c._status_readers}
    en = [c._enable_sig] if c._enable_sig else []
    c._cmd_readers = {fid: (idx, _reader(c._dbc_message(fid), None, [
        sg for sg, i in c._by_id[fid].slots if i is not None] + en))  # type: ignore[union-attr]
        for fid, (idx, _) in c._cmd_readers.items()}
    return c


@pytest.mark.parametrize("fd", [False, True])
def test_codec_frames_identical_with_and_without_layouts(fd: bool) -> None:
    rng = np.random.default_rng(13)
    fast, ref = (DrivelineCodec.from_yaml(MAP, fd=fd),
                 _cantools_only(DrivelineCodec.from_yaml(MAP, fd=fd)))
    rx_fast, rx_ref = DrivelineCodec.from_yaml(MAP), _cantools_only(DrivelineCodec.from_yaml(MAP))
    for k in range(200):
        t = rng.uniform(-16000.0, 16000.0, 8)
        if k % 7 == 0:  # out of range or NaN: both raise CanError, no counter advances
            t[k % 8] = rng.choice([16000.25, -16000.5, math.nan, 1e6])
        cmd = [_outcome(functools.partial(c.encode_command, t)) for c in (fast, ref)]
        if isinstance(cmd[0], type):
            assert cmd[0] is cmd[1] is CanError
            continue
        w = k % 8
        args = dict(speed_radps=float(rng.uniform(-400, 400)), torque_nm=float(t[w]),
                    temperature_c=float(rng.uniform(-50, 250)), state=DriveState(k % 5),
                    faults=DriveFault(k % 256))
        frames = [(*cmd[i], c.encode_status(w, **args),  # type: ignore[misc, arg-type]
                   c.encode_heartbeat(SuiteState(k % 5), k)) for i, c in enumerate((fast, ref))]
        assert [bytes(m.data) for m in frames[0]] == [bytes(m.data) for m in frames[1]]
        assert [m.is_fd for m in frames[0]] == [m.is_fd for m in frames[1]]
        for m in frames[0]:
            got, want = rx_fast.decode(m, 0.01 * k), rx_ref.decode(m, 0.01 * k)
            assert got == want and got is not None
            if isinstance(got, DriveStatus):
                assert [type(v) for v in vars(got).values()] == \
                    [type(v) for v in vars(want).values()]
    # corrupted / short / stale frames: the same rejections and counters on both paths
    m = fast.encode_command(np.zeros(8))[0]
    bad = [can.Message(arbitration_id=m.arbitration_id, data=d, is_extended_id=False)
           for d in (bytes([m.data[0] ^ 1]) + bytes(m.data[1:]), bytes(m.data[:5]))]
    for b in (*bad, m, m):
        assert rx_fast.decode(b, 3.0) == rx_ref.decode(b, 3.0)
        assert rx_fast.last_rejected == rx_ref.last_rejected
    assert rx_fast.rx_counters() == rx_ref.rx_counters()


def test_fast_drive_status_is_the_dataclass() -> None:
    args = (1.5, 3, -12.5, 250.0, 80.0, DriveState.ACTIVE, DriveFault.OVERTEMP, E2EStatus.OK)
    fast, ref = drive_status(*args), DriveStatus(*args)
    assert fast == ref and hash(fast) == hash(ref) and repr(fast) == repr(ref)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.torque_nm = 0.0  # type: ignore[misc]
