"""The fused kernels the SQP cycle of qp.py calls: one before the first QP
(:func:`setup_cycle`), one before each QP (:func:`prepare_qp`) and one after it
(:func:`after_qp`).  Each is a
sequence of the kernels of model_kernels.py, cycle_kernels.py and result_kernels.py, so the
Python around the solver is a handful of calls per cycle."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel
from .cycle_kernels import (
    I_B,
    I_C,
    I_E,
    I_EN,
    I_EP,
    I_LOAD,
    I_MU,
    I_Y,
    bound_parts,
    clip_to_sum,
    gap_estimate,
    power_bounds,
    project_iterate,
    qp_vectors,
    repair_sum,
    scaled_loss,
    within,
)
from .model_kernels import evaluate_model, model_constants
from .qp_start import dual_start
from .result_kernels import cycle_start

F64 = npt.NDArray[np.float64]


@kernel("boolean(float64[:], float64[:])")
def copy_if_changed(src: F64, cache: F64) -> bool:
    """Copy ``src`` into ``cache`` when any value differs (NaN always differs); says
    whether it did."""
    changed = False
    for i in range(src.shape[0]):
        if src[i] != cache[i]:  # NaN differs from everything
            changed = True
            cache[i] = src[i]
    return changed


@kernel("UniTuple(float64, 4)(float64[:, :], float64, boolean, float64, boolean, float64, "
        "boolean, float64[:], float64[:, :], float64[:, :], float64[:, :], float64[:], "
        "float64[:, :], float64[:, :], float64[:])")
def setup_cycle(inp: F64, peak_margin: float, has_rate: bool, speed: float, has_power: bool,
                demand: float, warm: bool, last_force: F64, last_model: F64, con: F64,
                bparts: F64, f0: F64, m0: F64, bnd: F64,
                y_cache: F64) -> tuple[float, float, float, float]:
    """Model constants and bound parts of the staged problem, the start point ``f0`` and its
    model ``m0`` (the tyre inverse warm-started from the last cycle's final point when
    ``warm``), the bounds linearised at ``f0``.  Returns (f_ref, y_ref, 1.0 when ``f0`` is
    inside those bounds else 0.0, 1.0 when the lateral positions differ from ``y_cache``,
    which then takes them, else 0.0)."""
    model_constants(inp[I_LOAD], inp[I_MU], inp[I_B], inp[I_C], inp[I_E], inp[I_EP],
                    inp[I_EN], con)
    bound_parts(inp, peak_margin, has_rate, speed, bparts)
    f_ref, y_ref = cycle_start(inp, bparts, demand, warm, last_force, f0)
    evaluate_model(f0, con, warm, last_force, last_model, m0)
    power_bounds(bparts, has_power, has_rate, True, f0, m0, bnd)
    y_changed = copy_if_changed(inp[I_Y], y_cache)
    return f_ref, y_ref, 1.0 if within(f0, bnd) else 0.0, 1.0 if y_changed else 0.0


#: projections onto the re-linearised power limit per QP (each squares the violation)
_POWER_PROJECTIONS = 3


@kernel("UniTuple(float64, 3)(float64[:], float64[:], float64[:, :], float64[:, :], "
        "float64[:, :], float64[:, :], float64[:], float64, float64[:, :], boolean, boolean, "
        "float64, float64[:], float64[:, :])")
def relinearise(f0: F64, f1: F64, m0: F64, m1: F64, con: F64, bnd: F64, px: F64,
                f_ref: float, bparts: F64, has_power: bool, has_rate: bool, demand: float,
                scratch: F64, bnd_next: F64) -> tuple[float, float, float]:
    """After a QP built at ``f0`` gave ``f1``: the model ``m1`` at ``f1`` (tyre inverse
    warm-started from ``m0``), the bounds re-linearised at ``f1`` into ``bnd_next``, the
    estimated loss gap of ``f1`` and its scaled loss.  Returns (gap, loss, 1.0 when ``f1``
    is inside ``bnd_next`` else 0.0).

    A wheel the QP put on its tangent-linearised power limit lies slightly outside the
    limit linearised at its new force (the power is convex in the force).  Instead of a
    whole QP for that, the forces are clipped onto ``bnd_next``, Σ F is repaired with the
    QP's Newton weights (what the next QP would do while the active set stays) and the
    model and bounds are re-evaluated there; the violation squares each time.  The gap
    estimate, the power check and the final checks judge the point as before."""
    n = f1.shape[0]
    evaluate_model(f1, con, True, f0, m0, m1)
    power_bounds(bparts, has_power, has_rate, True, f1, m1, bnd_next)
    ok = within(f1, bnd_next)
    projected = False
    for _ in range(_POWER_PROJECTIONS):
        if ok or not has_power:
            break
        projected = True
        for i in range(n):
            lo = bnd_next[0, i]
            hi = bnd_next[1, i]
            g = lo if lo > f1[i] else f1[i]
            g = hi if hi < g else g
            f1[i] = g
            scratch[i] = 1.0 / (px[i] if g >= 0.0 else px[n + i])
        repair_sum(f1, bnd_next, clip_to_sum(demand, bnd_next), scratch)
        evaluate_model(f1, con, True, f0, m0, m1)
        power_bounds(bparts, has_power, has_rate, True, f1, m1, bnd_next)
        ok = within(f1, bnd_next)
    gap = gap_estimate(m0, m1, f0, f1, bnd_next if projected else bnd, f_ref, px)
    loss = scaled_loss(m1, f_ref)
    return gap, loss, 1.0 if ok else 0.0


@kernel("UniTuple(float64, 2)(float64[:, :], float64[:], float64[:, :], float64, float64, "
        "float64, boolean, float64, float64, boolean, float64[:], float64[:], float64[:], "
        "float64[:], float64[:], float64[:], float64[:])")
def prepare_qp(model: F64, f0: F64, bnd: F64, f_ref: float, y_ref: float, demand: float,
               has_yaw: bool, yaw_moment: float, yaw_weight: float, structured: bool,
               px: F64, q: F64, lower: F64, upper: F64, yhat: F64, x0: F64,
               y0: F64) -> tuple[float, float]:
    """cycle_kernels.qp_vectors, then (when ``structured``) qp_start.dual_start with the
    yaw row's coefficients ``yhat``.  Returns (target, 1.0 when (x0, y0) hold a start point
    else 0.0)."""
    target = qp_vectors(model, f0, bnd, f_ref, y_ref, demand, has_yaw, yaw_moment, yaw_weight,
                        px, q, lower, upper)
    started = structured and dual_start(px, q, lower, upper, yhat, x0, y0)
    return target, 1.0 if started else 0.0


@kernel("UniTuple(float64, 4)(float64[:], boolean, float64[:], float64[:], float64[:, :], "
        "float64[:, :], float64[:, :], float64[:, :], float64, float64, float64, float64[:], "
        "float64[:, :], boolean, boolean, float64, float64[:], float64[:, :])")
def after_qp(x: F64, finished: bool, f0: F64, f1: F64, m0: F64, m1: F64, con: F64, bnd: F64,
             target: float, f_ref: float, tol_far: float, px: F64, bparts: F64,
             has_power: bool, has_rate: bool, demand: float, scratch: F64,
             bnd_next: F64) -> tuple[float, float, float, float]:
    """cycle_kernels.project_iterate into ``f1``, then, when OSQP ``finished`` and the
    iterate was inside its box, :func:`relinearise`.  Returns (the projection's code: −2
    not finite, −1 fine, else the wheel far outside its box; gap; loss; power check), the
    last three NaN when not relinearised."""
    far = project_iterate(x, bnd, target, f_ref, tol_far, px, f1, scratch)
    if far != -1 or not finished:
        return float(far), np.nan, np.nan, np.nan
    gap, loss, ok = relinearise(f0, f1, m0, m1, con, bnd, px, f_ref, bparts, has_power,
                                has_rate, demand, scratch, bnd_next)
    return -1.0, gap, loss, ok
