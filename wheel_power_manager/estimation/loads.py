"""Normal loads from the core's suspension model, driven by the filtered accelerations and
grade, fused with measured suspension deflections when there are any.

``core.loads.normal_loads_n`` is linear in (a_x, a_y, sin θ) while no wheel lifts off, so its
sensitivities are computed once here; every cycle costs a few multiply-adds (a compiled kernel
on the rows of :attr:`LoadEstimator.m`), and the full statically indeterminate solve runs only
when the linear answer says a wheel would lift.  The same deflections give the body pitch the
IMU sees (nose up under acceleration).
"""

from __future__ import annotations

import contextlib
import math

import numpy as np

from ..core.jit import kernel
from ..core.loads import normal_loads_n
from ..core.vehicle import GRAVITY_MPS2, FloatArray, VehicleParams
from ..errors import InputError
from .kmath import fmax
from .settings import EstimatorSettings
from .wheels import Mat, rows

_STEP = 0.1  # finite-difference step of the sensitivities (exact for a linear model)

# LoadEstimator.m rows
STATIC, D_AX, D_AY, D_GS, STIFF, LOADS, LOAD_VAR = range(7)
N_LOADS = 7


def clamp_sin(grade_term_mps2: float) -> tuple[float, float]:
    """(sin θ, cos θ) of the grade term, held inside ±0.99."""
    sin_th = min(max(grade_term_mps2 / GRAVITY_MPS2, -0.99), 0.99)
    return sin_th, math.sqrt(1.0 - sin_th * sin_th)


@kernel("boolean(float64[:,:], float64, float64, float64, float64)")
def loads_linear(m: Mat, cos_th: float, ax: float, ay: float, gs: float) -> bool:
    """The linearised loads into ``m[LOADS]``; True if a wheel would lift (load < 0)."""
    lift = False
    for i in range(m.shape[1]):
        r = cos_th * m[STATIC, i] + m[D_AX, i] * ax + m[D_AY, i] * ay + m[D_GS, i] * gs
        m[LOADS, i] = r
        lift = lift or r < 0.0
    return lift


@kernel("void(float64[:,:], float64, float64, float64, float64, float64[:])")
def loads_finish(m: Mat, ax_var: float, gs_var: float, rel_std: float, defl_noise: float,
                 defl: Mat) -> None:
    """Variances of the loads in ``m[LOADS]``, fused with the finite deflections; floor 0."""
    for i in range(m.shape[1]):
        load = m[LOADS, i]
        a = m[D_AX, i]
        g = m[D_GS, i]
        rl = rel_std * load
        var = a * a * ax_var + g * g * gs_var + rl * rl + 1.0
        d = defl[i]
        if math.isfinite(d) and abs(d) < 1.0:
            k = m[STIFF, i]
            kn = k * defl_noise
            w = var / (var + kn * kn)
            load = load + w * (k * fmax(d, 0.0) - load)
            var = (1.0 - w) * var
        m[LOADS, i] = fmax(load, 0.0)
        m[LOAD_VAR, i] = var


class LoadEstimator:
    """Per-wheel normal load R_z,i (N) with variance, and the body pitch (rad)."""

    def __init__(self, vehicle: VehicleParams, settings: EstimatorSettings,
                 storage: Mat | None = None) -> None:
        self._v = vehicle
        self._s = settings
        self.m = rows(storage, N_LOADS, vehicle.n_wheels)
        static = normal_loads_n(vehicle)
        self.m[STATIC] = static
        self.m[D_AX] = (normal_loads_n(vehicle, accel_x_mps2=_STEP) - static) / _STEP
        self.m[D_AY] = (normal_loads_n(vehicle, accel_y_mps2=_STEP) - static) / _STEP
        # Grade: sensitivity to g sin θ (the state the speed filter carries) through the
        # pitch moment; the cos θ on the vertical load is applied exactly in update().
        th = float(np.arcsin(_STEP / GRAVITY_MPS2))
        self.m[D_GS] = (normal_loads_n(vehicle, grade_rad=th) - np.cos(th) * static) / _STEP
        k = vehicle.suspension_stiffness_npm
        self.m[STIFF] = k
        self.static_n, self.d_ax, self.d_ay, self.d_gs = (self.m[STATIC], self.m[D_AX],
                                                          self.m[D_AY], self.m[D_GS])
        x = vehicle.wheel_x_m
        # Pitch (nose up +) from deflections δ = R/k: least-squares slope of δ against x.
        xc = x - x.mean()
        denom = float(xc @ xc)
        self._pitch_w = -xc / denom if denom > 0 else np.zeros_like(x)
        self.pitch_static = float(self._pitch_w @ (self.static_n / k))
        self.pitch_per_ax = float(self._pitch_w @ (self.d_ax / k))
        self.pitch_per_gs = float(self._pitch_w @ (self.d_gs / k))
        self.m[LOADS] = static
        self.m[LOAD_VAR] = (settings.load_model_rel_std * static) ** 2
        self.loads_n = self.m[LOADS]
        self.var = self.m[LOAD_VAR]
        self._no_defl = np.full(vehicle.n_wheels, np.nan)

    def update(self, accel_x_mps2: float, accel_x_var: float, accel_y_mps2: float,
               grade_term_mps2: float, grade_term_var: float,
               deflection_m: FloatArray | None) -> None:
        """Loads for the filtered a_x, a_y and g sin θ; measured deflections where finite."""
        sin_th, cos_th = clamp_sin(grade_term_mps2)
        if loads_linear(self.m, cos_th, accel_x_mps2, accel_y_mps2, grade_term_mps2):
            self.lift_off(accel_x_mps2, accel_y_mps2, sin_th)
        loads_finish(self.m, accel_x_var, grade_term_var, self._s.load_model_rel_std,
                     self._s.deflection_noise_m,
                     self._no_defl if deflection_m is None else deflection_m)

    def lift_off(self, accel_x_mps2: float, accel_y_mps2: float, sin_th: float) -> None:
        """A wheel would lift: the core's full solve replaces the linear loads."""
        # Accelerations no wheel set can carry (the body would tip) are garbage in the
        # filtered inputs, not physics: then the linear answer stays, floored at zero
        # later, rather than let one bad cycle stop the estimator.
        with contextlib.suppress(InputError):
            self.m[LOADS] = normal_loads_n(self._v, accel_x_mps2, accel_y_mps2,
                                           math.asin(sin_th))

    def pitch_rad(self, accel_x_mps2: float, grade_term_mps2: float) -> float:
        """Body pitch relative to the road (nose up +) from the load model, rad, counted from
        the static attitude (an IMU is aligned with the body at rest)."""
        return self.pitch_per_ax * accel_x_mps2 + self.pitch_per_gs * grade_term_mps2
