"""Tyre forces, model slip, friction utilisation and the peak-μ filter.

The Magic Formula is linear in μ at a given slip: ``F_x = μ R_z g(s)``, with
``g(s) = sin(C atan(B s − E (B s − atan B s)))``.  So each wheel's μ is a scalar Kalman filter
with the time-varying row ``H = R_z g(s)``.  It is updated only when the wheel is *excited* —
``|s|`` at least a fraction of the peak slip, where the force no longer just scales with the
slip stiffness — and the torque is known; otherwise μ is held and its variance fades back
towards the prior.  Near zero slip F/s is the slip stiffness B C μ R_z, so μ would rest on
the assumed B alone: that is why small slips are not used.

The per-wheel work runs in compiled kernels on the rows of :attr:`FrictionEstimator.m`
(see :mod:`.wheels` for why one matrix); the estimator's cycle kernels call the same ones.
"""

from __future__ import annotations

import math

import numpy as np

from ..core import tire
from ..core.jit import kernel
from ..core.terrain import TerrainSpec
from ..core.vehicle import BoolArray, FloatArray
from .kmath import fclip, fmax, fmin
from .settings import EstimatorSettings
from .wheels import Mat, rows

_MAX_RATIO = 1.0 - 1e-6
_NEWTON_STEPS = 3

# FrictionEstimator.m rows: state, then the per-wheel constants
MU, MU_VAR, MU_LOW, WARM, WARM_LOW, EXCITED, TB, TC, TE, PRIOR, PRIOR_VAR, PEAK, EXCITE = \
    range(13)
N_FRICTION = 13


@kernel("void(float64[:,:], float64, float64, float64)")
def friction_predict(m: Mat, dt: float, psd: float, mu_min: float) -> None:
    """μ held, its variance fades towards the prior; μ − 2σ follows."""
    for i in range(m.shape[1]):
        m[MU_VAR, i] = fmin(m[MU_VAR, i] + psd * dt, m[PRIOR_VAR, i])
        m[MU_LOW, i] = fmax(m[MU, i] - 2.0 * math.sqrt(m[MU_VAR, i]), mu_min)


@kernel("float64(float64, float64, float64, float64)")
def _invert(target: float, warm: float, e: float, one_e: float) -> float:
    """Root x ≥ target of ``(1 − E) x + E atan x = target`` by clamped Newton from ``warm``."""
    x = fmax(warm, target)
    for _ in range(_NEWTON_STEPS):
        x = fmax(x - (one_e * x + e * math.atan(x) - target) / (one_e + e / (1.0 + x * x)),
                 target)
    return x


@kernel("void(float64[:,:], float64[:], float64[:], float64[:], float64, float64, "
        "float64[:], float64[:])")
def model_slip_kernel(m: Mat, force: Mat, load: Mat, force_var: Mat, rel_std: float,
                      abs_std: float, slip_out: Mat, var_out: Mat) -> None:
    """:meth:`FrictionEstimator.model_slip` into ``slip_out``/``var_out``."""
    for i in range(m.shape[1]):
        b = m[TB, i]
        c = m[TC, i]
        e = m[TE, i]
        one_e = 1.0 - e
        fa = abs(force[i])
        cap = m[MU, i] * load[i]
        cap_low = m[MU_LOW, i] * load[i]
        ratio = fmin(fa / fmax(cap, 1.0), _MAX_RATIO)
        ratio_low = fmin(fa / fmax(cap_low, 1.0), _MAX_RATIO)
        ang = math.asin(ratio) / c
        x = _invert(math.tan(ang), m[WARM, i], e, one_e)
        x_low = _invert(math.tan(math.asin(ratio_low) / c), m[WARM_LOW, i], e, one_e)
        m[WARM, i] = x
        m[WARM_LOW, i] = x_low
        slip_abs = x / b
        # dF/ds at the root: D C cos(C atan φ)/(1 + φ²) · dφ/dx · B, with C atan φ = asin(ratio)
        ca = math.cos(ang)
        slope = (cap * math.sqrt(1.0 - ratio * ratio) * c * (ca * ca)
                 * (1.0 - e + e / (1.0 + x * x)) * b)
        slope = fmax(slope, 1e-3 * fmax(cap, 1.0))
        dmu = 0.5 * (x_low / b - slip_abs)
        rs = rel_std * slip_abs
        var = (force_var[i] / (slope * slope) + dmu * dmu + rs * rs + abs_std * abs_std)
        if fa >= _MAX_RATIO * cap_low:
            var = fmax(var, m[PEAK, i] * m[PEAK, i])
        slip_out[i] = math.copysign(slip_abs, force[i])
        var_out[i] = var


@kernel("void(float64[:,:], float64[:], float64[:], float64[:], float64[:], float64[:], "
        "float64[:], float64[:], float64, float64)")
def friction_update(m: Mat, slip: Mat, slip_var: Mat, force: Mat, force_var: Mat,
                    load: Mat, load_var: Mat, usable: Mat, mu_min: float,
                    mu_max: float) -> None:
    """:meth:`FrictionEstimator.update`."""
    for i in range(m.shape[1]):
        s = slip[i]
        if usable[i] == 0.0 or not abs(s) >= m[EXCITE, i]:
            continue
        # The measurement must be on the same side as the force: a wheel pushed forwards
        # with negative slip is a model mismatch, not information about μ.
        if np.sign(s) != np.sign(force[i]):
            continue
        b = m[TB, i]
        c = m[TC, i]
        e = m[TE, i]
        x = b * s
        phi = x - e * (x - math.atan(x))
        g = math.sin(c * math.atan(phi))
        h = load[i] * g
        if not abs(h) > 1e-6:
            continue
        dg = (math.cos(c * math.atan(phi)) * c / (1.0 + phi * phi)
              * (1.0 - e + e / (1.0 + x * x)) * b)
        mu = m[MU, i]
        a1 = mu * load[i] * dg
        a2 = mu * g
        r = force_var[i] + a1 * a1 * slip_var[i] + a2 * a2 * load_var[i]
        pv = m[MU_VAR, i]
        k = pv * h / (h * h * pv + r)
        m[MU, i] = fclip(mu + k * (force[i] - h * mu), mu_min, mu_max)
        m[MU_VAR, i] = fmax((1.0 - k * h) * pv, 1e-8)
        m[EXCITED, i] = 1.0
        m[MU_LOW, i] = fmax(m[MU, i] - 2.0 * math.sqrt(m[MU_VAR, i]), mu_min)


@kernel("void(float64[:,:], float64[:], float64[:], boolean, float64[:])")
def utilisation_kernel(m: Mat, force: Mat, load: Mat, pessimistic: bool, out: Mat) -> None:
    """:meth:`FrictionEstimator.utilisation` into ``out``."""
    row = MU_LOW if pessimistic else MU
    for i in range(m.shape[1]):
        cap = m[row, i] * load[i]
        out[i] = fmin(abs(force[i]) / cap, 10.0) if cap > 1.0 else 0.0


class FrictionEstimator:
    """Per-wheel peak μ (scalar KF each) and the slip the tyre model expects."""

    def __init__(self, terrain: TerrainSpec, settings: EstimatorSettings,
                 storage: Mat | None = None) -> None:
        self._s = settings
        n = len(terrain.surfaces)
        self.m = rows(storage, N_FRICTION, n)
        self.m[TB] = terrain.tire_b
        self.m[TC] = terrain.tire_c
        self.m[TE] = terrain.tire_e
        prior = np.clip(terrain.friction, settings.friction_min, settings.friction_max)
        self.m[PRIOR] = prior
        self.m[PRIOR_VAR] = (settings.friction_prior_rel_std * prior) ** 2
        self.m[PEAK] = tire.peak_slip(self.m[TB], self.m[TC], self.m[TE])
        self.m[EXCITE] = settings.friction_excite_slip_fraction * self.m[PEAK]
        self.b, self.c, self.e = self.m[TB], self.m[TC], self.m[TE]
        self.prior, self.prior_var = self.m[PRIOR], self.m[PRIOR_VAR]
        self.peak_slip = self.m[PEAK]
        self.mu, self.var, self.mu_low = self.m[MU], self.m[MU_VAR], self.m[MU_LOW]
        self.reset()

    @property
    def excited(self) -> BoolArray:
        return np.asarray(self.m[EXCITED] != 0.0)

    def reset(self) -> None:
        self.m[MU] = self.m[PRIOR]
        self.m[MU_VAR] = self.m[PRIOR_VAR]
        self.m[EXCITED] = 0.0
        self.m[WARM] = 0.0
        self.m[WARM_LOW] = 0.0
        friction_predict(self.m, 0.0, 0.0, self._s.friction_min)  # μ − 2σ

    def predict(self, dt_s: float) -> None:
        friction_predict(self.m, dt_s, self._s.friction_psd, self._s.friction_min)

    def model_slip(self, force_n: FloatArray, normal_load_n: FloatArray,
                   force_var: FloatArray, rel_std: float) -> tuple[FloatArray, FloatArray]:
        """Slip the tyre needs to develop ``force_n`` with the current μ, and its variance.

        The variance adds the force noise through dF/ds, a relative model error and the μ
        uncertainty, taken not from the local slope (which hides how fast the slip grows
        towards the peak) but from the slip the same force needs on a surface 2σ more
        slippery.  If that surface could not carry the force at all, the wheel may be past
        its peak: its slip is unknown, and its speed stops counting.

        The inversion is ``core.tire.slip_from_force`` on the stable branch, for both μ,
        warm-started from the previous cycle with a fixed number of Newton steps: the core's
        cold start costs several times more (the test checks they agree).  φ(x) ≤ x, so the
        root is ≥ target and Newton clamped there rises monotonically.
        """
        slip = np.empty(self.m.shape[1])
        var = np.empty(self.m.shape[1])
        model_slip_kernel(self.m, force_n, normal_load_n, force_var, rel_std,
                          self._s.slip_model_abs_std, slip, var)
        return slip, var

    def update(self, slip: FloatArray, slip_var: FloatArray, force_n: FloatArray,
               force_var: FloatArray, normal_load_n: FloatArray,
               normal_load_var: FloatArray, usable: BoolArray) -> None:
        """Fuse ``F_x = μ R_z g(s)`` for usable, excited wheels."""
        friction_update(self.m, slip, slip_var, force_n, force_var, normal_load_n,
                        normal_load_var, usable.astype(float), self._s.friction_min,
                        self._s.friction_max)

    def utilisation(self, force_n: FloatArray, normal_load_n: FloatArray,
                    pessimistic: bool = False) -> FloatArray:
        """|F_x| / (μ R_z), 0 for an unloaded wheel; ``pessimistic`` uses μ − 2σ."""
        out = np.empty(self.m.shape[1])
        utilisation_kernel(self.m, force_n, normal_load_n, pessimistic, out)
        return out
