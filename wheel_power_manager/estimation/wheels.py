"""Per-wheel small filters, stored as rows of one matrix and run by compiled kernels.

- :class:`WheelRateBank`: a 2-state Kalman filter per wheel on ``[ω (rad/s), ω̇ (rad/s²)]``
  (white angular jerk).  It is the textbook KF written element-wise; ``test_estim_wheels``
  checks it against filterpy's ``KalmanFilter`` run wheel by wheel.
- :class:`RadiusCalibration`: a scalar KF per wheel on the radius factor ``k_i = r_i / r_nom,i``,
  updated only when a ground speed is there, held (mean unchanged) when it is not.
- :class:`ContactGeometry`: the wheel's speed along its heading per unit V_x in a turn.

Why matrices: a kernel call costs ~0.2 µs per array argument, so each object keeps its
per-wheel quantities as rows of one ``m`` array (the named attributes are views of those rows,
written in place, never rebound) and the estimator's cycle kernels take whole objects' ``m``.
The estimator passes ``storage``: rows of its one per-wheel matrix, so that its fused cycle
takes all of them as one argument.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel
from ..core.vehicle import BoolArray, FloatArray, VehicleParams
from .kmath import fclip, fmax, fmin
from .settings import EstimatorSettings

Mat = npt.NDArray[np.float64]

# WheelRateBank.m rows
OMEGA, OMEGA_DOT, P11, P12, P22, INIT = range(6)
N_BANK = 6
# RadiusCalibration.m rows
FACTOR, RVAR, RADIUS, NOMINAL, UPDATES = range(5)
N_RADIUS = 5
# ContactGeometry.m rows
GEO_Y, GEO_DX, GEO_STEERED = range(3)
N_GEO = 3


def rows(storage: Mat | None, k: int, n: int) -> Mat:
    """An object's ``m``: zeros of shape (k, n), in ``storage`` (rows of a larger matrix the
    estimator's fused cycle takes as one argument) when given."""
    if storage is None:
        return np.zeros((k, n))
    if storage.shape != (k, n):
        raise ValueError(f"storage of shape {storage.shape}, expected {(k, n)}")
    storage[:] = 0.0
    return storage


@kernel("void(float64[:,:], float64, float64)")
def bank_predict(m: Mat, dt: float, q: float) -> None:
    """Constant ω̇ over dt, white angular jerk of PSD ``q``."""
    for i in range(m.shape[1]):
        p12 = m[P12, i]
        p22 = m[P22, i]
        m[OMEGA, i] += m[OMEGA_DOT, i] * dt
        m[P11, i] += 2.0 * dt * p12 + dt * dt * p22 + q * dt ** 3 / 3.0
        m[P12, i] = p12 + dt * p22 + q * dt * dt / 2.0
        m[P22, i] = p22 + q * dt


@kernel("void(float64[:,:], float64[:], float64[:], float64)")
def bank_update(m: Mat, z: Mat, mask: Mat, r: float) -> None:
    """Update the wheels with ``mask != 0`` with their samples ``z`` (rad/s)."""
    for i in range(m.shape[1]):
        if mask[i] == 0.0:
            continue
        p11 = m[P11, i]
        p12 = m[P12, i]
        s = p11 + r
        k1 = p11 / s
        k2 = p12 / s
        nu = z[i] - m[OMEGA, i]
        m[OMEGA, i] += k1 * nu
        m[OMEGA_DOT, i] += k2 * nu
        m[P22, i] -= k2 * p12
        m[P11, i] = p11 - k1 * p11
        m[P12, i] = p12 - k1 * p12


@kernel("void(float64[:,:], float64[:], float64[:], float64)")
def bank_reset(m: Mat, z: Mat, mask: Mat, r: float) -> None:
    """(Re)start the wheels with ``mask != 0`` at their sample, rate unknown."""
    for i in range(m.shape[1]):
        if mask[i] != 0.0:
            m[OMEGA, i] = z[i]
            m[OMEGA_DOT, i] = 0.0
            m[P11, i] = r
            m[P12, i] = 0.0
            m[P22, i] = 1e2
            m[INIT, i] = 1.0


class WheelRateBank:
    """One ``[ω, ω̇]`` Kalman filter per wheel (see module docstring)."""

    def __init__(self, n_wheels: int, speed_noise_radps: float, jerk_psd: float,
                 storage: Mat | None = None) -> None:
        self.n = n_wheels
        self.r = speed_noise_radps ** 2
        self.q = jerk_psd
        self.m = rows(storage, N_BANK, n_wheels)
        self.m[P11] = 1e6
        self.m[P22] = 1e4
        self.omega: FloatArray = self.m[OMEGA]
        self.omega_dot: FloatArray = self.m[OMEGA_DOT]
        self.p11: FloatArray = self.m[P11]
        self.p12: FloatArray = self.m[P12]
        self.p22: FloatArray = self.m[P22]

    @property
    def initialised(self) -> BoolArray:
        return np.asarray(self.m[INIT] != 0.0)

    def reset_wheels(self, mask: BoolArray, omega_radps: FloatArray) -> None:
        bank_reset(self.m, omega_radps, mask.astype(float), self.r)

    def predict(self, dt_s: float) -> None:
        bank_predict(self.m, dt_s, self.q)

    def update(self, z_radps: FloatArray, mask: BoolArray) -> None:
        bank_update(self.m, z_radps, mask.astype(float), self.r)


@kernel("void(float64[:,:], float64, float64, float64)")
def radius_predict(m: Mat, dt: float, psd: float, prior_var: float) -> None:
    """The mean is held; only the belief in it fades, never below the prior."""
    for i in range(m.shape[1]):
        m[RVAR, i] = fmin(m[RVAR, i] + psd * dt, prior_var)


@kernel("void(float64[:,:], float64, float64)")
def radius_set(m: Mat, eps: float, max_dev: float) -> None:
    """Every factor times ``1 + eps``, held within ``1 ± max_dev``; radii follow."""
    for i in range(m.shape[1]):
        m[FACTOR, i] = fclip(m[FACTOR, i] * (1.0 + eps), 1.0 - max_dev, 1.0 + max_dev)
        m[RADIUS, i] = m[FACTOR, i] * m[NOMINAL, i]


@kernel("void(float64[:,:], float64[:], float64[:], float64[:], float64)")
def radius_update_relative(m: Mat, ratio: Mat, ratio_var: Mat, mask: Mat,
                           max_dev: float) -> None:
    """``ratio_i ≈ k_i,true / k_i`` for the wheels in mask; only its deviation from the
    information-weighted mean over those wheels is used (fewer than 2 wheels: nothing)."""
    n = m.shape[1]
    count = 0
    wsum = 0.0
    wr = 0.0
    for i in range(n):
        if mask[i] != 0.0:
            count += 1
            w = 1.0 / (m[RVAR, i] + ratio_var[i])
            wsum += w
            wr += w * ratio[i]
    if count < 2:
        return
    mean = wr / wsum
    for i in range(n):
        if mask[i] != 0.0:
            v = m[RVAR, i]
            k = v / (v + ratio_var[i])
            m[FACTOR, i] = m[FACTOR, i] * (1.0 + k * (ratio[i] - mean))
            m[RVAR, i] = (1.0 - k) * v
            m[UPDATES, i] += 1.0
    radius_set(m, 0.0, max_dev)


class RadiusCalibration:
    """Per-wheel radius factor ``k_i = r_i / r_nominal,i`` (scalar filters).

    The common part of the radius error lives in the central speed filter (ε, estimated only
    from a ground speed) and is applied here by :meth:`apply_common`.  The per-wheel filters
    learn how each wheel differs from the others (:meth:`update_relative`, innovations with
    their mean removed), so the two never count the same information twice.  Without a
    ground speed neither moves: the factors are held.
    """

    def __init__(self, vehicle: VehicleParams, settings: EstimatorSettings,
                 storage: Mat | None = None) -> None:
        self._s = settings
        n = vehicle.n_wheels
        self.m = rows(storage, N_RADIUS, n)
        self.m[NOMINAL] = np.asarray(vehicle.rolling_radius_m, dtype=float)
        self.m[FACTOR] = 1.0
        #: variance of each wheel's factor relative to the common scale
        self.m[RVAR] = settings.radius_prior_rel_std ** 2
        self.m[RADIUS] = self.m[NOMINAL]
        self.nominal_m: FloatArray = self.m[NOMINAL]
        self.factor: FloatArray = self.m[FACTOR]
        self.var: FloatArray = self.m[RVAR]
        self.radius_m: FloatArray = self.m[RADIUS]

    @property
    def updates(self) -> npt.NDArray[np.int64]:
        return np.asarray(self.m[UPDATES], dtype=np.int64)

    def predict(self, dt_s: float) -> None:
        radius_predict(self.m, dt_s, self._s.radius_psd, self._s.radius_prior_rel_std ** 2)

    def apply_common(self, eps: float) -> None:
        """Every radius is ``(1 + ε)`` times what it was believed to be."""
        radius_set(self.m, eps, self._s.radius_max_rel_dev)

    def update_relative(self, ratio: FloatArray, ratio_var: FloatArray,
                        mask: BoolArray) -> None:
        radius_update_relative(self.m, ratio, ratio_var, mask.astype(float),
                               self._s.radius_max_rel_dev)


@kernel("void(float64[:,:], float64, float64, float64[:])")
def contact_factor(g: Mat, yaw_rate: float, speed: float, out: Mat) -> None:
    """:meth:`ContactGeometry.factor` into ``out``."""
    n = g.shape[1]
    if abs(yaw_rate) < 1e-6:
        for i in range(n):
            out[i] = 1.0
        return
    v = speed if abs(speed) > 0.5 else math.copysign(0.5, speed)
    for i in range(n):
        lon = 1.0 - (yaw_rate / v) * g[GEO_Y, i]
        lat = (yaw_rate / v) * g[GEO_DX, i]
        f = math.copysign(math.sqrt(lon * lon + lat * lat), lon) if g[GEO_STEERED, i] else lon
        # A wheel near the turn centre barely moves: dividing by ~0 would turn its noise
        # into any speed at all, so its factor is held away from zero (sign kept).
        out[i] = math.copysign(fmax(abs(f), 0.05), f)


class ContactGeometry:
    """Speed of each wheel's contact point along its heading, divided by V_x.

    Kinematic turn without side slip: the body turns about a point on the line of the
    non-steered axles (the pivot), the inner wheels run slower (``V − ψ̇ y``) and the
    steered wheels, pointed along their path, also see the ``ψ̇ (x − x_pivot)`` component.
    """

    def __init__(self, vehicle: VehicleParams, storage: Mat | None = None) -> None:
        self.m = rows(storage, N_GEO, vehicle.n_wheels)
        self.m[GEO_Y] = vehicle.wheel_y_m
        self.m[GEO_DX] = vehicle.wheel_x_m - pivot_x_m(vehicle)
        self.m[GEO_STEERED] = np.repeat([float(a.steered) for a in vehicle.axles], 2)

    def factor(self, yaw_rate_radps: float, speed_mps: float) -> FloatArray:
        out = np.empty(self.m.shape[1])
        contact_factor(self.m, yaw_rate_radps, speed_mps, out)
        return out


def pivot_x_m(vehicle: VehicleParams) -> float:
    """x of the turn pivot: the mean x of the non-steered axles (the rear axle of a car)."""
    xs = [a.x_m for a in vehicle.axles if not a.steered]
    if not xs:
        xs = [a.x_m for a in vehicle.axles]
    return float(np.mean(xs))
