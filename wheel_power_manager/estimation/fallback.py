"""What the estimator says when it has nothing better: the prior before the first usable
frame, and the last line of defence that keeps non-finite numbers from ever leaving it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..core.loads import normal_loads_n
from ..core.terrain import TerrainSpec
from ..core.types import Estimate
from ..core.vehicle import FloatArray, VehicleParams


def prior_estimate(vehicle: VehicleParams, terrain: TerrainSpec,
                   warnings: tuple[str, ...]) -> Estimate:
    """Standstill, static loads, the terrain's μ, nothing valid, wide variances."""
    n = vehicle.n_wheels
    loads = normal_loads_n(vehicle)
    return Estimate(
        t_s=0.0, speed_mps=0.0, speed_var=100.0, accel_mps2=0.0, accel_var=10.0,
        yaw_rate_radps=0.0, grade_rad=float(terrain.grade_rad), slip=np.zeros(n),
        slip_var=np.ones(n), normal_load_n=loads, normal_load_var=(0.1 * loads) ** 2,
        rolling_radius_m=np.asarray(vehicle.rolling_radius_m, dtype=float).copy(),
        friction_utilisation=np.zeros(n), friction_peak=terrain.friction,
        friction_peak_var=(0.25 * terrain.friction) ** 2, wheel_valid=np.zeros(n, dtype=bool),
        warnings=(*warnings, "no estimate yet"))


def _fix(a: FloatArray, nan: float) -> FloatArray:
    return np.asarray(np.where(np.isfinite(a), a, nan), dtype=float)


def _fix_scalar(x: float, nan: float) -> float:
    return x if math.isfinite(x) else nan


def finite_or_safe(est: Estimate, vehicle: VehicleParams) -> Estimate:
    """``est`` itself when every number is finite (the normal case, one sum per array),
    otherwise a copy with every non-finite number replaced and the wheel marked invalid."""
    total = (est.speed_mps + est.speed_var + est.accel_mps2 + est.accel_var
             + est.yaw_rate_radps + est.grade_rad)
    # A sum is finite only if every term is (inf − inf is NaN): one pass over everything.
    total += float(np.concatenate((est.slip, est.slip_var, est.normal_load_n,
                                   est.normal_load_var, est.rolling_radius_m,
                                   est.friction_utilisation, est.friction_peak,
                                   est.friction_peak_var)).sum())
    if math.isfinite(total):
        return est
    bad = ~np.isfinite(est.slip) | ~np.isfinite(est.slip_var)
    return replace(
        est,
        speed_mps=_fix_scalar(est.speed_mps, 0.0),
        speed_var=_fix_scalar(est.speed_var, 100.0),
        accel_mps2=_fix_scalar(est.accel_mps2, 0.0),
        accel_var=_fix_scalar(est.accel_var, 10.0),
        yaw_rate_radps=_fix_scalar(est.yaw_rate_radps, 0.0),
        grade_rad=_fix_scalar(est.grade_rad, 0.0),
        slip=_fix(est.slip, 0.0), slip_var=_fix(est.slip_var, 1.0),
        normal_load_n=_fix(est.normal_load_n, 0.0),
        normal_load_var=_fix(est.normal_load_var, 1e8),
        rolling_radius_m=np.asarray(np.where(np.isfinite(est.rolling_radius_m),
                                             est.rolling_radius_m, vehicle.rolling_radius_m),
                                    dtype=float),
        friction_utilisation=_fix(est.friction_utilisation, 0.0),
        friction_peak=_fix(est.friction_peak, 0.5),
        friction_peak_var=_fix(est.friction_peak_var, 1.0),
        wheel_valid=est.wheel_valid & ~bad,
        warnings=(*est.warnings, "non-finite estimate replaced by safe values"))
