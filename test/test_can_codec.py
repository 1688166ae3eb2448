"""The driveline codec: round trips, strict encoding, E2E on receive, configuration."""

from __future__ import annotations

import functools
import math
from pathlib import Path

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
    default_map_path,
)
from msg_adapters.can_map import can_map_from_dict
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
