"""Tyre forces, model slip, friction utilisation and the peak-μ filter.

The Magic Formula is linear in μ at a given slip: ``F_x = μ R_z g(s)``, with
``g(s) = sin(C atan(B s − E (B s − atan B s)))``.  So each wheel's μ is a scalar Kalman filter
with the time-varying row ``H = R_z g(s)`` (vectorised over the wheels).  It is updated only
when the wheel is *excited* — ``|s|`` at least a fraction of the peak slip, where the force no
longer just scales with the slip stiffness — and the torque is known; otherwise μ is held and
its variance fades back towards the prior.  Near zero slip F/s is the slip stiffness B C μ R_z,
so μ would rest on the assumed B alone: that is why small slips are not used.
"""

from __future__ import annotations

import numpy as np

from ..core import tire
from ..core.terrain import TerrainSpec
from ..core.vehicle import BoolArray, FloatArray
from .settings import EstimatorSettings

_MAX_RATIO = 1.0 - 1e-6
_NEWTON_STEPS = 3


def _shape(slip: FloatArray, b: FloatArray, c: FloatArray, e: FloatArray) -> FloatArray:
    """g(s) = F_x / (μ R_z)."""
    x = b * slip
    return np.asarray(np.sin(c * np.arctan(x - e * (x - np.arctan(x)))), dtype=float)


class FrictionEstimator:
    """Per-wheel peak μ (scalar KF each) and the slip the tyre model expects."""

    def __init__(self, terrain: TerrainSpec, settings: EstimatorSettings) -> None:
        self._s = settings
        self.b = terrain.tire_b
        self.c = terrain.tire_c
        self.e = terrain.tire_e
        self.prior = np.clip(terrain.friction, settings.friction_min, settings.friction_max)
        self.prior_var = (settings.friction_prior_rel_std * self.prior) ** 2
        self.mu = self.prior.copy()
        self.var = self.prior_var.copy()
        self.peak_slip = np.asarray(tire.peak_slip(self.b, self.c, self.e), dtype=float)
        self._excite_slip = settings.friction_excite_slip_fraction * self.peak_slip
        self.excited = np.zeros(self.mu.shape[0], dtype=bool)
        n = self.mu.shape[0]
        self._n = n
        self._x_warm = np.zeros(2 * n)
        self._b2 = np.concatenate((self.b, self.b))
        self._c2 = np.concatenate((self.c, self.c))
        self._e2 = np.concatenate((self.e, self.e))
        self._one_e2 = 1.0 - self._e2
        self._update_low()

    def reset(self) -> None:
        self.mu = self.prior.copy()
        self.var = self.prior_var.copy()
        self.excited[:] = False
        self._x_warm[:] = 0.0
        self._update_low()

    def _update_low(self) -> None:
        """μ − 2σ: the surface the pessimistic checks assume."""
        self.mu_low = np.maximum(self.mu - 2.0 * np.sqrt(self.var), self._s.friction_min)

    def predict(self, dt_s: float) -> None:
        self.var = np.minimum(self.var + self._s.friction_psd * dt_s, self.prior_var)
        self._update_low()

    def model_slip(self, force_n: FloatArray, normal_load_n: FloatArray,
                   force_var: FloatArray, rel_std: float) -> tuple[FloatArray, FloatArray]:
        """Slip the tyre needs to develop ``force_n`` with the current μ, and its variance.

        The variance adds the force noise through dF/ds, a relative model error and the μ
        uncertainty, taken not from the local slope (which hides how fast the slip grows
        towards the peak) but from the slip the same force needs on a surface 2σ more
        slippery.  If that surface could not carry the force at all, the wheel may be past
        its peak: its slip is unknown, and its speed stops counting.

        The inversion is ``core.tire.slip_from_force`` on the stable branch, done for both
        μ at once (2n lanes) and warm-started from the previous cycle with a fixed number of
        Newton steps: the core's cold start costs several times more (the test checks they
        agree).  φ(x) ≤ x, so the root is ≥ target and Newton clamped there rises
        monotonically.
        """
        n = self._n
        fa = np.abs(force_n)
        cap2 = np.concatenate((self.mu, self.mu_low)) * np.concatenate(
            (normal_load_n, normal_load_n))
        fa2 = np.concatenate((fa, fa))
        ratio = np.minimum(fa2 / np.maximum(cap2, 1.0), _MAX_RATIO)
        ang = np.arcsin(ratio) / self._c2
        target = np.tan(ang)
        e, one_e = self._e2, self._one_e2
        x = np.maximum(self._x_warm, target)
        for _ in range(_NEWTON_STEPS):
            x = np.maximum(x - (one_e * x + e * np.arctan(x) - target)
                           / (one_e + e / (1.0 + x * x)), target)
        self._x_warm = x
        slip2 = x / self._b2
        slip_abs = slip2[:n]
        cap = cap2[:n]
        # dF/ds at the root: D C cos(C atan φ) / (1 + φ²) · dφ/dx · B, with C atan φ = asin(ratio).
        xs = x[:n]
        slope = (cap * np.sqrt(1.0 - ratio[:n] ** 2) * self.c * np.cos(ang[:n]) ** 2
                 * (1.0 - self.e + self.e / (1.0 + xs * xs)) * self.b)
        slope = np.maximum(slope, 1e-3 * np.maximum(cap, 1.0))
        dmu = 0.5 * (slip2[n:] - slip_abs)
        var = (force_var / (slope * slope) + dmu * dmu + (rel_std * slip_abs) ** 2
               + self._s.slip_model_abs_std ** 2)
        beyond = fa >= _MAX_RATIO * cap2[n:]
        if np.count_nonzero(beyond):
            var = np.where(beyond, np.maximum(var, self.peak_slip ** 2), var)
        return np.copysign(slip_abs, force_n), np.asarray(var, dtype=float)

    def update(self, slip: FloatArray, slip_var: FloatArray, force_n: FloatArray,
               force_var: FloatArray, normal_load_n: FloatArray,
               normal_load_var: FloatArray, usable: BoolArray) -> None:
        """Fuse ``F_x = μ R_z g(s)`` for usable, excited wheels."""
        s = self._s
        excite = usable & (np.abs(slip) >= self._excite_slip)
        if not np.count_nonzero(excite):
            return
        # The measurement must be on the same side as the force: a wheel pushed forwards
        # with negative slip is a model mismatch, not information about μ.
        excite &= np.sign(slip) == np.sign(force_n)
        g = _shape(slip, self.b, self.c, self.e)
        h = normal_load_n * g
        x = self.b * slip
        phi = x - self.e * (x - np.arctan(x))
        dg = (np.cos(self.c * np.arctan(phi)) * self.c / (1.0 + phi * phi)
              * (1.0 - self.e + self.e / (1.0 + x * x)) * self.b)
        r = (force_var + (self.mu * normal_load_n * dg) ** 2 * slip_var
             + (self.mu * g) ** 2 * normal_load_var)
        m = excite & (np.abs(h) > 1e-6)
        if not np.count_nonzero(m):
            return
        pv = self.var[m]
        sv = h[m] * h[m] * pv + r[m]
        k = pv * h[m] / sv
        self.mu[m] = np.clip(self.mu[m] + k * (force_n[m] - h[m] * self.mu[m]),
                             s.friction_min, s.friction_max)
        self.var[m] = np.maximum((1.0 - k * h[m]) * pv, 1e-8)
        self.excited |= m
        self._update_low()

    def utilisation(self, force_n: FloatArray, normal_load_n: FloatArray,
                    pessimistic: bool = False) -> FloatArray:
        """|F_x| / (μ R_z), 0 for an unloaded wheel; ``pessimistic`` uses μ − 2σ."""
        cap = (self.mu_low if pessimistic else self.mu) * normal_load_n
        loaded = cap > 1.0
        if bool(loaded.all()):  # the usual cycle, without the dear np.where
            u = np.abs(force_n) / cap
        else:
            u = np.where(loaded, np.abs(force_n) / np.maximum(cap, 1.0), 0.0)
        return np.asarray(np.minimum(u, 10.0), dtype=float)
