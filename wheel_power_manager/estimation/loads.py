"""Normal loads from the core's suspension model, driven by the filtered accelerations and
grade, fused with measured suspension deflections when there are any.

``core.loads.normal_loads_n`` is linear in (a_x, a_y, sin θ) while no wheel lifts off, so its
sensitivities are computed once here; every cycle costs a few multiply-adds, and the full
statically indeterminate solve runs only when the linear answer says a wheel would lift.
The same deflections give the body pitch the IMU sees (nose up under acceleration).
"""

from __future__ import annotations

import contextlib
import math

import numpy as np

from ..core.loads import normal_loads_n
from ..core.vehicle import GRAVITY_MPS2, FloatArray, VehicleParams
from ..errors import InputError
from .settings import EstimatorSettings

_STEP = 0.1  # finite-difference step of the sensitivities (exact for a linear model)


class LoadEstimator:
    """Per-wheel normal load R_z,i (N) with variance, and the body pitch (rad)."""

    def __init__(self, vehicle: VehicleParams, settings: EstimatorSettings) -> None:
        self._v = vehicle
        self._s = settings
        self.static_n = normal_loads_n(vehicle)
        self.d_ax = (normal_loads_n(vehicle, accel_x_mps2=_STEP) - self.static_n) / _STEP
        self.d_ay = (normal_loads_n(vehicle, accel_y_mps2=_STEP) - self.static_n) / _STEP
        # Grade: sensitivity to g sin θ (the state the speed filter carries) through the
        # pitch moment; the cos θ on the vertical load is applied exactly in update().
        th = float(np.arcsin(_STEP / GRAVITY_MPS2))
        self.d_gs = (normal_loads_n(vehicle, grade_rad=th) - np.cos(th) * self.static_n) / _STEP
        k = vehicle.suspension_stiffness_npm
        x = vehicle.wheel_x_m
        # Pitch (nose up +) from deflections δ = R/k: least-squares slope of δ against x.
        xc = x - x.mean()
        denom = float(xc @ xc)
        self._pitch_w = -xc / denom if denom > 0 else np.zeros_like(x)
        self.pitch_static = float(self._pitch_w @ (self.static_n / k))
        self.pitch_per_ax = float(self._pitch_w @ (self.d_ax / k))
        self.pitch_per_gs = float(self._pitch_w @ (self.d_gs / k))
        self.loads_n = self.static_n.copy()
        self.var = (settings.load_model_rel_std * self.static_n) ** 2

    def update(self, accel_x_mps2: float, accel_x_var: float, accel_y_mps2: float,
               grade_term_mps2: float, grade_term_var: float,
               deflection_m: FloatArray | None) -> None:
        """Loads for the filtered a_x, a_y and g sin θ; measured deflections where finite."""
        sin_th = min(max(grade_term_mps2 / GRAVITY_MPS2, -0.99), 0.99)
        cos_th = math.sqrt(1.0 - sin_th * sin_th)
        loads = (cos_th * self.static_n + self.d_ax * accel_x_mps2 + self.d_ay * accel_y_mps2
                 + self.d_gs * grade_term_mps2)
        if np.count_nonzero(loads < 0.0):
            # Accelerations no wheel set can carry (the body would tip) are garbage in the
            # filtered inputs, not physics: then the linear answer stays, floored at zero
            # below, rather than let one bad cycle stop the estimator.
            with contextlib.suppress(InputError):
                loads = normal_loads_n(self._v, accel_x_mps2, accel_y_mps2, math.asin(sin_th))
        var = (self.d_ax ** 2 * accel_x_var + self.d_gs ** 2 * grade_term_var
               + (self._s.load_model_rel_std * loads) ** 2 + 1.0)
        if deflection_m is not None:
            k = self._v.suspension_stiffness_npm
            have = np.isfinite(deflection_m) & (np.abs(np.nan_to_num(deflection_m)) < 1.0)
            if np.count_nonzero(have):
                meas = k[have] * np.maximum(deflection_m[have], 0.0)
                mvar = (k[have] * self._s.deflection_noise_m) ** 2
                w = var[have] / (var[have] + mvar)
                loads = loads.copy()
                loads[have] = loads[have] + w * (meas - loads[have])
                var = var.copy()
                var[have] = (1.0 - w) * var[have]
        self.loads_n = np.maximum(loads, 0.0)
        self.var = var

    def pitch_rad(self, accel_x_mps2: float, grade_term_mps2: float) -> float:
        """Body pitch relative to the road (nose up +) from the load model, rad, counted from
        the static attitude (an IMU is aligned with the body at rest)."""
        return self.pitch_per_ax * accel_x_mps2 + self.pitch_per_gs * grade_term_mps2
