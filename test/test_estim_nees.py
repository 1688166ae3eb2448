"""Consistency of the speed filter: normalised estimation error squared (NEES) over seeded
Monte-Carlo runs of the plant lies in its chi-square band.

For M independent runs, the average NEES at one instant, ``(1/M) Σ e_kᵀ P_k⁻¹ e_k``, of a
consistent filter with d states is χ²(M d)/M distributed.  The test computes it at every
instant for the speed alone (d = 1) and for speed and acceleration together (d = 2), and
asserts that the two-sided 95 % band holds at most instants (≥ 85 %, against 95 % expected
for independent instants; the instants are correlated, so some slack is honest) and that the
time-averaged ANEES is inside the band of its own mean.  The estimator's noise settings are
those of the plant here: consistency is a property of a filter whose model is right.
"""

from __future__ import annotations

import numpy as np
from estim_plant import PlantConfig, drive_cycle_torque, run_plant
from scipy.stats import chi2

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.estimation import EstimatorSettings, WheelStateEstimator

RUNS = 10
DURATION_S = 6.0
SETTLE = 50


def _nees_runs() -> tuple[np.ndarray, np.ndarray]:
    veh = load_vehicle("hmmwv_4x4")
    ter = uniform_terrain(load_surfaces()["dry_asphalt"], veh.n_wheels)
    settings = EstimatorSettings(torque_noise_nm=5.0, slip_model_rel_std=0.03,
                                 friction_prior_rel_std=0.05)
    n1, n2 = [], []
    rng = np.random.default_rng(42)
    for seed in range(RUNS):
        # Each run draws its own true radius error from the estimator's prior, so the
        # radius part of the error is what the filter's prior claims it is.
        k = 1.0 + settings.radius_prior_rel_std * rng.standard_normal() * np.ones(4)
        cfg = PlantConfig(veh, ter, drive_cycle_torque(veh), seed=100 + seed,
                          radius_factor=k)
        est = WheelStateEstimator(veh, ter, settings)
        r1, r2 = [], []
        for frame, applied, truth in run_plant(cfg, DURATION_S):
            e = est.step(frame, applied)
            ev = e.speed_mps - truth.speed_mps
            r1.append(ev * ev / e.speed_var)
            p = est.covariance[:2, :2]  # joint covariance of (V, a)
            d = np.array([ev, e.accel_mps2 - truth.accel_mps2])
            r2.append(float(d @ np.linalg.solve(p, d)))
        n1.append(r1[SETTLE:])
        n2.append(r2[SETTLE:])
    return np.array(n1), np.array(n2)


def test_speed_filter_nees_in_chi_square_band() -> None:
    n1, n2 = _nees_runs()
    for name, nees, dof in (("speed", n1, 1), ("speed+accel", n2, 2)):
        anees = nees.mean(axis=0)  # over runs, at each instant
        lo = chi2.ppf(0.025, RUNS * dof) / RUNS
        hi = chi2.ppf(0.975, RUNS * dof) / RUNS
        inside = float(np.mean((anees >= lo) & (anees <= hi)))
        print(f"{name}: time-mean ANEES {anees.mean():.2f} (dof {dof}), band [{lo:.2f}, "
              f"{hi:.2f}], inside {inside:.0%}")
        assert inside >= 0.85, f"{name}: ANEES inside its 95 % band only {inside:.0%}"
        assert lo <= anees.mean() <= hi
