"""The estimator's cycle stage by stage in Python (WheelStateEstimator._step_python and
_fuse): the first frame, the cycles the fused kernel hands back before its update, and the
reference that :func:`.fused.fused_cycle` is tested against.  Moved out of estimator.py
(module size) as they were, ``self`` named ``e``."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..core.types import Estimate, SensorFrame
from ..core.vehicle import GRAVITY_MPS2, FloatArray
from . import cycle as cy
from .gating import per_wheel, scalar_inputs
from .speed import IDX_ACCEL, IDX_GRADE, IDX_SPEED

if TYPE_CHECKING:
    from .estimator import WheelStateEstimator

_H_SPEED = (1.0, 0.0, 0.0, 0.0, 0.0)
_H_FORCE = (0.0, 1.0, 1.0, 0.0, 0.0)
NO_VALID = "no valid wheel speed: speed from IMU and ground speed only"
NONFINITE = "speed filter became non-finite: estimator reset"


def step_python(e: WheelStateEstimator, frame: SensorFrame, omega: FloatArray,
                torque: FloatArray, applied: FloatArray, t: float) -> Estimate:
    """The cycle stage by stage (the first frame, and the reference the fused cycle is
    tested against)."""
    n = e._n
    warnings: list[str] = []
    s = e._s
    wk, sc = e._wk, e._sc
    cy.screen_inputs(e._par, e._cst, wk, omega, torque, applied, sc)
    if sc[cy.S_ABSURD]:
        e._absurd_warnings(omega, warnings)
    ax, ay, yaw_meas, ground = scalar_inputs(frame, s, warnings)
    defl = None
    if frame.suspension_deflection_m is not None:
        defl = per_wheel(frame.suspension_deflection_m, n, "suspension_deflection_m",
                         e._nan)

    if e._t_last is None:
        e._rec.initialise(t, omega, wk[cy.W_FRESH] != 0.0, ground, e._bank, e._gate,
                          e._radius.radius_m)
        e._t_last = t
        wk[cy.W_FACTOR] = 1.0
        return e._finish(t, ay, defl, warnings, have_force=False)
    dt = t - e._t_last
    e._t_last = t
    dropout = dt > s.max_dt_s
    if dropout:
        warnings.append(f"dropout: {dt:.3f} s since the last frame")
    speed = e._speed
    speed.predict(dt)
    x, p = speed.x, speed.p
    v_pred = float(x[IDX_SPEED])
    v_var = float(p[IDX_SPEED, IDX_SPEED])
    cy.wheel_cycle(e._par, e._cst, wk, sc, e._bank.m, e._radius.m, e._friction.m, e._gate.m,
                   e._gate.cfg, e._geom.m, e._loads.m, t, dt, dropout,
                   math.nan if yaw_meas is None else yaw_meas, e._yaw, v_pred, v_var,
                   float(x[IDX_ACCEL]), float(p[IDX_ACCEL, IDX_ACCEL]),
                   float(x[IDX_GRADE]))
    e._yaw = float(sc[cy.S_YAW])
    if sc[cy.S_GATE]:
        warnings += e._gate.changes()
    return fuse(e, t, ax, ay, ground, defl, v_pred, warnings)


def fuse(e: WheelStateEstimator, t: float, ax: float | None, ay: float | None,
         ground: float | None, defl: FloatArray | None, v_pred: float, warnings: list[str]
         ) -> Estimate:
    """The speed filter's rows and update, the radius calibration and the finish."""
    n = e._n
    s = e._s
    wk, sc = e._wk, e._sc
    speed = e._speed
    if ax is not None:
        lp = e._loads
        speed.add_row((0.0, 1.0 + GRAVITY_MPS2 * lp.pitch_per_ax,
                       1.0 + GRAVITY_MPS2 * lp.pitch_per_gs, 1.0, 0.0), ax,
                      s.accel_noise_mps2 ** 2)
    if sc[cy.S_KNOWN] == n:
        m = e._v.mass_kg
        drag = float(e._par[cy.P_DRAG]) * v_pred * abs(v_pred)
        speed.add_row(_H_FORCE, (float(sc[cy.S_FSUM]) - float(sc[cy.S_RRSUM]) - drag) / m,
                      s.force_balance_noise_mps2 ** 2 + float(sc[cy.S_FVSUM]) / (m * m))
    fused = e._rec.wheel_row(sc, wk, warnings)
    if fused is not None:
        speed.add_row((1.0, 0.0, 0.0, 0.0, -v_pred), fused[0], fused[1])
    if sc[cy.S_VALID] == 0.0:
        warnings.append(NO_VALID)
    calibrate = False
    if ground is not None and e._rec.gate_ground(ground, warnings):
        speed.add_row(_H_SPEED, ground, s.ground_speed_noise_mps ** 2)
        # Light load judged on a surface 2σ more slippery than believed: with the wrong
        # μ, slip the model misses would be learned as a radius error.
        calibrate = bool(abs(ground) >= s.radius_cal_min_speed_mps
                         and sc[cy.S_USED] > 0
                         and float(sc[cy.S_UTILMAX]) <= s.radius_cal_max_utilisation)
    if not speed.update(learn_scale=calibrate):
        # Cannot happen with finite inputs; if it does, start again rather than emit NaN.
        warnings.append(NONFINITE)
        e.reset()
        return e._held(warnings)
    if calibrate and ground is not None:
        # The ground speed has told the filter how far off the radii are: move them.
        cy.calibrate(e._par, wk, e._radius.m, e._friction.m, e._loads.m,
                     ground, speed.take_scale())
    return e._finish(t, ay, defl, warnings, have_force=True)
