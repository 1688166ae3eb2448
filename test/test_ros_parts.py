"""The ROS layer's plain-Python parts: trip accounting (hand-computed energies), the CAN
wheel-sample assembler, the rate gate, bring-up command lines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msg_adapters.can_codec import DriveFault, DriveState, DriveStatus
from msg_adapters.e2e import E2EStatus
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.diagnostics import ERROR, OK, WARN
from wheel_power_manager.ros.bringup import BringupSpec, command_line
from wheel_power_manager.ros.can_link import WheelAssembler
from wheel_power_manager.ros.outputs import RateGate
from wheel_power_manager.ros.trip import TRIP_FIELDS, PowerSample, TripMonitor

TRUCK = load_vehicle("man_10t_8x8")  # diesel, g_e = 215 g/kWh


def sample(t: float, v: float = 5.0, engine_w: float = 100e3, p_x: float = 0.5,
           p_mu: float = 0.6) -> PowerSample:
    return PowerSample(t_s=t, speed_mps=v, engine_w=engine_w, wheel_input_w=80e3,
                       output_w=60e3, slip_loss_w=5e3, driveline_loss_w=4e3, p_x=p_x,
                       p_mu=p_mu)


def test_trip_integrates_energy_distance_and_fuel_per_km() -> None:
    trip = TripMonitor(TRUCK.energy)
    for k in range(101):  # 10 s at 10 Hz, 5 m/s, 100 kW at the engine
        trip.update(sample(0.1 * k))
    vals = dict(zip(TRIP_FIELDS, trip.values(), strict=True))
    assert vals["duration_s"] == pytest.approx(10.0)
    assert vals["distance_m"] == pytest.approx(50.0)
    assert vals["engine_energy_wh"] == pytest.approx(100e3 * 10.0 / 3600.0)
    # 215 g/kWh × 0.2778 kWh / 0.05 km = 1194.4 g/km
    assert vals["consumption_per_km"] == pytest.approx(215.0 * (1e6 / 3.6e6) / 0.05)
    assert vals["running_gear_efficiency"] == pytest.approx(60.0 / 80.0)
    assert (vals["min_p_x"], vals["min_p_mu"]) == (0.5, 0.6)


def test_trip_skips_gaps_and_non_finite_samples() -> None:
    trip = TripMonitor(TRUCK.energy, max_gap_s=0.5)
    trip.update(sample(0.0))
    trip.update(sample(0.1))
    trip.update(sample(5.0))  # a 4.9 s pause is not driving
    trip.update(PowerSample(5.1, math.nan, math.nan, 0, 0, 0, 0, 0.1, 0.1))
    trip.update(sample(5.2))
    assert trip.duration_s == pytest.approx(0.3)
    assert trip.distance_m == pytest.approx(1.5)


@pytest.mark.parametrize(("p_x", "level"), [(0.5, OK), (0.05, WARN), (-0.1, ERROR)])
def test_mobility_diagnostic_levels(p_x: float, level: int) -> None:
    trip = TripMonitor(TRUCK.energy, mobility_warn=0.1)
    trip.update(sample(0.0, p_x=p_x))
    mob = next(d for d in trip.diagnostics() if d.name == "mobility")
    assert mob.level == level


def status(i: int, speed: float) -> DriveStatus:
    return DriveStatus(t_s=0.0, wheel_index=i, speed_radps=speed, torque_nm=10.0 * i,
                       temperature_c=40.0, state=DriveState.ACTIVE, faults=DriveFault.NONE,
                       e2e=E2EStatus.OK)


def test_assembler_emits_one_sample_per_complete_set() -> None:
    asm = WheelAssembler(4, max_wait_s=0.015)
    outs = [asm.add(status(i, 1.0 + i), 0.001 * i) for i in range(4)]
    assert outs[:3] == [None, None, None] and outs[3] is not None
    np.testing.assert_array_equal(outs[3].speed_radps, [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(outs[3].torque_nm, [0.0, 10.0, 20.0, 30.0])
    # One drive falls silent: after max_wait the others still come out, the silent one NaN.
    for i in (0, 1, 2):
        assert asm.add(status(i, 5.0), 0.010) is None
    assert asm.poll(0.020) is None
    late = asm.poll(0.026)
    assert late is not None and np.isnan(late.speed_radps[3])
    np.testing.assert_array_equal(late.speed_radps[:3], [5.0, 5.0, 5.0])
    # A drive reporting twice before the set is complete flushes the partial set.
    asm.add(status(0, 6.0), 0.03)
    flushed = asm.add(status(0, 7.0), 0.04)
    assert flushed is not None and flushed.speed_radps[0] == 6.0
    assert np.all(np.isnan(flushed.speed_radps[1:]))


def test_rate_gate_and_bringup_command_lines() -> None:
    gate = RateGate(10.0)
    due = [gate.due(0.01 * k) for k in range(100)]
    assert sum(due) == 10
    assert all(RateGate(0.0).due(t) for t in (0.0, 0.0, 1.0))
    argv = command_line("torque_allocator", BringupSpec(mode="split", namespace="/truck1",
                                                        overrides=("strategy:=locked",)))
    assert argv[1:3] == ["-m", "wheel_power_manager.ros.allocator_node"]
    assert "--params-file" in argv and argv[argv.index("-r") + 1] == "__ns:=/truck1"
    assert argv[-2:] == ["-p", "strategy:=locked"]
    assert BringupSpec(mode="split", can_enabled=True).executables()[-1] == "can_bridge"
    with pytest.raises(ValueError):
        BringupSpec(mode="bogus").executables()
