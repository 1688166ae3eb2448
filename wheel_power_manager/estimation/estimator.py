"""WheelStateEstimator: one call per control cycle turns a SensorFrame into an Estimate.

Structure (cost-driven, see doc/estimation.md): a 5-state filterpy Kalman filter for
``[V_x, a_x, g sin θ, IMU bias, ε]`` (:mod:`.speed`), per-wheel filters for wheel rate,
radius factor and peak μ (:mod:`.wheels`, :mod:`.friction`), the core's load model
(:mod:`.loads`) and a sensor gate (:mod:`.gating`), all per-wheel work in the compiled
kernels of :mod:`.cycle`.  No wheel is a speed reference: each valid wheel gives
``V_x = ω r (1 − s_model)`` with a variance that grows with its slip and its distance to the
friction limit, so lightly loaded wheels dominate and a spinning one fades out; a
Mahalanobis gate rejects the rest.

Cost: an ordinary cycle is one compiled call (:func:`.fused.fused_cycle`: the stages of
:meth:`WheelStateEstimator._step_python` with the same operations in the same order, so
bit-identical) plus a little Python around it (the glue between a dozen kernel calls had
cost ~55 µs of ~80 µs on 8 wheels).  The rare cycles (first frame, all wheels or the ground
speed outside their gates, lift-off, non-finite filter) are finished by the Python path,
and the warnings are worded only when the kernel's code says there are any.  The
Estimate's arrays are the rows of one reused array (record.OutputRing; its ``made``).

The frame's arrays go into the kernel as they are (conversions and shape checks had cost
~5 µs a cycle): its signature admits only float64 vectors (anything else is a TypeError at
the call, before any work) and it checks their lengths and the time first
(:data:`.fused.STOP_INPUT`, nothing written).  A frame that does not fit, a time or ground
speed that is not a plain float, and the first frame take ``_step_checked``, which
converts, checks and words everything as before.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..core.terrain import TerrainSpec
from ..core.types import Estimate, SensorFrame
from ..core.vehicle import GRAVITY_MPS2, BoolArray, FloatArray, VehicleParams
from ..errors import InputError
from . import cycle as cy
from . import fused as fu
from .fallback import finite_or_safe, prior_estimate
from .friction import FrictionEstimator
from .fused import N_OUT, fused_cycle
from .gating import WheelGate, per_wheel, scalar_inputs, torque_inputs
from .inputs import F64, ND, flat_vector, input_warnings, plain
from .inputs import given as _given
from .loads import LoadEstimator
from .record import ROWS_ARE_FIELDS, OutputRing
from .record import estimate as _estimate
from .record import estimate_rows as _estimate_rows
from .recovery import Recovery
from .settings import EstimatorSettings
from .speed import IDX_ACCEL, IDX_GRADE, IDX_SPEED, SpeedFilter
from .wheels import ContactGeometry, RadiusCalibration, WheelRateBank

_H_SPEED = (1.0, 0.0, 0.0, 0.0, 0.0)
_H_FORCE = (0.0, 1.0, 1.0, 0.0, 0.0)
_NO_VALID = "no valid wheel speed: speed from IMU and ground speed only"
_NONFINITE = "speed filter became non-finite: estimator reset"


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
        # Every per-wheel matrix is a view of rows of this one (layout fu.B_*): the fused
        # cycle takes them as one argument.
        self._big = big = np.zeros((fu.N_BIG, self._n))
        self._geom = ContactGeometry(vehicle, storage=big[fu.B_GEO:fu.N_BIG])
        self._loads = LoadEstimator(vehicle, self._s, storage=big[fu.B_LOADS:fu.B_CST])
        # ... and every small vector is a view of this one (layout fu.V_*).
        self._vec = np.zeros(fu.N_VEC)
        self._par = self._vec[fu.V_PAR:fu.V_GCFG]
        self._par[:] = fu.parameters(self._s, vehicle, self._loads)
        self._cst = big[fu.B_CST:fu.B_GEO]
        self._cst[:] = cy.constants(vehicle, terrain.rolling_resistance)
        self._nan = np.full(self._n, np.nan)  # "not given" for a per-wheel input
        self._empty = np.zeros(0)  # "not given" for the IMU vectors
        self._ring = OutputRing(N_OUT, self._n)
        #: False runs every cycle through the Python path (_step_python), for the tests
        self._fused = True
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
        big = self._big
        self._speed = SpeedFilter(s, self._terrain.grade_rad)
        self._bank = WheelRateBank(self._n, s.wheel_speed_noise_radps, s.wheel_jerk_psd,
                                   storage=big[fu.B_BANK:fu.B_RAD])
        self._radius = RadiusCalibration(self._v, s, storage=big[fu.B_RAD:fu.B_FRIC])
        self._friction = FrictionEstimator(self._terrain, s, storage=big[fu.B_FRIC:fu.B_GATE])
        self._gate = WheelGate(self._v.wheel_names, s, storage=big[fu.B_GATE:fu.B_LOADS])
        self._loads.update(0.0, 0.0, 0.0, GRAVITY_MPS2 * math.sin(self._terrain.grade_rad),
                           0.0, None)
        vec = self._vec
        self._rec = Recovery(self._s, self._speed, storage=vec[fu.V_ST:fu.N_VEC])
        vec[fu.V_GCFG:fu.V_SC] = self._gate.cfg
        self._t_last: float | None = None
        self._last: Estimate | None = None
        self._yaw = 0.0
        self._wk = big[fu.B_WK:fu.B_BANK]
        self._wk[:] = 0.0
        self._sc = vec[fu.V_SC:fu.V_ST]
        self._sc[:] = 0.0

    def step(self, frame: SensorFrame, applied_torque_nm: FloatArray | None = None) -> Estimate:
        """Advance to ``frame.t_s`` and fuse the frame.  Out-of-order, repeated or non-finite
        times are rejected (warning, state held).  ``applied_torque_nm`` (N·m per wheel) is
        used where the frame carries no measured torque."""
        t_last = self._t_last  # the fast step: module docstring
        t = frame.t_s
        g = frame.ground_speed_mps
        if (t_last is None or type(t) is not float or (g is not None and type(g) is not float)
                or not self._fused or not self._speed.bound()):
            return self._step_checked(frame, applied_torque_nm)
        omega, torque = frame.wheel_speed_radps, frame.wheel_torque_nm
        acc, gyr, defl = frame.accel_mps2, frame.gyro_radps, frame.suspension_deflection_m
        # A refused call is slow (~0.6 ms: numba words its error), so the plainly other
        # forms (lists, other dtypes) go to the checked step without trying.
        if not (((type(omega) is ND and omega.dtype is F64) or plain(omega))
                and ((type(torque) is ND and torque.dtype is F64) or plain(torque))
                and plain(acc) and plain(gyr)  # (None written out: a call costs more)
                and (applied_torque_nm is None or plain(applied_torque_nm))
                and (defl is None or plain(defl))):
            return self._step_checked(frame, applied_torque_nm)
        nan = self._nan
        return self._run(frame, nan if omega is None else omega,
                         nan if torque is None else torque,
                         nan if applied_torque_nm is None else applied_torque_nm, acc, gyr,
                         defl, t, t_last, math.nan if g is None else g, applied_torque_nm,
                         False)

    def _run(self, frame: SensorFrame, omega: FloatArray, torque: FloatArray,
             applied: FloatArray, acc: FloatArray | None, gyr: FloatArray | None,
             defl: FloatArray | None, t: float, t_last: float, ground: float,
             applied_given: FloatArray | None, checked: bool) -> Estimate:
        """The fused cycle; unless the inputs are ``checked``, a refused call (TypeError, no
        work done) or STOP_INPUT (nothing written) sends the frame to the checked step."""
        out, rows, valid, template = self._ring.take_set()
        try:
            res = fused_cycle(
                self._vec, self._big, self._speed.buf, omega, torque, applied,
                self._empty if acc is None else acc, self._empty if gyr is None else gyr,
                self._loads._no_defl if defl is None else defl, out, valid, t, t_last,
                self._yaw, ground, acc is not None, gyr is not None,
                frame.ground_speed_mps is not None)
        except TypeError:
            if checked:  # as it always was (e.g. a read-only wheel-speed array)
                raise
            return self._step_checked(frame, applied_given)
        except np.linalg.LinAlgError:
            # Only the update's inverse raises (a non-finite covariance), after the
            # per-wheel work: leave what the Python path has set by then.
            self._t_last = t
            self._yaw = float(self._sc[cy.S_YAW])
            if self._sc[cy.S_GATE]:
                self._gate.changes()
            raise
        code, m, v, p00, a, p11, yaw, grade = res
        if code:
            if code == fu.STOP_INPUT and not checked:
                return self._step_checked(frame, applied_given)
            self._t_last = t
            self._yaw = yaw
            return self._rare(int(code), frame, omega, t, t - t_last, int(m), defl, res,
                              out, valid)
        self._t_last = t
        self._yaw = yaw
        self._speed.publish(int(m))
        est = _estimate_rows(t, v, p00, a, p11, yaw, grade, rows, valid, template)
        self._last = est
        self._ring.made = (est, out) if ROWS_ARE_FIELDS else None
        return est

    def _step_checked(self, frame: SensorFrame, applied_torque_nm: FloatArray | None
                      ) -> Estimate:
        """:meth:`step` with every input converted and checked in Python first (the first
        frame, rejected frames, inputs of other types, and the errors' wording)."""
        n = self._n
        omega = per_wheel(frame.wheel_speed_radps, n, "wheel_speed_radps", self._nan)
        torque, applied = torque_inputs(frame, applied_torque_nm, n, self._nan)
        t = float(frame.t_s)
        if not math.isfinite(t):
            return self._held(["frame rejected: non-finite t_s"])
        t_last = self._t_last
        if t_last is not None and t <= t_last:
            return self._held([f"frame rejected: t_s {t:.6f} not after {t_last:.6f} "
                               "(out of order or repeated)"])
        speed = self._speed
        if t_last is None or not self._fused or not speed.bound():
            return self._step_python(frame, omega, torque, applied, t)
        acc = flat_vector(frame.accel_mps2)
        gyr = flat_vector(frame.gyro_radps)
        g = frame.ground_speed_mps
        ground = math.nan if g is None else float(g)
        defl = frame.suspension_deflection_m
        if defl is not None:
            defl = per_wheel(defl, n, "suspension_deflection_m", self._nan)
            if not defl.flags.writeable:  # the kernels' signatures want writeable arrays
                return self._step_python(frame, omega, torque, applied, t)
        return self._run(frame, omega, torque, applied, acc, gyr, defl, t, t_last, ground,
                         applied_torque_nm, True)

    # ------------------------------------------------------------------ the Python path
    def _rare(self, code: int, frame: SensorFrame, omega: FloatArray, t: float, dt: float,
              m: int, defl: FloatArray | None, res: tuple[float, ...], out: FloatArray,
              valid: BoolArray) -> Estimate:
        """The rest of a cycle :func:`.fused.fused_cycle` handed back, and its warnings."""
        warnings: list[str] = []
        sc = self._sc
        if code & fu.WARN_ABSURD:
            self._absurd_warnings(omega, warnings)
        input_warnings(code, frame, dt, warnings)
        if code & fu.WARN_GATE:
            warnings += self._gate.changes()
        ay = _given(sc[cy.S_AY])
        if code & fu.STOP_FUSE:
            return self._fuse(t, _given(sc[cy.S_AX]), ay, _given(sc[cy.S_GROUND]), defl,
                              self._speed.speed_mps, warnings)
        if code & fu.WARN_NO_VALID:
            warnings.append(_NO_VALID)
        if code & fu.STOP_NONFINITE:
            warnings.append(_NONFINITE)
            self.reset()
            return self._held(warnings)
        self._speed.publish(m)
        if code & fu.STOP_LIFT:
            return self._finish(t, ay, defl, warnings, have_force=True)
        if code & fu.WARN_EXCLUDED:
            warnings += self._gate.excluded_warnings()
        v, p00, a, p11, yaw, grade = res[2:]
        est = _estimate(t, v, p00, a, p11, yaw, grade, out, valid, tuple(warnings))
        if code & fu.WARN_NONFINITE:
            est = finite_or_safe(est, self._v)
        self._last = est
        return est

    def _absurd_warnings(self, omega: FloatArray, warnings: list[str]) -> None:
        fresh = self._wk[cy.W_FRESH] != 0.0
        for i in np.flatnonzero(~fresh & ~np.isnan(omega)):
            warnings.append(f"wheel {self._v.wheel_names[i]}: absurd sample "
                            f"{omega[i]!r} rad/s rejected")

    def _step_python(self, frame: SensorFrame, omega: FloatArray, torque: FloatArray,
                     applied: FloatArray, t: float) -> Estimate:
        """The cycle stage by stage (the first frame, and the reference the fused cycle is
        tested against)."""
        n = self._n
        warnings: list[str] = []
        s = self._s
        wk, sc = self._wk, self._sc
        cy.screen_inputs(self._par, self._cst, wk, omega, torque, applied, sc)
        if sc[cy.S_ABSURD]:
            self._absurd_warnings(omega, warnings)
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
        return self._fuse(t, ax, ay, ground, defl, v_pred, warnings)

    def _fuse(self, t: float, ax: float | None, ay: float | None, ground: float | None,
              defl: FloatArray | None, v_pred: float, warnings: list[str]) -> Estimate:
        """The speed filter's rows and update, the radius calibration and the finish."""
        n = self._n
        s = self._s
        wk, sc = self._wk, self._sc
        speed = self._speed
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
            warnings.append(_NO_VALID)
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
            warnings.append(_NONFINITE)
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
