"""Suite-side codec + bus ↔ simulated drives over virtual CAN: closed loop, timeouts, faults."""

from __future__ import annotations

import time
from collections.abc import Iterator

import can
import numpy as np
import pytest

from msg_adapters.can_codec import (
    DriveFault,
    DrivelineCodec,
    DriveState,
    DriveStatus,
    default_map_path,
)
from wheel_power_manager.errors import CanError, ConfigError
from wheel_power_manager.io.can_bus import CanBus, CanBusConfig
from wheel_power_manager.io.drive_sim import DriveSimSettings, DriveSimulator

W4 = ("a1_left", "a1_right", "a2_left", "a2_right")
_seq = iter(range(1_000_000))


pytestmark = pytest.mark.usefixtures("no_bus_left_open")


@pytest.fixture
def buses() -> Iterator[tuple[CanBus, CanBus]]:
    cfg = CanBusConfig(interface="virtual", channel=f"drive-sim-{next(_seq)}")
    with CanBus(cfg, tx_ids=(0x100, 0x101, 0x102)) as suite, CanBus(cfg) as drives:
        yield suite, drives


def _codecs(wheels: tuple[str, ...] | None = None) -> tuple[DrivelineCodec, DrivelineCodec]:
    return (DrivelineCodec.from_yaml(default_map_path(), wheels),
            DrivelineCodec.from_yaml(default_map_path(), wheels))


def test_closed_loop_speed_control_over_virtual_can(buses: tuple[CanBus, CanBus]) -> None:
    """The suite regulates 8 wheel speeds through the drives, on the caller's clock: the
    drives apply only torque that arrived over CAN, the suite sees only speeds that came
    back in status frames."""
    suite_bus, drive_bus = buses
    suite, drive_codec = _codecs()
    sim = DriveSimulator(drive_codec, drive_bus)
    inertia, damping, dt = 2.0, 0.5, 0.01
    target = np.linspace(5.0, 40.0, 8)
    omega = np.zeros(8)
    measured = np.full(8, np.nan)
    for k in range(300):
        t = k * dt
        # suite: P-control on the last status it received
        for m in suite_bus.receive():
            s = suite.decode(m, t)
            if isinstance(s, DriveStatus):
                measured[s.wheel_index] = s.speed_radps
        cmd = np.where(np.isnan(measured), 0.0, np.clip(40.0 * (target - measured), -800, 800))
        assert suite_bus.send(suite.encode_command(cmd)).ok
        # drives: take the command frames (wait for this cycle's three), apply, report
        for m in drive_bus.receive(timeout_s=1.0, min_frames=3):
            sim.handle_frame(m, t)
        applied = sim.applied_torque_nm(t)
        omega += dt * (applied - damping * omega) / inertia
        sim.set_wheel_state(omega)
        assert drive_bus.send(sim.status_frames(t)).ok
    np.testing.assert_allclose(omega, target, rtol=0.02)
    assert sim.stats.rejected == 0 and sim.stats.accepted == 900
    assert suite.rx_rejected == 0
    assert sim.wheel_states(2.99) == (DriveState.ACTIVE,) * 8


def test_step_mode_on_callers_clock_and_timeout_to_zero(buses: tuple[CanBus, CanBus]) -> None:
    suite_bus, drive_bus = buses
    suite, drive_codec = _codecs(W4)
    sim = DriveSimulator(drive_codec, drive_bus, DriveSimSettings(status_period_s=0.01))
    sim.set_wheel_state(np.full(4, 3.0))
    torque = np.array([100.0, -50.0, 25.0, 0.0])
    for k in range(10):
        suite_bus.send(suite.encode_command(torque))
        time.sleep(0.002)  # let the notifier thread deliver; step() drains the queue
        sim.step(k * 0.01)
    assert drive_bus.status().rx_frames == 30
    np.testing.assert_array_equal(sim.applied_torque_nm(0.09), torque)
    # commands stop at t = 0.09: still applied at +100 ms, zero just after
    np.testing.assert_array_equal(sim.applied_torque_nm(0.19), torque)
    np.testing.assert_array_equal(sim.applied_torque_nm(0.1901), np.zeros(4))
    assert sim.wheel_states(0.2) == (DriveState.TIMEOUT,) * 4
    assert sim.stats.timeouts == 4
    assert len(suite_bus.receive(timeout_s=1.0, min_frames=40)) == 40  # 10 cycles × 4 drives
    sim.step(0.2)
    statuses = [suite.decode(m, 0.2) for m in suite_bus.receive(timeout_s=1.0, min_frames=4)]
    last = {s.wheel_index: s for s in statuses if isinstance(s, DriveStatus)}
    assert all(last[i].state is DriveState.TIMEOUT for i in range(4))
    assert all(last[i].faults & DriveFault.CMD_TIMEOUT for i in range(4))
    assert all(last[i].torque_nm == 0.0 and last[i].speed_radps == 3.0 for i in range(4))
    # valid commands again → torque again
    suite_bus.send(suite.encode_command(torque))
    for m in drive_bus.receive(timeout_s=1.0, min_frames=3):
        sim.handle_frame(m, 0.5)
    np.testing.assert_array_equal(sim.applied_torque_nm(0.5), torque)


def test_bad_crc_stale_repeated_and_missing_frames() -> None:
    suite, drive_codec = _codecs()
    sim = DriveSimulator(drive_codec)  # frames moved by hand: no bus needed
    good = [suite.encode_command(np.full(8, 10.0 * (k + 1))) for k in range(8)]
    for m in good[0]:
        assert sim.handle_frame(m, 0.00)
    # bad CRC on frame 1 of cycle 2: wheels 0..2 keep the old torque, flagged CMD_CRC
    bad = bytearray(good[1][0].data)
    bad[2] ^= 0x40
    assert not sim.handle_frame(can.Message(arbitration_id=0x100, data=bad,
                                            is_extended_id=False), 0.01)
    for m in good[1][1:]:
        assert sim.handle_frame(m, 0.01)
    np.testing.assert_array_equal(sim.applied_torque_nm(0.01), [10] * 3 + [20] * 5)
    assert _status(sim, 0.01)[0].faults & DriveFault.CMD_CRC
    # repeated frame (same counter) and a stale one (an older counter): rejected
    assert not sim.handle_frame(good[1][1], 0.02)
    assert not sim.handle_frame(good[0][2], 0.02)
    assert _status(sim, 0.02)[3].faults & DriveFault.CMD_COUNTER
    # missing frames: cycle 2 lost; cycle 3 accepted (gaps of 2..3 ≤ max_delta_counter)
    for m in good[3]:
        assert sim.handle_frame(m, 0.04)
    np.testing.assert_array_equal(sim.applied_torque_nm(0.04), np.full(8, 40.0))
    st = _status(sim, 0.04)
    assert not any(s.faults & (DriveFault.CMD_CRC | DriveFault.CMD_COUNTER) for s in st)
    # a burst: the same cycle replayed many times, only the first copy counts
    for _ in range(50):
        for m in good[4]:
            sim.handle_frame(m, 0.05)
    assert sim.stats.rejected == 3 + 150 - 3
    np.testing.assert_array_equal(sim.applied_torque_nm(0.05), np.full(8, 50.0))
    # too many lost (counter jump of 3 cycles + more): rejected, then re-synchronised
    late = [suite.encode_command(np.full(8, 90.0)) for _ in range(4)][-1]
    assert not any(sim.handle_frame(m, 0.06) for m in late)
    np.testing.assert_array_equal(sim.applied_torque_nm(0.06), np.full(8, 50.0))
    assert all(sim.handle_frame(m, 0.07) for m in suite.encode_command(np.full(8, 95.0)))
    np.testing.assert_array_equal(sim.applied_torque_nm(0.07), np.full(8, 95.0))
    # the enable bit cleared → zero torque although the frames are valid
    for m in suite.zero_command():
        sim.handle_frame(m, 0.08)
    np.testing.assert_array_equal(sim.applied_torque_nm(0.08), np.zeros(8))


def _status(sim: DriveSimulator, t_s: float) -> list[DriveStatus]:
    rx = DrivelineCodec.from_yaml(default_map_path())
    out = [rx.decode(m, t_s) for m in sim.status_frames(t_s)]
    assert all(isinstance(s, DriveStatus) for s in out)
    return [s for s in out if isinstance(s, DriveStatus)]


def test_drive_fault_and_own_limit() -> None:
    suite, drive_codec = _codecs(W4)
    sim = DriveSimulator(drive_codec, settings=DriveSimSettings(max_torque_nm=200.0))
    for m in suite.encode_command([500.0, -500.0, 100.0, 0.0]):
        sim.handle_frame(m, 0.0)
    np.testing.assert_array_equal(sim.applied_torque_nm(0.0), [200.0, -200.0, 100.0, 0.0])
    sim.inject_fault(2, DriveFault.OVERTEMP)
    assert sim.applied_torque_nm(0.0)[2] == 0.0
    assert sim.wheel_states(0.0)[2] is DriveState.FAULT
    assert _status(sim, 0.0)[2].faults & DriveFault.OVERTEMP
    sim.clear_faults()
    assert sim.applied_torque_nm(0.0)[2] == 100.0
    with pytest.raises(CanError):
        sim.set_wheel_state(np.zeros(3))
    with pytest.raises(CanError):
        sim.step(0.0)  # no bus
    with pytest.raises(ConfigError):
        DriveSimSettings(command_timeout_s=0.0)


def test_own_thread_real_time(buses: tuple[CanBus, CanBus]) -> None:
    suite_bus, drive_bus = buses
    suite, drive_codec = _codecs(W4)
    with DriveSimulator(drive_codec, drive_bus) as sim:
        sim.set_wheel_state(np.array([1.0, 2.0, 3.0, 4.0]))
        sim.start()
        sim.start()  # idempotent
        for _ in range(30):
            suite_bus.send(suite.encode_command([10.0, 20.0, 30.0, 40.0]))
            time.sleep(0.01)
        np.testing.assert_array_equal(sim.applied_torque_nm(sim.now_s()), [10, 20, 30, 40])
        got = [suite.decode(m, 0.0) for m in suite_bus.receive(timeout_s=0.5)]
        speeds = {s.wheel_index: s.speed_radps for s in got if isinstance(s, DriveStatus)}
        assert speeds == {0: 1.0, 1: 2.0, 2: 3.0, 3: 4.0}
        assert sim.stats.status_frames_sent >= 40  # 4 drives at ~100 Hz for ~0.3 s
        # the suite goes silent: the thread times the drives out on its own clock
        time.sleep(0.25)
        np.testing.assert_array_equal(sim.applied_torque_nm(sim.now_s()), np.zeros(4))
    assert sim.stats.timeouts == 4
