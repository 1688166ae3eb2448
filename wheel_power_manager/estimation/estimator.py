"""WheelStateEstimator: one call per control cycle turns a SensorFrame into an Estimate.

Structure (cost-driven, see doc/estimation.md): a 4-state filterpy Kalman filter for
``[V_x, a_x, g sin θ, IMU bias]`` (:mod:`.speed`), per-wheel vectorised filters for wheel rate,
radius factor and peak μ (:mod:`.wheels`, :mod:`.friction`), the core's load model
(:mod:`.loads`) and a sensor gate (:mod:`.gating`).  No wheel is a speed reference: each
valid wheel gives ``V_x = ω r (1 − s_model)`` with a variance that grows with its slip and
its distance to the friction limit, so lightly loaded wheels dominate and a spinning one
fades out; a Mahalanobis gate rejects the rest.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..core.terrain import TerrainSpec
from ..core.types import Estimate, SensorFrame
from ..core.vehicle import GRAVITY_MPS2, BoolArray, FloatArray, VehicleParams
from ..errors import InputError
from .fallback import finite_or_safe, prior_estimate
from .friction import FrictionEstimator
from .gating import (
    MAX_YAW_RATE_RADPS,
    WheelGate,
    all_true,
    per_wheel,
    scalar_inputs,
    torque_inputs,
)
from .loads import LoadEstimator
from .settings import EstimatorSettings
from .speed import IDX_ACCEL, IDX_GRADE, IDX_SPEED, ScalarMeasurement, SpeedFilter
from .wheel_loops import (
    LOOP_MAX_WHEELS,
    equivalent_speed_loop,
    forces_loop,
    fuse_loop,
    jump_loop,
    slip_loop,
)
from .wheels import ContactGeometry, RadiusCalibration, WheelRateBank, slip_ratio

_REACQUIRE_CYCLES = 5
_ROLLING_FADE_MPS = 0.5
_YAW_TIME_CONSTANT_S = 0.05
_H_SPEED = (1.0, 0.0, 0.0, 0.0, 0.0)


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
        self._rr_coef = terrain.rolling_resistance
        self._inertia = np.asarray(vehicle.wheel_inertia_kgm2, dtype=float)
        lim = np.maximum(np.abs(vehicle.max_torque_nm), np.abs(vehicle.min_torque_nm))
        self._torque_limit = 2.0 * lim + 1.0
        self._drag_coef = 0.5 * vehicle.air_density_kgpm3 * vehicle.drag_area_m2
        self._non_steered_axles = [k for k, a in enumerate(vehicle.axles) if not a.steered]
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
        self._t_last: float | None = None
        self._last: Estimate | None = None
        self._yaw = 0.0
        self._ground_rejects = 0
        self._all_rejected = 0
        self._force_n = np.zeros(self._n)

    def step(self, frame: SensorFrame, applied_torque_nm: FloatArray | None = None) -> Estimate:
        """Advance to ``frame.t_s`` and fuse the frame.  Out-of-order, repeated or non-finite
        times are rejected (warning, state held).  ``applied_torque_nm`` (N·m per wheel) is
        used where the frame carries no measured torque."""
        omega = per_wheel(frame.wheel_speed_radps, self._n, "wheel_speed_radps")
        torque = torque_inputs(frame, applied_torque_nm, self._n, self._torque_limit)
        t = float(frame.t_s)
        if not math.isfinite(t):
            return self._held(["frame rejected: non-finite t_s"])
        if self._t_last is not None and t <= self._t_last:
            return self._held([f"frame rejected: t_s {t:.6f} not after {self._t_last:.6f} "
                               "(out of order or repeated)"])
        warnings: list[str] = []
        s = self._s
        fresh, absurd = self._gate.screen(omega)
        if np.count_nonzero(absurd):
            for i in np.flatnonzero(absurd):
                warnings.append(f"wheel {self._v.wheel_names[i]}: absurd sample "
                                f"{omega[i]!r} rad/s rejected")
        ax, ay, yaw_meas, ground = scalar_inputs(frame, s, warnings)
        defl = None
        if frame.suspension_deflection_m is not None:
            defl = per_wheel(frame.suspension_deflection_m, self._n,
                             "suspension_deflection_m")
        known = np.isfinite(torque)

        if self._t_last is None:
            self._initialise(t, omega, fresh, ground)
            self._t_last = t
            return self._finish(t, self._geom.ones, fresh, known, ay, defl, warnings)
        dt = t - self._t_last
        self._t_last = t
        if dt > s.max_dt_s:
            warnings.append(f"dropout: {dt:.3f} s since the last frame")
            # Do not extrapolate the wheels' old angular accelerations across the gap.
            self._bank.omega_dot[:] = 0.0
        self._speed.predict(dt)
        self._bank.predict(dt)
        self._radius.predict(dt)
        self._friction.predict(dt)

        speed = self._speed
        v_pred = speed.speed_mps
        v_std = math.sqrt(speed.speed_var)
        bank = self._bank
        nu, s_nu = bank.innovation(omega)
        jump = (jump_loop(fresh, bank.initialised, nu, s_nu, s.wheel_gate_sigma,
                           s.max_wheel_accel_radps2 * dt)
                if self._n <= LOOP_MAX_WHEELS else None)
        if jump is None:
            jump = fresh & bank.initialised & (
                np.abs(nu) > s.wheel_gate_sigma * np.sqrt(s_nu) + s.max_wheel_accel_radps2 * dt)
        self._update_yaw(yaw_meas, dt)
        radius = self._radius.radius_m
        factor = self._geom.factor(self._yaw, v_pred)
        # NaN where no usable sample (absurd values must not reach any arithmetic).
        r_eff = radius / factor
        v_wheel_raw = (omega if all_true(fresh) else np.where(fresh, omega, np.nan)) * r_eff
        warnings += self._gate.judge(t, omega, fresh, jump, v_wheel_raw, v_pred, v_std,
                                     float(speed.x[IDX_ACCEL]))
        valid = self._gate.valid
        good = fresh & ~jump & valid
        new = fresh & ~(bank.initialised & valid)
        bank.update(omega, good & bank.initialised)
        if np.count_nonzero(new):
            # Newcomers and excluded wheels follow their own sensor, so the jump test
            # tells a sensor that is merely wrong from one that is erratic.
            bank.reset_wheels(new, omega)

        all_known = all_true(known)
        force_circ, force_var = self._forces(torque, known, radius)
        loads = self._loads.loads_n
        rr = self._rolling_resistance_n(loads, v_pred)
        fx = force_circ - rr  # the tyre's force: circumferential less rolling resistance
        slip_m, slip_m_var = self._friction.model_slip(
            fx, loads, force_var,
            s.slip_model_rel_std if all_known else s.slip_model_rel_std_no_torque)

        rows: list[ScalarMeasurement] = []
        if ax is not None:
            lp = self._loads
            rows.append(ScalarMeasurement(
                (0.0, 1.0 + GRAVITY_MPS2 * lp.pitch_per_ax,
                 1.0 + GRAVITY_MPS2 * lp.pitch_per_gs, 1.0, 0.0), ax, s.accel_noise_mps2 ** 2))
        if all_known:
            m = self._v.mass_kg
            drag = self._drag_coef * v_pred * abs(v_pred)
            z = (float(force_circ.sum()) - float(rr.sum()) - drag) / m
            var = s.force_balance_noise_mps2 ** 2 + float(force_var.sum()) / (m * m)
            rows.append(ScalarMeasurement((0.0, 1.0, 1.0, 0.0, 0.0), z, var))
        if self._n <= LOOP_MAX_WHEELS:
            v_eq, v_eq_var = equivalent_speed_loop(v_wheel_raw, r_eff, slip_m, slip_m_var,
                                                    self._radius.var,
                                                    s.wheel_speed_noise_radps)
        else:
            one_minus = 1.0 - slip_m
            v_eq = v_wheel_raw * one_minus
            v_eq_var = (v_wheel_raw * v_wheel_raw * (slip_m_var + self._radius.var)
                        + (r_eff * s.wheel_speed_noise_radps * one_minus) ** 2)
        row = self._fuse_wheels(good, v_eq, v_eq_var, v_pred, warnings)
        if row is not None:
            rows.append(row)
        if not np.count_nonzero(valid):
            warnings.append("no valid wheel speed: speed from IMU and ground speed only")
        ground_used = ground is not None and self._gate_ground(ground, warnings)
        calibrate = False
        if ground_used and ground is not None:
            rows.append(ScalarMeasurement(_H_SPEED, ground, s.ground_speed_noise_mps ** 2))
            # Light load judged on a surface 2σ more slippery than believed: with the wrong
            # μ, slip the model misses would be learned as a radius error.
            util = self._friction.utilisation(fx, loads, pessimistic=True)
            used = good & np.isfinite(v_eq)
            calibrate = bool(abs(ground) >= s.radius_cal_min_speed_mps
                             and np.count_nonzero(used) > 0
                             and float(util[used].max()) <= s.radius_cal_max_utilisation)
        speed.update(rows, learn_scale=calibrate)
        if not speed.is_finite():
            # Cannot happen with finite inputs; if it does, start again rather than emit NaN.
            warnings.append("speed filter became non-finite: estimator reset")
            self.reset()
            return self._held(warnings)
        if calibrate and ground is not None:
            # The ground speed has told the filter how far off the radii are: move them.
            self._radius.apply_common(speed.take_scale())
            self._calibrate_radius(ground, omega, good, factor, fx, loads, slip_m, slip_m_var)
        return self._finish(t, factor, fresh, known, ay, defl, warnings, slip_m, slip_m_var,
                            fx, force_var)

    # ------------------------------------------------------------------ internals
    def _initialise(self, t: float, omega: FloatArray, fresh: BoolArray,
                    ground: float | None) -> None:
        self._bank.reset_wheels(fresh, omega)
        self._gate.first_contact(t, fresh)
        if ground is not None:
            self._speed.initialise(ground, self._s.ground_speed_noise_mps ** 2)
        elif np.count_nonzero(fresh):
            v0 = float(np.median(omega[fresh] * self._radius.radius_m[fresh]))
            self._speed.initialise(v0, (0.05 * abs(v0) + 0.2) ** 2)
        else:
            self._speed.initialise(0.0, 100.0)

    def _update_yaw(self, yaw_meas: float | None, dt: float) -> None:
        if yaw_meas is not None:
            self._yaw = yaw_meas
            return
        # No gyro: the speed difference across the axles that do not steer.
        vw = self._bank.omega * self._radius.radius_m
        ok = self._gate.valid & self._bank.initialised
        rates = [(vw[2 * k + 1] - vw[2 * k]) / self._v.axles[k].track_m
                 for k in self._non_steered_axles if ok[2 * k] and ok[2 * k + 1]]
        if rates:
            alpha = dt / (_YAW_TIME_CONSTANT_S + dt)
            meas = min(max(float(np.mean(rates)), -MAX_YAW_RATE_RADPS), MAX_YAW_RATE_RADPS)
            self._yaw += alpha * (meas - self._yaw)

    def _forces(self, torque: FloatArray, known: BoolArray,
                radius: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Circumferential force per wheel, N: ``(T − I ω̇)/r`` where the torque is known,
        otherwise the rest of the total force split over the driven wheels by load."""
        s = self._s
        inertia = self._inertia
        # ω̇ ≈ a/r while the slip is steady: the vehicle's acceleration is known far better
        # than a differentiated wheel speed.  A wheel spinning up or down leaves that line
        # (its own filter's ω̇ disagrees beyond its noise) and then uses its own ω̇.
        bank = self._bank
        a = float(self._speed.x[IDX_ACCEL])
        a_var = float(self._speed.p[IDX_ACCEL, IDX_ACCEL])
        if self._n <= LOOP_MAX_WHEELS and all_true(known):
            got = forces_loop(torque, radius, inertia, bank.omega_dot, bank.p22, a, a_var,
                               s.torque_noise_nm)
            if got is not None:
                return got
        rolling = a / radius
        own = np.abs(bank.omega_dot - rolling) > 3.0 * np.sqrt(bank.p22) + 2.0
        if np.count_nonzero(own):
            wdot = np.where(own, bank.omega_dot, rolling)
            wdot_var = np.where(own, bank.p22, a_var / (radius * radius))
        else:  # the usual cycle: np.where is the dearest call on short arrays
            wdot = rolling
            wdot_var = a_var / (radius * radius)
        f = (torque - inertia * wdot) / radius
        var = (s.torque_noise_nm / radius) ** 2 + (inertia / radius) ** 2 * wdot_var
        if all_true(known):
            return f, var
        v = self._v
        f = np.where(known, f, 0.0)
        unknown = ~known
        x = self._speed.x
        loads = self._loads.loads_n
        vx = float(x[IDX_SPEED])
        rr = self._rolling_resistance_n(loads, vx)
        total = (v.mass_kg * (float(x[IDX_ACCEL]) + float(x[IDX_GRADE]))
                 + float(rr.sum()) + self._drag_coef * vx * abs(vx))
        rest = total - float(f.sum())
        share = unknown & v.driven
        if not np.count_nonzero(share):
            share = unknown
        w = np.where(share, loads, 0.0)
        wsum = float(w.sum())
        part = rest * w / wsum if wsum > 0 else np.zeros(self._n)
        # Undriven wheels with unknown torque roll (resistance only); driven ones carry
        # their load share, with a large error: the true split is unknown.
        f = np.where(unknown, part + rr * ~share, f)
        var = np.where(unknown, (0.5 * part) ** 2 + 100.0, var)
        return np.asarray(f, dtype=float), np.asarray(var, dtype=float)

    def _rolling_resistance_n(self, loads: FloatArray, speed_mps: float) -> FloatArray:
        """f R_z per wheel, N, against the motion: it fades out at standstill, where a
        stationary tyre resists nothing until pushed."""
        return np.asarray(self._rr_coef * loads
                          * min(max(speed_mps / _ROLLING_FADE_MPS, -1.0), 1.0), dtype=float)

    def _fuse_wheels(self, cand: BoolArray, v_eq: FloatArray, v_var: FloatArray,
                     v_pred: float, warnings: list[str]) -> ScalarMeasurement | None:
        """One row from every consistent wheel: ``z = V − V̂ ε`` (see :mod:`.speed`)."""
        if not np.count_nonzero(cand):
            return None
        s = self._s
        p_vv = self._speed.speed_var
        if self._n <= LOOP_MAX_WHEELS:
            fused = fuse_loop(cand, v_eq, v_var, self._speed.speed_mps, p_vv,
                               s.wheel_gate_sigma ** 2)
            if fused is not None:
                self._all_rejected = 0
                return ScalarMeasurement((1.0, 0.0, 0.0, 0.0, -v_pred), fused[0], fused[1])
        nu = v_eq - self._speed.speed_mps
        ok = cand & (nu * nu <= s.wheel_gate_sigma ** 2 * (p_vv + v_var))
        if not np.count_nonzero(ok):
            self._all_rejected += 1
            if self._all_rejected < _REACQUIRE_CYCLES:
                return None
            med = float(np.median(v_eq[cand]))
            ok = cand & (np.abs(v_eq - med) <= s.wheel_gate_sigma * np.sqrt(v_var)
                         + 0.02 * abs(med) + 0.1)
            if not np.count_nonzero(ok):
                return None
            off = med - self._speed.speed_mps
            warnings.append(f"speed re-acquired from the wheels (prediction off by {off:+.2f}"
                            " m/s)")
            self._speed.inflate_speed(off * off)
        self._all_rejected = 0
        w = 1.0 / v_var[ok]
        wsum = float(w.sum())
        return ScalarMeasurement((1.0, 0.0, 0.0, 0.0, -v_pred),
                                 float((w * v_eq[ok]).sum()) / wsum, 1.0 / wsum)

    def _gate_ground(self, ground: float, warnings: list[str]) -> bool:
        s = self._s
        nu = ground - self._speed.speed_mps
        var = self._speed.speed_var + s.ground_speed_noise_mps ** 2
        if nu * nu <= s.ground_gate_sigma ** 2 * var:
            self._ground_rejects = 0
            return True
        self._ground_rejects += 1
        if self._ground_rejects >= s.ground_reject_limit:
            warnings.append(f"ground speed disagrees by {nu:+.2f} m/s for "
                            f"{self._ground_rejects} samples: trusted, speed re-acquired")
            self._speed.inflate_speed(nu * nu)
            self._ground_rejects = 0
            return True
        warnings.append(f"ground speed {ground:.2f} m/s rejected (innovation {nu:+.2f} m/s)")
        return False

    def _calibrate_radius(self, ground: float, omega: FloatArray, good: BoolArray,
                          factor: FloatArray, force_n: FloatArray, loads: FloatArray,
                          slip_m: FloatArray, slip_m_var: FloatArray) -> None:
        """Each lightly loaded wheel's radius relative to the others, from
        ``V_ground·c / (ω r̂ (1 − s_model))`` (c: contact speed factor in a turn)."""
        s = self._s
        util = self._friction.utilisation(force_n, loads, pessimistic=True)
        cal = good & (util <= s.radius_cal_max_utilisation) & (np.abs(omega) > 0.5)
        if not np.count_nonzero(cal):
            return
        om = np.where(cal, omega, 1.0)
        one_minus = 1.0 - slip_m
        meas = ground * factor / (om * self._radius.radius_m * one_minus)
        mvar = ((s.ground_speed_noise_mps / ground) ** 2 + slip_m_var / (one_minus * one_minus)
                + (s.wheel_speed_noise_radps / om) ** 2)
        self._radius.update_relative(meas, mvar, cal)

    def _finish(self, t: float, factor: FloatArray, fresh: BoolArray, known: BoolArray,
                ay: float | None, defl: FloatArray | None, warnings: list[str],
                slip_m: FloatArray | None = None, slip_m_var: FloatArray | None = None,
                force_n: FloatArray | None = None,
                force_var: FloatArray | None = None) -> Estimate:
        s = self._s
        x = self._speed.x
        p = self._speed.p
        v, a, gs = float(x[IDX_SPEED]), float(x[IDX_ACCEL]), float(x[IDX_GRADE])
        accel_y = ay if ay is not None else v * self._yaw
        self._loads.update(a, float(p[1, 1]), accel_y, gs, float(p[2, 2]), defl)
        loads = self._loads.loads_n
        radius = self._radius.radius_m
        bank = self._bank
        # δs = −(δV − V δε)/(ω r̂): the speed and the common radius errors partly cancel.
        common = float(p[0, 0]) - 2.0 * v * float(p[0, 4]) + v * v * float(p[4, 4])
        if self._n <= LOOP_MAX_WHEELS:
            slip, slip_var = slip_loop(v, bank.omega, radius, factor, bank.p11,
                                        self._radius.var, common, s.slip_speed_floor_mps)
        else:
            vw = bank.omega * radius / factor
            den = np.maximum(np.abs(vw), s.slip_speed_floor_mps)
            slip = slip_ratio(v, vw, s.slip_speed_floor_mps)
            slip_var = (common + vw * vw * (bank.p11 / np.maximum(bank.omega ** 2, 1e-6)
                                            + self._radius.var)) / (den * den)
        valid = self._gate.valid & bank.initialised
        if not all_true(valid):
            if slip_m is not None and slip_m_var is not None:
                slip = np.where(valid, slip, slip_m)
                slip_var = np.where(valid, slip_var, slip_m_var + 0.01)
            else:
                slip = np.where(valid, slip, 0.0)
                slip_var = np.where(valid, slip_var, 1.0)
        if force_n is not None and force_var is not None:
            if abs(v) > 1.0:
                self._friction.update(slip, slip_var, force_n, force_var, loads,
                                      self._loads.var, valid & known & fresh)
            self._force_n = force_n
        util = self._friction.utilisation(self._force_n, loads)
        grade = math.asin(min(max(gs / GRAVITY_MPS2, -1.0), 1.0))
        warnings += self._gate.excluded_warnings()
        est = Estimate(
            t_s=t, speed_mps=v, speed_var=float(p[0, 0]), accel_mps2=a,
            accel_var=float(p[1, 1]), yaw_rate_radps=float(self._yaw), grade_rad=grade,
            slip=slip, slip_var=slip_var, normal_load_n=loads.copy(),
            normal_load_var=self._loads.var.copy(), rolling_radius_m=radius,
            friction_utilisation=util, friction_peak=self._friction.mu.copy(),
            friction_peak_var=self._friction.var.copy(), wheel_valid=valid,
            warnings=tuple(warnings))
        est = finite_or_safe(est, self._v)
        self._last = est
        return est

    def _held(self, warnings: list[str]) -> Estimate:
        if self._last is None:
            return prior_estimate(self._v, self._terrain, tuple(warnings))
        return replace(self._last, warnings=tuple(warnings) + self._last.warnings)

