"""Peak μ from the force–slip relation with known torque, utilisation, and behaviour when
the tyres are not excited (the prior is kept)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from estim_plant import PlantConfig, constant_accel_torque, drive_cycle_torque, run_plant

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import TerrainSpec, uniform_terrain
from wheel_power_manager.estimation import WheelStateEstimator

VEH = load_vehicle("hmmwv_4x4")
DRY = load_surfaces()["dry_asphalt"]
PRIOR = uniform_terrain(DRY, VEH.n_wheels)  # what the estimator is told: μ = 1.0


def _truth_terrain(mu: list[float]) -> TerrainSpec:
    # Same tyre shape as the prior, different peak μ: what the estimator must find.
    return replace(PRIOR, surfaces=tuple(replace(DRY, friction=m) for m in mu))


def test_peak_mu_found_once_excited() -> None:
    truth_ter = _truth_terrain([0.5] * 4)
    cfg = PlantConfig(VEH, truth_ter, constant_accel_torque(VEH, 3.6, ramp_s=2.0), seed=21,
                      initial_speed_mps=5.0)
    est = WheelStateEstimator(VEH, PRIOR)
    excited_err, util_err = [], []
    for frame, applied, truth in run_plant(cfg, 6.0):
        e = est.step(frame, applied)
        if np.all(np.abs(truth.slip) > 0.2 * 0.18) and truth.t_s > 3.0:
            excited_err.append(e.friction_peak - truth.friction)
            util_err.append(e.friction_utilisation - truth.utilisation)
    assert len(excited_err) > 100, "the scenario did not excite the tyres"
    err = np.array(excited_err[-100:])
    print("μ error (last 1 s)", np.abs(err).max(), "final μ", e.friction_peak)
    assert np.abs(err).max() < 0.1
    assert np.all(e.friction_peak_var < (0.25 * 1.0) ** 2 / 4)  # confident now
    assert np.abs(np.array(util_err[-100:])).max() < 0.1
    assert e.wheel_valid.all()


def test_split_mu_each_wheel_its_own() -> None:
    """Left wheels on a slippery strip (μ 0.45), right on dry (1.0), equal torque: the left
    wheels are excited and found, the right ones keep (about) the prior."""
    truth_ter = _truth_terrain([0.45, 1.0, 0.45, 1.0])
    cfg = PlantConfig(VEH, truth_ter, constant_accel_torque(VEH, 3.4, ramp_s=2.0), seed=22,
                      initial_speed_mps=5.0)
    est = WheelStateEstimator(VEH, PRIOR)
    for frame, applied, _ in run_plant(cfg, 6.0):
        e = est.step(frame, applied)
    print("μ", e.friction_peak)
    assert np.all(np.abs(e.friction_peak[[0, 2]] - 0.45) < 0.1)
    assert np.all(np.abs(e.friction_peak[[1, 3]] - 1.0) < 0.1)
    assert e.wheel_valid.all()  # slipping is not a sensor fault


def test_not_excited_keeps_the_prior() -> None:
    """Gentle driving on a surface whose μ differs from the prior: the slip never gets far
    enough up the curve, so μ stays at the prior and its variance does too."""
    truth_ter = _truth_terrain([0.8] * 4)
    cfg = PlantConfig(VEH, truth_ter, drive_cycle_torque(VEH, accel_peak_mps2=0.5), seed=23)
    est = WheelStateEstimator(VEH, PRIOR)
    for frame, applied, _ in run_plant(cfg, 5.0):
        e = est.step(frame, applied)
    assert np.array_equal(e.friction_peak, PRIOR.friction)
    assert np.allclose(e.friction_peak_var, (0.25 * PRIOR.friction) ** 2)
    assert np.all(e.friction_utilisation < 0.3)
