"""Per-wheel small filters, vectorised over the wheels (one numpy op serves every wheel).

- :class:`WheelRateBank`: a 2-state Kalman filter per wheel on ``[ω (rad/s), ω̇ (rad/s²)]``
  (white angular jerk).  It is the textbook KF, written element-wise so that 16 wheels cost
  what one filterpy filter costs; ``test_estim_wheels`` checks it against filterpy's
  ``KalmanFilter`` run wheel by wheel.
- :class:`RadiusCalibration`: a scalar KF per wheel on the radius factor ``k_i = r_i / r_nom,i``,
  updated only when a ground speed is there, held (mean unchanged) when it is not.
- :func:`slip_ratio`: ``s = 1 − V_x / (ω r)`` with the denominator held above a speed floor.
- :class:`ContactGeometry`: the wheel's speed along its heading per unit V_x in a turn.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.vehicle import BoolArray, FloatArray, VehicleParams
from .settings import EstimatorSettings


class WheelRateBank:
    """One ``[ω, ω̇]`` Kalman filter per wheel (see module docstring)."""

    def __init__(self, n_wheels: int, speed_noise_radps: float, jerk_psd: float) -> None:
        self.n = n_wheels
        self.r = speed_noise_radps ** 2
        self.q = jerk_psd
        self.omega = np.zeros(n_wheels)
        self.omega_dot = np.zeros(n_wheels)
        self.p11 = np.full(n_wheels, 1e6)
        self.p12 = np.zeros(n_wheels)
        self.p22 = np.full(n_wheels, 1e4)
        self.initialised = np.zeros(n_wheels, dtype=bool)

    def reset_wheels(self, mask: BoolArray, omega_radps: FloatArray) -> None:
        """(Re)start the filters of ``mask`` at a measured speed, rate unknown."""
        self.omega[mask] = omega_radps[mask]
        self.omega_dot[mask] = 0.0
        self.p11[mask] = self.r
        self.p12[mask] = 0.0
        self.p22[mask] = 1e2
        self.initialised[mask] = True

    def predict(self, dt_s: float) -> None:
        dt = dt_s
        q = self.q
        self.omega += self.omega_dot * dt
        p12 = self.p12
        p22 = self.p22
        self.p11 += 2.0 * dt * p12 + dt * dt * p22 + q * dt ** 3 / 3.0
        self.p12 = p12 + dt * p22 + q * dt * dt / 2.0
        self.p22 = p22 + q * dt

    def innovation(self, z_radps: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Innovation ``z − ω`` and its variance, per wheel (NaN where z is NaN)."""
        return z_radps - self.omega, self.p11 + self.r

    def update(self, z_radps: FloatArray, mask: BoolArray) -> None:
        """Update the wheels in ``mask`` with their samples ``z`` (rad/s)."""
        count = int(np.count_nonzero(mask))
        if count == 0:
            return
        if count < self.n:
            self._update_masked(z_radps, mask)
            return
        # Every wheel has a sample (the usual cycle): no fancy indexing.
        p11, p12 = self.p11, self.p12
        s = p11 + self.r
        k1 = p11 / s
        k2 = p12 / s
        nu = z_radps - self.omega
        self.omega = self.omega + k1 * nu
        self.omega_dot = self.omega_dot + k2 * nu
        self.p22 = self.p22 - k2 * p12
        self.p11 = p11 - k1 * p11
        self.p12 = p12 - k1 * p12

    def _update_masked(self, z_radps: FloatArray, mask: BoolArray) -> None:
        s = self.p11[mask] + self.r
        k1 = self.p11[mask] / s
        k2 = self.p12[mask] / s
        nu = z_radps[mask] - self.omega[mask]
        self.omega[mask] += k1 * nu
        self.omega_dot[mask] += k2 * nu
        p12 = self.p12[mask]
        self.p22[mask] -= k2 * p12
        self.p11[mask] -= k1 * self.p11[mask]
        self.p12[mask] = p12 - k1 * p12


class RadiusCalibration:
    """Per-wheel radius factor ``k_i = r_i / r_nom,i`` (vectorised scalar filters).

    The common part of the radius error lives in the central speed filter (ε, estimated only
    from a ground speed) and is applied here by :meth:`apply_common`.  The per-wheel filters
    learn how each wheel differs from the others (:meth:`update_relative`, innovations with
    their mean removed), so the two never count the same information twice.  Without a
    ground speed neither moves: the factors are held.
    """

    def __init__(self, vehicle: VehicleParams, settings: EstimatorSettings) -> None:
        self.nominal_m = np.asarray(vehicle.rolling_radius_m, dtype=float).copy()
        self._s = settings
        n = vehicle.n_wheels
        self.factor = np.ones(n)
        #: variance of each wheel's factor relative to the common scale
        self.var = np.full(n, settings.radius_prior_rel_std ** 2)
        self.updates = np.zeros(n, dtype=np.int64)
        self.radius_m = self.nominal_m.copy()

    def predict(self, dt_s: float) -> None:
        # The mean is held; only the belief in it fades, never below the prior.
        self.var = np.minimum(self.var + self._s.radius_psd * dt_s,
                              self._s.radius_prior_rel_std ** 2)

    def apply_common(self, eps: float) -> None:
        """Every radius is ``(1 + ε)`` times what it was believed to be."""
        self._set(self.factor * (1.0 + eps))

    def update_relative(self, ratio: FloatArray, ratio_var: FloatArray,
                        mask: BoolArray) -> None:
        """``ratio_i ≈ k_i,true / k_i`` measured for the wheels in mask; only its deviation
        from the (information-weighted) mean over those wheels is used."""
        if np.count_nonzero(mask) < 2:
            return
        v = self.var[mask]
        rv = ratio_var[mask]
        r = ratio[mask]
        w = 1.0 / (v + rv)
        nu = r - float((w * r).sum()) / float(w.sum())
        k = v / (v + rv)
        new = self.factor.copy()
        new[mask] = self.factor[mask] * (1.0 + k * nu)
        self.var[mask] = (1.0 - k) * v
        self.updates[mask] += 1
        self._set(new)

    def _set(self, factor: FloatArray) -> None:
        dev = self._s.radius_max_rel_dev
        self.factor = np.minimum(np.maximum(factor, 1.0 - dev), 1.0 + dev)
        self.radius_m = self.factor * self.nominal_m


def slip_ratio(speed_mps: float, wheel_speed_mps: FloatArray,
               floor_mps: float) -> FloatArray:
    """``s = (ω r − V) / max(|ω r|, floor)`` — equal to ``1 − V/(ω r)`` above the floor;
    clipped to [−1, 1] (a locked wheel braking is −1 in the limit)."""
    den = np.maximum(np.abs(wheel_speed_mps), floor_mps)
    return np.asarray(np.minimum(np.maximum((wheel_speed_mps - speed_mps) / den, -1.0), 1.0),
                      dtype=float)


class ContactGeometry:
    """Speed of each wheel's contact point along its heading, divided by V_x.

    Kinematic turn without side slip: the body turns about a point on the line of the
    non-steered axles (the pivot), the inner wheels run slower (``V − ψ̇ y``) and the
    steered wheels, pointed along their path, also see the ``ψ̇ (x − x_pivot)`` component.
    """

    def __init__(self, vehicle: VehicleParams) -> None:
        self.y = vehicle.wheel_y_m
        self.dx = vehicle.wheel_x_m - pivot_x_m(vehicle)
        self.steered = np.repeat(np.array([a.steered for a in vehicle.axles], dtype=bool), 2)
        self.ones = np.ones(vehicle.n_wheels)

    def factor(self, yaw_rate_radps: float, speed_mps: float) -> FloatArray:
        if abs(yaw_rate_radps) < 1e-6:
            return self.ones
        v = speed_mps if abs(speed_mps) > 0.5 else math.copysign(0.5, speed_mps)
        lon = 1.0 - (yaw_rate_radps / v) * self.y
        lat = (yaw_rate_radps / v) * self.dx
        mag = np.copysign(np.sqrt(lon * lon + lat * lat), lon)
        out = np.where(self.steered, mag, lon)
        # A wheel near the turn centre barely moves: dividing by ~0 would turn its noise
        # into any speed at all, so its factor is held away from zero (sign kept).
        return np.asarray(np.copysign(np.maximum(np.abs(out), 0.05), out), dtype=float)


def pivot_x_m(vehicle: VehicleParams) -> float:
    """x of the turn pivot: the mean x of the non-steered axles (the rear axle of a car)."""
    xs = [a.x_m for a in vehicle.axles if not a.steered]
    if not xs:
        xs = [a.x_m for a in vehicle.axles]
    return float(np.mean(xs))
