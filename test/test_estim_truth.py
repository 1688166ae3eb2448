"""Estimator against the truth of a small plant (test/estim_plant.py): RMS errors with bounds,
on a 4x4 and an 8x8, with and without ground speed, and radius calibration."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from estim_plant import PlantConfig, Truth, constant_accel_torque, drive_cycle_torque, run_plant

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import Estimate
from wheel_power_manager.estimation import EstimatorSettings, WheelStateEstimator

SETTLE = 100  # samples (1 s at 100 Hz) before errors count


def _run(cfg: PlantConfig, duration_s: float, terrain_prior=None,
         settings: EstimatorSettings | None = None) -> list[tuple[Estimate, Truth]]:
    est = WheelStateEstimator(cfg.vehicle, terrain_prior or cfg.terrain, settings)
    out = []
    for frame, applied, truth in run_plant(cfg, duration_s):
        out.append((est.step(frame, applied), truth))
    return out


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _errors(run: list[tuple[Estimate, Truth]]) -> dict[str, float]:
    r = run[SETTLE:]
    return {
        "speed": _rms([e.speed_mps - t.speed_mps for e, t in r]),
        "accel": _rms([e.accel_mps2 - t.accel_mps2 for e, t in r]),
        "slip": _rms(np.concatenate([e.slip - t.slip for e, t in r])),
        "load_rel": _rms(np.concatenate([(e.normal_load_n - t.normal_load_n)
                                         / t.normal_load_n for e, t in r])),
    }


@pytest.fixture(scope="module")
def surfaces():
    return load_surfaces()


@pytest.mark.parametrize("vehicle_name", ["hmmwv_4x4", "man_10t_8x8"])
def test_drive_cycle_with_ground_speed(vehicle_name: str, surfaces) -> None:
    veh = load_vehicle(vehicle_name)
    ter = uniform_terrain(surfaces["dry_asphalt"], veh.n_wheels)
    run = _run(PlantConfig(veh, ter, drive_cycle_torque(veh), seed=3), 12.0)
    err = _errors(run)
    print(vehicle_name, err)
    assert err["speed"] < 0.05
    assert err["slip"] < 0.005
    assert err["load_rel"] < 0.03
    assert err["accel"] < 0.2
    assert all(e.wheel_valid.all() and not e.warnings for e, _ in run)


def test_no_ground_speed_matched_radius(surfaces) -> None:
    """Without any ground speed the wheels (through the tyre model with known torque) and the
    IMU carry the speed; with true radii equal to the nominal ones the bounds still hold."""
    veh = load_vehicle("hmmwv_4x4")
    ter = uniform_terrain(surfaces["dry_asphalt"], veh.n_wheels)
    run = _run(PlantConfig(veh, ter, drive_cycle_torque(veh), seed=4, ground_period_s=None),
               12.0)
    err = _errors(run)
    print(err)
    assert err["speed"] < 0.05
    assert err["slip"] < 0.005
    # Without a ground speed the radius error stays at its prior: the variance says so.
    std = np.sqrt(run[-1][0].speed_var)
    assert std > 0.5 * 0.02 * run[-1][1].speed_mps


def test_radius_calibration_with_ground_speed(surfaces) -> None:
    """Radii 1.5 % large on the front axle, 0.5 % small on the rear: the ground speed
    calibrates them, and the speed error falls below the bound."""
    veh = load_vehicle("hmmwv_4x4")
    ter = uniform_terrain(surfaces["dry_asphalt"], veh.n_wheels)
    true_k = np.array([1.015, 1.015, 0.995, 0.995])
    est = WheelStateEstimator(veh, ter)
    cfg = PlantConfig(veh, ter, drive_cycle_torque(veh), radius_factor=true_k, seed=5)
    errs = []
    for frame, applied, truth in run_plant(cfg, 20.0):
        e = est.step(frame, applied)
        errs.append(e.speed_mps - truth.speed_mps)
    k = est.radius_factor
    print("radius factors", k, "true", true_k, "speed RMS last 5 s", _rms(np.array(errs[-500:])))
    assert np.max(np.abs(k - true_k)) < 0.002
    assert _rms(np.array(errs[-500:])) < 0.05
    assert np.allclose(e.rolling_radius_m, veh.rolling_radius_m * k)


def test_radius_held_without_ground_speed(surfaces) -> None:
    """Calibrate with ground speed, then lose it: the factors do not move."""
    veh = load_vehicle("hmmwv_4x4")
    ter = uniform_terrain(surfaces["dry_asphalt"], veh.n_wheels)
    true_k = np.array([1.01, 1.01, 1.0, 1.0])
    cfg = PlantConfig(veh, ter, drive_cycle_torque(veh), radius_factor=true_k, seed=6)
    est = WheelStateEstimator(veh, ter)
    data = run_plant(cfg, 16.0)
    for frame, applied, _ in data[:1000]:
        est.step(frame, applied)
    k_before = est.radius_factor
    for frame, applied, _ in data[1000:]:
        est.step(replace(frame, ground_speed_mps=None), applied)
    assert np.array_equal(est.radius_factor, k_before)


def test_loads_follow_acceleration_and_deflection(surfaces) -> None:
    """Hard acceleration on the 8x8 shifts load rearwards; the estimate tracks it (< 3 %),
    and measured suspension deflections are fused when present."""
    veh = load_vehicle("man_10t_8x8")
    ter = uniform_terrain(surfaces["dry_asphalt"], veh.n_wheels)
    cfg = PlantConfig(veh, ter, constant_accel_torque(veh, 2.0), seed=7,
                      deflection_noise_m=0.0005)
    run = _run(cfg, 6.0)
    err = _errors(run)
    assert err["load_rel"] < 0.03
    last_e, last_t = run[-1]
    first_t = run[0][1]
    assert last_t.normal_load_n[-1] > first_t.normal_load_n[-1] * 1.03  # really transferred
    assert np.all(np.abs(last_e.normal_load_n - last_t.normal_load_n)
                  < 0.03 * last_t.normal_load_n)
