"""WheelStateEstimator: one call per control cycle turns a SensorFrame into an Estimate.

Structure (cost-driven, see doc/estimation.md): a 5-state filterpy Kalman filter for
``[V_x, a_x, g sin θ, IMU bias, ε]`` (:mod:`.speed`), per-wheel filters for wheel rate,
radius factor and peak μ (:mod:`.wheels`, :mod:`.friction`), the core's load model
(:mod:`.loads`) and a sensor gate (:mod:`.gating`), all per-wheel work in the compiled
kernels of :mod:`.cycle`.  No wheel is a speed reference: each valid wheel gives
``V_x = ω r (1 − s_model)`` with a variance that grows with its slip and its distance to the
friction limit, so lightly loaded wheels dominate and a spinning one fades out; a
Mahalanobis gate rejects the rest.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..core.terrain import TerrainSpec
from ..core.types import Estimate, SensorFrame
from ..core.vehicle import GRAVITY_MPS2, FloatArray, VehicleParams
from ..errors import InputError
from . import cycle as cy
from .fallback import finite_or_safe, prior_estimate
from .friction import FrictionEstimator
from .gating import WheelGate, per_wheel, scalar_inputs, torque_inputs
from .loads import LoadEstimator
from .recovery import Recovery
from .settings import EstimatorSettings
from .speed import IDX_ACCEL, IDX_GRADE, IDX_SPEED, SpeedFilter
from .wheels import ContactGeometry, RadiusCalibration, WheelRateBank

_H_SPEED = (1.0, 0.0, 0.0, 0.0, 0.0)
_H_FORCE = (0.0, 1.0, 1.0, 0.0, 0.0)


class WheelStateEstimator:
    """Vehicle speed, acceleration, grade; per-wheel slip, load, radius and friction."""

    def __init__(self, vehicle: VehicleParams, terrain: TerrainSpec,
                 settings: EstimatorSettings | None = None) -> None:
        if len(terrain.surfaces) != vehicle.n_wheels:
            raise InputError(f"terrain has {len(terrain.surfaces)} surfaces for "
                             f"{vehicle.n_wheels} wheels")
        self._v = vehicle
        self._terrain = terrain
        self._s = settings or EstimatorSettings()
        self._n = vehicle.n_wheels
        self._geom = ContactGeometry(vehicle)
        self._loads = LoadEstimator(vehicle, self._s)
        self._par = cy.parameters(self._s, vehicle)
        self._cst = cy.constants(vehicle, terrain.rolling_resistance)
        self._nan = np.full(self._n, np.nan)  # "not given" for a per-wheel input
        self.reset()

    # ------------------------------------------------------------------ public interface
    @property
    def settings(self) -> EstimatorSettings:
        return self._s

    @property
    def radius_factor(self) -> FloatArray:
        """Calibrated r_i / r_nominal,i per wheel."""
        return self._radius.factor.copy()

    @property
    def radius_factor_var(self) -> FloatArray:
        return self._radius.var.copy()

    @property
    def state(self) -> FloatArray:
        """Central filter state ``[V_x m/s, a_x m/s², g sin θ m/s², IMU bias m/s², ε]``."""
        return self._speed.x.copy()

    @property
    def covariance(self) -> FloatArray:
        """Its 5×5 covariance, same order."""
        return self._speed.p.copy()

    @property
    def bias_mps2(self) -> float:
        """Estimated IMU longitudinal bias, m/s²."""
        return float(self._speed.x[3])

    def reset(self) -> None:
        """Forget everything: the next frame initialises the filters again."""
        s = self._s
        self._speed = SpeedFilter(s, self._terrain.grade_rad)
        self._bank = WheelRateBank(self._n, s.wheel_speed_noise_radps, s.wheel_jerk_psd)
        self._radius = RadiusCalibration(self._v, s)
        self._friction = FrictionEstimator(self._terrain, s)
        self._gate = WheelGate(self._v.wheel_names, s)
        self._loads.update(0.0, 0.0, 0.0, GRAVITY_MPS2 * math.sin(self._terrain.grade_rad),
                           0.0, None)
        self._rec = Recovery(self._s, self._speed)
        self._t_last: float | None = None
        self._last: Estimate | None = None
        self._yaw = 0.0
        self._wk = np.zeros((cy.N_WORK, self._n))
        self._sc = np.zeros(cy.N_SCALARS)

    def step(self, frame: SensorFrame, applied_torque_nm: FloatArray | None = None) -> Estimate:
        """Advance to ``frame.t_s`` and fuse the frame.  Out-of-order, repeated or non-finite
        times are rejected (warning, state held).  ``applied_torque_nm`` (N·m per wheel) is
        used where the frame carries no measured torque."""
        n = self._n
        omega = per_wheel(frame.wheel_speed_radps, n, "wheel_speed_radps", self._nan)
        torque, applied = torque_inputs(frame, applied_torque_nm, n, self._nan)
        t = float(frame.t_s)
        if not math.isfinite(t):
            return self._held(["frame rejected: non-finite t_s"])
        if self._t_last is not None and t <= self._t_last:
            return self._held([f"frame rejected: t_s {t:.6f} not after {self._t_last:.6f} "
                               "(out of order or repeated)"])
        warnings: list[str] = []
        s = self._s
        wk, sc = self._wk, self._sc
        cy.screen_inputs(self._par, self._cst, wk, omega, torque, applied, sc)
        if sc[cy.S_ABSURD]:
            fresh = wk[cy.W_FRESH] != 0.0
            for i in np.flatnonzero(~fresh & ~np.isnan(omega)):
                warnings.append(f"wheel {self._v.wheel_names[i]}: absurd sample "
                                f"{omega[i]!r} rad/s rejected")
        ax, ay, yaw_meas, ground = scalar_inputs(frame, s, warnings)
        defl = None
        if frame.suspension_deflection_m is not None:
            defl = per_wheel(frame.suspension_deflection_m, n, "suspension_deflection_m",
                             self._nan)

        if self._t_last is None:
            self._rec.initialise(t, omega, wk[cy.W_FRESH] != 0.0, ground, self._bank,
                                 self._gate, self._radius.radius_m)
            self._t_last = t
            wk[cy.W_FACTOR] = 1.0
            return self._finish(t, ay, defl, warnings, have_force=False)
        dt = t - self._t_last
        self._t_last = t
        dropout = dt > s.max_dt_s
        if dropout:
            warnings.append(f"dropout: {dt:.3f} s since the last frame")
        speed = self._speed
        speed.predict(dt)
        x, p = speed.x, speed.p
        v_pred = float(x[IDX_SPEED])
        v_var = float(p[IDX_SPEED, IDX_SPEED])
        cy.wheel_cycle(self._par, self._cst, wk, sc, self._bank.m, self._radius.m,
                       self._friction.m, self._gate.m, self._gate.cfg, self._geom.m,
                       self._loads.m, t, dt, dropout,
                       math.nan if yaw_meas is None else yaw_meas, self._yaw, v_pred, v_var,
                       float(x[IDX_ACCEL]), float(p[IDX_ACCEL, IDX_ACCEL]),
                       float(x[IDX_GRADE]))
        self._yaw = float(sc[cy.S_YAW])
        if sc[cy.S_GATE]:
            warnings += self._gate.changes()

        if ax is not None:
            lp = self._loads
            speed.add_row((0.0, 1.0 + GRAVITY_MPS2 * lp.pitch_per_ax,
                           1.0 + GRAVITY_MPS2 * lp.pitch_per_gs, 1.0, 0.0), ax,
                          s.accel_noise_mps2 ** 2)
        if sc[cy.S_KNOWN] == n:
            m = self._v.mass_kg
            drag = float(self._par[cy.P_DRAG]) * v_pred * abs(v_pred)
            speed.add_row(_H_FORCE, (float(sc[cy.S_FSUM]) - float(sc[cy.S_RRSUM]) - drag) / m,
                          s.force_balance_noise_mps2 ** 2 + float(sc[cy.S_FVSUM]) / (m * m))
        fused = self._rec.wheel_row(sc, wk, warnings)
        if fused is not None:
            speed.add_row((1.0, 0.0, 0.0, 0.0, -v_pred), fused[0], fused[1])
        if sc[cy.S_VALID] == 0.0:
            warnings.append("no valid wheel speed: speed from IMU and ground speed only")
        calibrate = False
        if ground is not None and self._rec.gate_ground(ground, warnings):
            speed.add_row(_H_SPEED, ground, s.ground_speed_noise_mps ** 2)
            # Light load judged on a surface 2σ more slippery than believed: with the wrong
            # μ, slip the model misses would be learned as a radius error.
            calibrate = bool(abs(ground) >= s.radius_cal_min_speed_mps
                             and sc[cy.S_USED] > 0
                             and float(sc[cy.S_UTILMAX]) <= s.radius_cal_max_utilisation)
        if not speed.update(learn_scale=calibrate):
            # Cannot happen with finite inputs; if it does, start again rather than emit NaN.
            warnings.append("speed filter became non-finite: estimator reset")
            self.reset()
            return self._held(warnings)
        if calibrate and ground is not None:
            # The ground speed has told the filter how far off the radii are: move them.
            cy.calibrate(self._par, wk, self._radius.m, self._friction.m, self._loads.m,
                         ground, speed.take_scale())
        return self._finish(t, ay, defl, warnings, have_force=True)

    # ------------------------------------------------------------------ internals
    def _finish(self, t: float, ay: float | None, defl: FloatArray | None,
                warnings: list[str], have_force: bool) -> Estimate:
        x = self._speed.x
        p = self._speed.p
        v, a, gs = float(x[IDX_SPEED]), float(x[IDX_ACCEL]), float(x[IDX_GRADE])
        p00, p11, p22 = float(p[0, 0]), float(p[1, 1]), float(p[2, 2])
        accel_y = ay if ay is not None else v * self._yaw
        self._loads.update(a, p11, accel_y, gs, p22, defl)
        # δs = −(δV − V δε)/(ω r̂): the speed and the common radius errors partly cancel.
        common = p00 - 2.0 * v * float(p[0, 4]) + v * v * float(p[4, 4])
        wk, sc = self._wk, self._sc
        cy.finish(self._par, wk, sc, self._bank.m, self._radius.m, self._friction.m,
                  self._loads.m, self._gate.m, v, common, have_force)
        grade = math.asin(min(max(gs / GRAVITY_MPS2, -1.0), 1.0))
        if sc[cy.S_VALID] < self._n:
            warnings += self._gate.excluded_warnings()
        fr = self._friction
        est = Estimate(
            t_s=t, speed_mps=v, speed_var=p00, accel_mps2=a, accel_var=p11,
            yaw_rate_radps=float(self._yaw), grade_rad=grade, slip=wk[cy.W_SLIP].copy(),
            slip_var=wk[cy.W_SLIPV].copy(), normal_load_n=self._loads.loads_n.copy(),
            normal_load_var=self._loads.var.copy(),
            rolling_radius_m=self._radius.radius_m.copy(),
            friction_utilisation=wk[cy.W_UTIL].copy(), friction_peak=fr.mu.copy(),
            friction_peak_var=fr.var.copy(), wheel_valid=wk[cy.W_VALID] != 0.0,
            warnings=tuple(warnings))
        if not math.isfinite(float(sc[cy.S_TOTAL]) + v + p00 + a + p11 + self._yaw + grade):
            est = finite_or_safe(est, self._v)
        self._last = est
        return est

    def _held(self, warnings: list[str]) -> Estimate:
        if self._last is None:
            return prior_estimate(self._v, self._terrain, tuple(warnings))
        return replace(self._last, warnings=tuple(warnings) + self._last.warnings)
