"""Central vehicle-speed filter: a 5-state linear Kalman filter (filterpy) on
``x = [V_x (m/s), a_x (m/s²), g sin θ (m/s²), b (m/s², IMU bias), ε (common radius error)]``.

Why this structure: every wheel may be driven, so no wheel is a speed reference.  The wheels
give V through their slip model, the IMU gives ``a + g sin θ + b`` (specific force), the known
torques give ``a + g sin θ`` (force balance) and a ground speed gives V.  Grade and bias enter
the IMU the same way; only the force balance (known torques) or priors tell them apart.
ε is the fractional error common to every wheel's radius (true r = r̂ (1 + ε)): a wheel then
measures ``V/(1 + ε) ≈ V − V̂ ε``, a row whose H changes with V̂ (still linear per cycle).  It
is what keeps the filter honest about a speed that rests on the radii: without a ground speed
its variance stays at the prior and so does the speed's; with one, ε is estimated, fed back
into the radii (``take_scale``) and reset, as in an error-state filter.
All measurements of one cycle go into one stacked update: filterpy's update costs the same
for one row or five, and the wheels are fused into one row beforehand (identical H rows with
independent noise: the information-weighted mean is exactly the sequential update).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter

from ..core.vehicle import GRAVITY_MPS2, FloatArray
from .settings import EstimatorSettings

IDX_SPEED = 0
IDX_ACCEL = 1
IDX_GRADE = 2
IDX_BIAS = 3
IDX_SCALE = 4
N_STATE = 5


class ScalarMeasurement(NamedTuple):
    """One row ``z = h·x + v``, ``v ~ N(0, var)`` (a tuple: built several times a cycle)."""

    h: tuple[float, float, float, float, float]
    z: float
    var: float


class SpeedFilter:
    """filterpy ``KalmanFilter`` behind a small interface; see module docstring."""

    def __init__(self, settings: EstimatorSettings, grade_prior_rad: float) -> None:
        self._s = settings
        self._grade_prior = grade_prior_rad
        self._kf = KalmanFilter(dim_x=N_STATE, dim_z=1)
        self._f = np.eye(N_STATE)
        self._q = np.zeros((N_STATE, N_STATE))
        self._eye = np.eye(N_STATE)
        self.initialised = False

    def initialise(self, speed_mps: float, speed_var: float) -> None:
        s = self._s
        self._kf.x = np.array([speed_mps, 0.0, GRAVITY_MPS2 * np.sin(self._grade_prior), 0.0,
                               0.0])
        gstd = GRAVITY_MPS2 * s.grade_prior_std_rad
        self._kf.P = np.diag([speed_var, 1.0, gstd * gstd, s.bias_prior_std_mps2 ** 2,
                              s.radius_prior_rel_std ** 2])
        self.initialised = True

    @property
    def x(self) -> FloatArray:
        """The state vector itself (not a copy: read, do not write)."""
        return self._kf.x  # type: ignore[no-any-return]

    @property
    def p(self) -> FloatArray:
        """The covariance itself (not a copy: read, do not write)."""
        return self._kf.P  # type: ignore[no-any-return]

    @property
    def speed_mps(self) -> float:
        return float(self._kf.x[IDX_SPEED])

    @property
    def speed_var(self) -> float:
        return float(self._kf.P[IDX_SPEED, IDX_SPEED])

    def predict(self, dt_s: float) -> None:
        """Constant acceleration over dt, white jerk; grade walks with distance, bias slowly."""
        s = self._s
        f = self._f
        f[IDX_SPEED, IDX_ACCEL] = dt_s
        q = self._q
        qj = s.jerk_psd
        q[0, 0] = qj * dt_s ** 3 / 3.0
        q[0, 1] = q[1, 0] = qj * dt_s ** 2 / 2.0
        q[1, 1] = qj * dt_s
        speed = abs(float(self._kf.x[IDX_SPEED]))
        q[2, 2] = s.grade_psd * max(speed, 1.0) * dt_s
        q[3, 3] = s.bias_psd * dt_s
        q[4, 4] = s.radius_psd * dt_s
        self._kf.predict(F=f, Q=q)

    def innovation(self, h: FloatArray, z: float, var: float) -> tuple[float, float]:
        """Innovation and its variance for a row against the current (prior) state."""
        x = self.x
        p = self.p
        nu = z - float(h @ x)
        return nu, float(h @ p @ h) + var

    def update(self, rows: list[ScalarMeasurement], learn_scale: bool) -> None:
        """One stacked update with every accepted measurement of the cycle.

        ``learn_scale`` False makes ε a *consider* state (Schmidt–Kalman): its uncertainty
        still widens the others, but the update may not move it.  Only a ground speed with
        lightly loaded wheels can tell a radius error from slip; anywhere else a radius
        "learned" would be slip the tyre model missed.
        """
        if not rows:
            return
        h = np.array([r[0] for r in rows], dtype=float)
        z = np.array([r[1] for r in rows], dtype=float)
        r = np.diag([r[2] for r in rows])
        kf = self._kf
        if learn_scale:
            kf.update(z, R=r, H=h)
        else:
            schmidt_update(kf, z, r, h, self._eye)
        # Joseph form keeps P symmetric in exact arithmetic; rounding still drifts it.
        p = kf.P
        kf.P = 0.5 * (p + p.T)

    def take_scale(self) -> float:
        """Hand the estimated common radius error over to the radii and reset it to 0."""
        eps = float(self._kf.x[IDX_SCALE])
        self._kf.x[IDX_SCALE] = 0.0
        return eps

    def inflate_speed(self, extra_var: float) -> None:
        """Admit that the speed is lost (long dropout, re-acquisition): widen its variance."""
        self._kf.P[IDX_SPEED, IDX_SPEED] += extra_var

    def set_speed(self, speed_mps: float, speed_var: float) -> None:
        """Re-acquire the speed (all wheels disagreed with the prediction)."""
        self._kf.x[IDX_SPEED] = speed_mps
        p = self._kf.P
        p[IDX_SPEED, :] = 0.0
        p[:, IDX_SPEED] = 0.0
        p[IDX_SPEED, IDX_SPEED] = speed_var

    def is_finite(self) -> bool:
        return math.isfinite(float(self._kf.x.sum()) + float(self._kf.P.sum()))


def schmidt_update(kf: KalmanFilter, z: FloatArray, r: FloatArray, h: FloatArray,
                   eye: FloatArray) -> None:
    """The Kalman update of ``kf`` with ε (:data:`IDX_SCALE`) a consider state: the gain's ε
    row is zero, the covariance follows in Joseph form (valid for any gain).

    filterpy's ``update`` computes the optimal gain and its posterior, which the Schmidt
    filter would then throw away and redo; this writes the same equations once.  The state
    stays in the filterpy object (``x``, ``P``, and ``K``, ``y``, ``S`` as filterpy sets
    them, with the Schmidt gain in ``K``); test_estim_filter checks it against filterpy's
    ``update`` followed by the Schmidt correction to 1e-12.
    """
    x = kf.x
    p = kf.P
    y = z - h @ x
    pht = p @ h.T
    s = h @ pht + r
    si = np.linalg.inv(s)
    k = pht @ si
    k[IDX_SCALE, :] = 0.0
    ikh = eye - k @ h
    kf.x = x + k @ y
    kf.P = ikh @ p @ ikh.T + k @ r @ k.T
    # What filterpy's update leaves behind, so the object reads the same afterwards.
    kf.y = y
    kf.S = s
    kf.SI = si
    kf.K = k
    kf.z = z.copy()
    kf.x_post = kf.x.copy()
    kf.P_post = kf.P.copy()
    kf._log_likelihood = None
    kf._likelihood = None
    kf._mahalanobis = None
