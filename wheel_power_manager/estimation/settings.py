"""Tuning of the wheel-state estimator: noise levels, gates and limits, with units.

The defaults suit a road vehicle sampled at 50–200 Hz with wheel-speed encoders, a MEMS IMU
and a GNSS/odometry ground speed at 1–20 Hz.  Nothing in the estimator is random, so there is
no seed: the same frames give the same estimates, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise levels (1σ unless named *_psd, a white-noise power spectral density), gates and
    limits of :class:`~wheel_power_manager.estimation.WheelStateEstimator`."""

    # --- measurement noise -------------------------------------------------------------
    #: wheel-speed sensor noise, rad/s
    wheel_speed_noise_radps: float = 0.02
    #: IMU longitudinal specific-force noise, m/s²
    accel_noise_mps2: float = 0.05
    #: ground-speed (GNSS / odometry) noise, m/s
    ground_speed_noise_mps: float = 0.05
    #: measured or commanded wheel torque noise, N·m
    torque_noise_nm: float = 10.0
    #: force balance Σ F_x = m (a + g sin θ) + resistances: unmodelled part, m/s²
    force_balance_noise_mps2: float = 0.15
    #: suspension deflection sensor noise, m
    deflection_noise_m: float = 0.001

    # --- process noise of the central speed filter [V, a, g sin θ, bias] ----------------
    #: white jerk driving the acceleration, (m/s³)²/Hz
    jerk_psd: float = 20.0
    #: grade term g sin θ random walk, (m/s²)²/s per (m/s) of speed (grade changes along the path)
    grade_psd: float = 2e-4
    #: IMU bias random walk, (m/s²)²/s
    bias_psd: float = 1e-6
    #: prior 1σ of the IMU bias, m/s²
    bias_prior_std_mps2: float = 0.2
    #: prior 1σ of the grade, rad (around the terrain's grade)
    grade_prior_std_rad: float = 0.05

    # --- per-wheel filters ----------------------------------------------------------------
    #: white angular jerk driving each wheel's angular acceleration, (rad/s³)²/Hz
    wheel_jerk_psd: float = 2.0e4
    #: largest physical wheel angular acceleration, rad/s²: bigger jumps are sensor faults
    max_wheel_accel_radps2: float = 800.0
    #: |ω| above this is absurd, rad/s
    max_wheel_speed_radps: float = 500.0
    #: relative 1σ of the tyre-model slip (with known torque), plus an absolute floor
    slip_model_rel_std: float = 0.15
    slip_model_abs_std: float = 0.001
    #: relative 1σ of the slip predicted from the total force when torques are unknown
    slip_model_rel_std_no_torque: float = 0.6
    #: speed below which the slip denominator is held, m/s
    slip_speed_floor_mps: float = 0.5

    # --- rolling radius calibration -----------------------------------------------------
    #: prior 1σ of each wheel's radius factor r/r_nominal
    radius_prior_rel_std: float = 0.02
    #: random walk of the radius factor (wear, pressure, load), 1/s
    radius_psd: float = 1e-9
    #: calibrate only above this speed, m/s, and below this utilisation
    radius_cal_min_speed_mps: float = 2.0
    radius_cal_max_utilisation: float = 0.15
    #: the factor stays within 1 ± this
    radius_max_rel_dev: float = 0.1

    # --- friction -------------------------------------------------------------------------
    #: prior relative 1σ of the peak μ around the terrain's value
    friction_prior_rel_std: float = 0.25
    #: update μ only when |s| ≥ this fraction of the peak slip (the force–slip curve bends)
    friction_excite_slip_fraction: float = 0.2
    #: μ random walk (surface changes), 1/s
    friction_psd: float = 1e-3
    friction_min: float = 0.03
    friction_max: float = 1.6
    #: relative 1σ of the model normal loads (roughness, mass and CG error)
    load_model_rel_std: float = 0.01

    # --- gates and validity ----------------------------------------------------------------
    #: Mahalanobis gate for one wheel's speed against the fused speed, σ
    wheel_gate_sigma: float = 4.0
    #: gate for the ground speed, σ; after this many consecutive rejections it is trusted
    ground_gate_sigma: float = 5.0
    ground_reject_limit: int = 20
    #: IMU |a| above this is absurd, m/s²
    max_accel_mps2: float = 40.0
    #: ground speed above this is absurd, m/s
    max_ground_speed_mps: float = 120.0
    #: a wheel with no fresh sample for this long is stale (excluded), s
    wheel_stale_s: float = 0.1
    #: consecutive rejected samples before a wheel sensor is declared failed
    wheel_fail_count: int = 5
    #: a wheel reading below this fraction of the vehicle speed while not braking hard...
    implausible_slow_fraction: float = 0.5
    #: ...for this long is failed, s
    implausible_slow_s: float = 0.3
    #: a raw value frozen while the vehicle speed changed by this much is failed, m/s
    frozen_speed_change_mps: float = 1.0
    #: a failed wheel must agree with the fused speed this long to be re-admitted, s
    wheel_recover_s: float = 0.5
    #: longest prediction step, s; a longer gap is a dropout (covariance inflated, warned)
    max_dt_s: float = 0.25

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if not np.isfinite(val) or val < 0:
                raise ConfigError("<EstimatorSettings>", f.name,
                                  f"must be finite and ≥ 0, got {val!r}")
        for name in ("wheel_speed_noise_radps", "accel_noise_mps2", "ground_speed_noise_mps",
                     "max_dt_s", "wheel_stale_s", "slip_speed_floor_mps"):
            if getattr(self, name) <= 0:
                raise ConfigError("<EstimatorSettings>", name, "must be > 0")
        if self.friction_min >= self.friction_max:
            raise ConfigError("<EstimatorSettings>", "friction_min", "must be < friction_max")
