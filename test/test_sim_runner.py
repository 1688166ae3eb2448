"""Closed loop: the controller interface with the product pipeline and the allocation
baselines, sensors, the driver, mobility at the limit."""

from __future__ import annotations

import numpy as np
import pytest

from wheel_power_manager.core.types import Demand
from wheel_power_manager.errors import InputError
from wheel_power_manager.sim.driver import Driver
from wheel_power_manager.sim.runner import (
    PipelineController,
    TruthAllocationController,
    run,
)
from wheel_power_manager.sim.scenario import DriverProfile, load_scenario
from wheel_power_manager.sim.sensors import SensorModel, SensorSettings
from wheel_power_manager.sim.simulation import Simulation
from wheel_power_manager.sim.terrain import GradePoint

SC = load_scenario("paper_fig4")


@pytest.mark.parametrize("strategy", ["equal_torque", "load_proportional", "optimal"])
def test_controller_interface_with_allocation_strategies(strategy: str) -> None:
    sim = Simulation.from_scenario(SC)
    ctrl = TruthAllocationController(sim, strategy)
    frame = sim.sensors.measure(sim.truth())
    demand = Demand(t_s=0.0, accel_x_mps2=1.0)
    torque = np.zeros(8)
    for k in range(50):
        torque = ctrl.step(k * 0.01, frame, demand)
        frame = sim.advance(torque, 0.01)
    tr = sim.truth()
    assert np.all(np.isfinite(torque)) and tr.speed_mps > 0.3
    rz = tr.normal_load_n
    if strategy == "equal_torque":
        np.testing.assert_allclose(torque, torque.mean(), rtol=1e-6)
    elif strategy == "load_proportional":
        np.testing.assert_allclose(torque / torque.sum(), rz / rz.sum(), atol=0.01)
    else:  # the optimum on one surface: close to equal slip, load-following torques
        assert np.corrcoef(torque, rz)[0, 1] > 0.9


def test_pipeline_controller_drives_the_plant() -> None:
    sim = Simulation.from_scenario(SC)
    ctrl = PipelineController(SC.vehicle, SC.terrain)
    frame = sim.sensors.measure(sim.truth())
    for k in range(100):
        frame = sim.advance(ctrl.step(k * 0.01, frame, Demand(t_s=k * 0.01,
                                                                accel_x_mps2=1.0)), 0.01)
    assert ctrl.last is not None
    assert 0.5 < sim.truth().speed_mps < 1.3  # ≈ 1 m/s² for 1 s, after the ramp-in


def test_driver_profile_accel_limit_then_speed_hold() -> None:
    rec = run(SC, "lsd", duration_s=8.0)
    assert np.max(rec.accel_demand_mps2) == pytest.approx(2.6, abs=1e-9)
    assert abs(rec.speed_mps[-1] - 5.0) < 0.05
    d = Driver(DriverProfile(hold_heading=True))
    demand, steer = d.step(0.0, 0.0, 0.1)
    assert demand.yaw_accel_radps2 < 0.0 and steer < 0.0


def test_sensors_rates_latency_and_noise() -> None:
    sim = Simulation.from_scenario(SC)
    model = SensorModel(8, SensorSettings(ground_speed_rate_hz=10.0, latency_s=0.05,
                                          wheel_speed_noise_radps=0.0), seed=1)
    frames = []
    for _ in range(20):
        sim.advance(np.full(8, 2000.0), 0.01)
        frames.append((sim.truth(), model.measure(sim.truth())))
    grounds = [f.ground_speed_mps for _, f in frames]
    assert sum(g is not None for g in grounds) == 2  # 10 Hz over 0.2 s
    # the frame at k shows the truth of k − 5 (50 ms latency, noise off on wheel speeds)
    np.testing.assert_allclose(frames[10][1].wheel_speed_radps, frames[5][0].wheel_speed_radps)
    with pytest.raises(InputError):
        SensorSettings(latency_s=-1.0)


def test_low_mu_limit_reaches_the_edge_of_mobility() -> None:
    sc = load_scenario("low_mu_limit")
    # the shipped climb, compressed so the test reaches 26 % within 15 s
    steep = sc.with_changes(initial_speed_mps=2.0, grade_profile=(
        GradePoint(0.0, 0.0), GradePoint(5.0, 0.0), GradePoint(25.0, 0.26),
        GradePoint(500.0, 0.26)))
    rec = run(steep, "optimal", duration_s=15.0, controller="truth")
    assert np.min(rec.p_mu) < 0.12
    assert np.all(np.isfinite(rec.wheel_torque_nm))
    assert rec.distance_m[-1] > 25.0  # still moving on the 26 % climb


def test_unknown_driveline_is_rejected() -> None:
    with pytest.raises(InputError):
        run(SC, "welded", duration_s=0.1)
