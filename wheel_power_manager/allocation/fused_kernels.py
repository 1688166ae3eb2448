"""The first kernel call of an allocation cycle, fused with what follows it when the
problem stages cleanly: a kernel call costs ~0.1 µs per argument before it runs, and on 8
wheels the per-wheel work of staging, a baseline split and its result is less than the
calls.

- :func:`staged_baseline_cycle`: cycle_kernels.stage_problem, baseline_kernels.baseline_cycle
  and result_kernels.result_quantities (baselines.py);
- :func:`staged_setup_cycle`: stage_problem and sqp_kernels.setup_cycle (qp.py);
- :func:`prepare_and_start`: an SQP pass's sqp_kernels.prepare_qp and, when a structured
  start came out and is to be tried, sqp_kernels.after_qp on it (qp.py).

Each stops right after staging unless it returned STAGE_OK (and, for the baselines, the
wheel speeds have one value per wheel): the caller then takes its step-by-step path, which
stages again and decides as before.  The numbers are those of the separate kernels (the
same functions, called in the same order).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel
from .baseline_kernels import baseline_cycle
from .cycle_kernels import STAGE_BAD_SHAPE, STAGE_OK, stage_problem
from .result_kernels import result_quantities
from .sqp_kernels import after_qp, prepare_qp, setup_cycle

F64 = npt.NDArray[np.float64]
B8 = npt.NDArray[np.bool_]

#: staged_baseline_cycle's first value when the split is not finite (after STAGE_*)
BASELINE_NOT_FINITE = 3

_STAGE_ARGS = ("float64, float64, float64, boolean, float64[:], float64[:], float64[:], "
               "float64[:], float64[:], float64[:], float64[:], float64[:], float64[:], "
               "float64[:], float64[:], float64[:], boolean, float64[:], float64[:], "
               "float64[:, :]")


@kernel(f"UniTuple(float64, 10)({_STAGE_ARGS}, int64, float64, float64, boolean, float64[:], "
        "float64[:, :], float64[:, :], float64[:], float64[:], float64[:], boolean[:])")
def staged_baseline_cycle(speed: float, demand: float, yaw_moment: float, has_yaw: bool,
                          load: F64, friction: F64, b: F64, c: F64, e: F64, radius: F64,
                          eta_pos: F64, eta_neg: F64, max_torque: F64, min_torque: F64,
                          max_power: F64, y: F64, has_rate: bool, prev: F64, step: F64,
                          inp: F64, kind: int, peak_margin: float,
                          saturation_fraction: float, has_speeds: bool, wheel_speed: F64,
                          bparts: F64, bnd: F64, force: F64, slip: F64, torque: F64,
                          saturated: B8) -> tuple[float, float, float, float, float, float,
                                                  float, float, float, float]:
    """Stage (the arguments of stage_problem, in its order), the baseline ``kind``'s cycle
    and its result quantities.  Returns (code, then result_quantities' nine values):
    code STAGE_OK with the values, else the staging code (or STAGE_BAD_SHAPE for wheel
    speeds of another length, BASELINE_NOT_FINITE for a split that is not finite) and NaN."""
    nan = np.nan
    code = stage_problem(speed, demand, yaw_moment, has_yaw, load, friction, b, c, e, radius,
                         eta_pos, eta_neg, max_torque, min_torque, max_power, y, has_rate,
                         prev, step, inp)
    if code == STAGE_OK and has_speeds and wheel_speed.shape[0] != inp.shape[1]:
        code = STAGE_BAD_SHAPE
    if code != STAGE_OK:
        return float(code), nan, nan, nan, nan, nan, nan, nan, nan, nan
    if not baseline_cycle(kind, inp, peak_margin, has_rate, speed, demand, has_speeds,
                          wheel_speed, bparts, bnd, force, slip):
        return float(BASELINE_NOT_FINITE), nan, nan, nan, nan, nan, nan, nan, nan, nan
    q = result_quantities(inp, speed, demand, force, slip, bnd, saturation_fraction, torque,
                          saturated)
    return float(STAGE_OK), q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8]


@kernel(f"UniTuple(float64, 5)({_STAGE_ARGS}, float64, boolean, boolean, float64[:], "
        "float64[:, :], float64[:, :], float64[:, :], float64[:], float64[:, :], "
        "float64[:, :], float64[:])")
def staged_setup_cycle(speed: float, demand: float, yaw_moment: float, has_yaw: bool,
                       load: F64, friction: F64, b: F64, c: F64, e: F64, radius: F64,
                       eta_pos: F64, eta_neg: F64, max_torque: F64, min_torque: F64,
                       max_power: F64, y: F64, has_rate: bool, prev: F64, step: F64,
                       inp: F64, peak_margin: float, has_power: bool, warm: bool,
                       last_force: F64, last_model: F64, con: F64, bparts: F64, f0: F64,
                       m0: F64, bnd: F64, y_cache: F64
                       ) -> tuple[float, float, float, float, float]:
    """Stage (stage_problem's arguments, in its order), then, on STAGE_OK,
    sqp_kernels.setup_cycle.  Returns (code, then setup_cycle's four values; NaN when the
    code is not STAGE_OK, and then nothing after the staging was written)."""
    code = stage_problem(speed, demand, yaw_moment, has_yaw, load, friction, b, c, e, radius,
                         eta_pos, eta_neg, max_torque, min_torque, max_power, y, has_rate,
                         prev, step, inp)
    if code != STAGE_OK:
        return float(code), np.nan, np.nan, np.nan, np.nan
    f_ref, y_ref, ok0, y_changed = setup_cycle(inp, peak_margin, has_rate, speed, has_power,
                                               demand, warm, last_force, last_model, con,
                                               bparts, f0, m0, bnd, y_cache)
    return float(STAGE_OK), f_ref, y_ref, ok0, y_changed


@kernel("UniTuple(float64, 6)(float64[:, :], float64[:], float64[:, :], float64, float64, "
        "float64, boolean, float64, float64, boolean, float64[:], float64[:], float64[:], "
        "float64[:], float64[:], float64[:], float64[:], boolean, float64[:], float64[:, :], "
        "float64[:, :], float64, float64[:, :], boolean, boolean, float64[:], float64[:, :])")
def prepare_and_start(model: F64, f0: F64, bnd: F64, f_ref: float, y_ref: float,
                      demand: float, has_yaw: bool, yaw_moment: float, yaw_weight: float,
                      structured: bool, px: F64, q: F64, lower: F64, upper: F64, yhat: F64,
                      x0: F64, y0: F64, try_start: bool, f1: F64, m1: F64, con: F64,
                      tol_far: float, bparts: F64, has_power: bool, has_rate: bool,
                      scratch: F64, bnd_next: F64) -> tuple[float, ...]:
    """prepare_qp, then, when it made a start point and ``try_start``, after_qp on that
    point as a finished iterate (x = x0; into f1 / m1 / bnd_next).  Returns (target,
    started, and after_qp's code, gap, loss, power check, or four NaN when it did not run)."""
    target, started = prepare_qp(model, f0, bnd, f_ref, y_ref, demand, has_yaw, yaw_moment,
                                 yaw_weight, structured, px, q, lower, upper, yhat, x0, y0)
    if not (started > 0.0 and try_start):
        return target, started, np.nan, np.nan, np.nan, np.nan
    code, gap, loss, ok = after_qp(x0, True, f0, f1, model, m1, con, bnd, target, f_ref,
                                   tol_far, px, bparts, has_power, has_rate, demand, scratch,
                                   bnd_next)
    return target, started, code, gap, loss, ok
