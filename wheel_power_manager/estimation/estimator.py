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
speed outside their gates, lift-off, non-finite filter) are finished by the Python path
(:mod:`.python_path`), and the warnings are worded only when the kernel's code says there
are any.  The Estimate's arrays are the rows of one reused array (record.OutputRing; its
``made``, and record.NEWEST).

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
from .gating import WheelGate, per_wheel, torque_inputs
from .inputs import F64, ND, flat_vector, input_warnings, plain
from .inputs import given as _given
from .loads import LoadEstimator
from .python_path import NO_VALID, NONFINITE, fuse, step_python
from .record import NEWEST as _NEWEST
from .record import ROWS_ARE_FIELDS, OutputRing
from .record import estimate as _estimate
from .record import estimate_from as _estimate_from
from .record import estimate_rows as _estimate_rows
from .recovery import Recovery
from .settings import EstimatorSettings
from .speed import IDX_ACCEL, IDX_GRADE, IDX_SPEED, SpeedFilter
from .wheels import ContactGeometry, RadiusCalibration, WheelRateBank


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
        self._speed = speed = SpeedFilter(s, self._terrain.grade_rad)
        # SpeedFilter.publish for the fast step: what each row count sets on filterpy, keyed
        # by the count as the fused cycle returns it (a float)
        self._pub = {float(m): d for m, d in enumerate(speed._pub)}
        #: the arrays SpeedFilter.bound checks filterpy's x, P, x_prior, ... against
        (x, x_prior, x_post), (p, p_prior, p_post) = speed._xs, speed._ps
        self._binding = (x, p, x_prior, p_prior, x_post, p_post)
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
        kf = self._speed._kf  # (SpeedFilter.bound written out, on its arrays)
        x, p, x_prior, p_prior, x_post, p_post = self._binding
        if (t_last is None or type(t) is not float or (g is not None and type(g) is not float)
                or not self._fused or kf.x is not x or kf.P is not p
                or kf.x_prior is not x_prior or kf.P_prior is not p_prior
                or kf.x_post is not x_post or kf.P_post is not p_post):
            return self._step_checked(frame, applied_torque_nm)
        omega, torque = frame.wheel_speed_radps, frame.wheel_torque_nm
        acc, gyr, defl = frame.accel_mps2, frame.gyro_radps, frame.suspension_deflection_m
        # A refused call is slow (~0.6 ms: numba words its error), so the plainly other
        # forms (lists, other dtypes) go to the checked step without trying.
        if not (((type(omega) is ND and omega.dtype is F64) or plain(omega))
                and ((type(torque) is ND and torque.dtype is F64) or plain(torque))
                and (acc is None or (type(acc) is ND and acc.dtype is F64 and acc.ndim == 1)
                     or plain(acc))
                and (gyr is None or (type(gyr) is ND and gyr.dtype is F64 and gyr.ndim == 1)
                     or plain(gyr))
                and (applied_torque_nm is None or plain(applied_torque_nm))
                and (defl is None or plain(defl))):
            return self._step_checked(frame, applied_torque_nm)
        # -- _run written out for the usual case (its call with 12 arguments, publish and
        # estimate_rows had cost ~1 µs a cycle in the replay)
        ring = self._ring
        out, rows, valid, template = ring.take_set()
        nan = self._nan
        try:
            res = fused_cycle(
                self._vec, self._big, self._speed.buf, nan if omega is None else omega,
                nan if torque is None else torque,
                nan if applied_torque_nm is None else applied_torque_nm,
                self._empty if acc is None else acc, self._empty if gyr is None else gyr,
                self._loads._no_defl if defl is None else defl, out, valid, t, t_last,
                self._yaw, math.nan if g is None else g, acc is not None, gyr is not None,
                g is not None)
        except TypeError:
            return self._step_checked(frame, applied_torque_nm)
        except np.linalg.LinAlgError:
            self._singular(t)
            raise
        code, m, v, p00, a, p11, yaw, grade = res
        if code:
            if code == fu.STOP_INPUT:
                return self._step_checked(frame, applied_torque_nm)
            self._t_last = t
            self._yaw = yaw
            return self._rare(int(code), frame, nan if omega is None else omega, t,
                              t - t_last, int(m), defl, res, out, valid)
        self._t_last = t
        self._yaw = yaw
        kf.__dict__.update(self._pub[m])  # (SpeedFilter.publish(int(m)))
        if template:  # (record.estimate_rows' usual case)
            est = _estimate_from(template, t, v, p00, a, p11, yaw, grade)
            self._last = est
            ring.made = _NEWEST[0] = (est, out)
            return est
        est = _estimate_rows(t, v, p00, a, p11, yaw, grade, rows, valid, template)
        self._last = est
        ring.made = (est, out) if ROWS_ARE_FIELDS else None
        if ring.made is not None:
            _NEWEST[0] = ring.made
        return est

    def _run(self, frame: SensorFrame, omega: FloatArray, torque: FloatArray,
             applied: FloatArray, acc: FloatArray | None, gyr: FloatArray | None,
             defl: FloatArray | None, t: float, t_last: float, ground: float) -> Estimate:
        """The fused cycle on inputs the checked step has converted and checked (a refused
        call raises, as it always did: e.g. a read-only wheel-speed array); :meth:`step`
        has its own copy for the usual case."""
        out, rows, valid, template = self._ring.take_set()
        try:
            res = fused_cycle(
                self._vec, self._big, self._speed.buf, omega, torque, applied,
                self._empty if acc is None else acc, self._empty if gyr is None else gyr,
                self._loads._no_defl if defl is None else defl, out, valid, t, t_last,
                self._yaw, ground, acc is not None, gyr is not None,
                frame.ground_speed_mps is not None)
        except np.linalg.LinAlgError:
            self._singular(t)
            raise
        code, m, v, p00, a, p11, yaw, grade = res
        self._t_last = t
        self._yaw = yaw
        if code:
            return self._rare(int(code), frame, omega, t, t - t_last, int(m), defl, res,
                              out, valid)
        self._speed.publish(int(m))
        est = _estimate_rows(t, v, p00, a, p11, yaw, grade, rows, valid, template)
        self._last = est
        self._ring.made = (est, out) if ROWS_ARE_FIELDS else None
        if self._ring.made is not None:
            _NEWEST[0] = self._ring.made
        return est

    def _singular(self, t: float) -> None:
        # Only the update's inverse raises (a non-finite covariance), after the per-wheel
        # work: leave what the Python path has set by then.
        self._t_last = t
        self._yaw = float(self._sc[cy.S_YAW])
        if self._sc[cy.S_GATE]:
            self._gate.changes()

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
        return self._run(frame, omega, torque, applied, acc, gyr, defl, t, t_last, ground)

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
            warnings.append(NO_VALID)
        if code & fu.STOP_NONFINITE:
            warnings.append(NONFINITE)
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
        tested against): :func:`.python_path.step_python`."""
        return step_python(self, frame, omega, torque, applied, t)

    def _fuse(self, t: float, ax: float | None, ay: float | None, ground: float | None,
              defl: FloatArray | None, v_pred: float, warnings: list[str]) -> Estimate:
        """The speed filter's rows and update, the radius calibration and the finish
        (:func:`.python_path.fuse`)."""
        return fuse(self, t, ax, ay, ground, defl, v_pred, warnings)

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
