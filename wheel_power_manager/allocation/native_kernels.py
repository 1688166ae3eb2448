"""The optimal allocator's whole ordinary cycle in one kernel call, OSQP included: staging,
setup, the yaw row, the SQP passes (each QP's update, warm start and solve by OSQP's C API,
osqp_native.py) and the final checks and result quantities.

qp.py's ``_solve`` is the reference: the loop below is that loop, statement for statement,
on the same kernels (sqp_kernels, fused_kernels, result_kernels).  What the loop does in
Python besides numbers (the notes, a fallback, the power-limit hold) is left to Python:
the kernel records the notes' facts in ``events`` and returns an outcome code, and
native_path.py builds the strings or runs the rare branch from the buffers it leaves.

OSQP is called through addresses passed in an int64 array (osqp_native.NativeOsqp
.pointers) and the small intrinsics here (``inttoptr`` and a call), not through ctypes
objects: numba refuses to cache a function that uses a ctypes function as a global, and
the addresses change from run to run anyway.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel
from .cycle_kernels import (
    I_Y,
    N_BPART,
    SPEED_EPS_MPS,
    STAGE_OK,
    stage_problem,
)
from .fused_kernels import prepare_and_start
from .model_kernels import M_SLIP, N_CONST, N_MODEL
from .osqp_calls import osqp_set_a, osqp_solve_qp
from .result_kernels import FINAL_OK, finish_cycle
from .sqp_kernels import after_qp, relinearise, setup_cycle

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B8 = npt.NDArray[np.bool_]

# ``work`` rows (n columns each), in this order
W_CON = 0
W_BPARTS = W_CON + N_CONST
W_F = W_BPARTS + N_BPART  # two force buffers
W_M = W_F + 2  # two model blocks
W_BND = W_M + 2 * N_MODEL  # two bound pairs
W_LAST_F = W_BND + 4
W_LAST_M = W_LAST_F + 1
W_SCRATCH = W_LAST_M + N_MODEL
W_Y_CACHE = W_SCRATCH + 1
W_YHAT = W_Y_CACHE + 1
N_WORK = W_YHAT + 1

# ``cfg`` entries: the settings the cycle reads
(C_PEAK_MARGIN, C_YAW_WEIGHT, C_STRUCTURED, C_GAP_TOL, C_MAX_RELIN, C_BOUND_TOL, C_ITER_TOL,
 C_ABS_TOL, C_REL_TOL, C_SAT_FRACTION) = range(10)
N_CFG = 10

#: outcome codes (after the STAGE_* codes, which mean nothing ran past the staging)
OUT_DONE, OUT_HOLD, OUT_BAD_STATUS, OUT_NOT_FINITE, OUT_USUAL = 10, 11, 12, 13, 14
#: the tail of the note: nothing, "kept the last finished point", "not converged"
TAIL_NONE, TAIL_KEPT, TAIL_NOT_CONVERGED = 0, 1, 2
#: ``events`` columns: pass, kind (0 OSQP status, 1 far outside), status, wheel, raw force,
#: lower and upper bound
N_EVENT = 7
#: the ``info`` block's entries (see native_cycle)
(R_OUTCOME, R_ITERATIONS, R_OSQP_ITERS, R_SOLVE_S, R_STATUS, R_EVENTS, R_TAIL, R_PARITY,
 R_F_REF, R_FINAL) = range(10)  # then finish_cycle's other 12 values and mobility's 4
R_MOBILITY = R_FINAL + 13
N_INFO = R_MOBILITY + 4
#: the returned tuple's length (see native_cycle)
N_OUT = 14


def vec_layout(n_vars: int, n_rows: int, a_nnz: int, n_events: int) -> tuple[int, ...]:
    """Offsets in ``vec`` of px, q, lower, upper, x0, y0, a_data, x, cfg, the events
    (``n_events`` rows of N_EVENT, row-major), the info block and its end: one argument for
    all of them (each argument of a kernel call costs ~0.1 µs)."""
    o = [0]
    for size in (n_vars, n_vars, n_rows, n_rows, n_vars, n_rows, a_nnz, n_vars, N_CFG,
                 n_events * N_EVENT, N_INFO):
        o.append(o[-1] + size)
    return tuple(o)


def _events_rows(cfg: F64) -> int:
    """The events block's rows: one per pass, at least one (qp.py's allocation)."""
    return max(int(cfg[C_MAX_RELIN]), 1)


events_rows = kernel("int64(float64[:])")(_events_rows)


def _converged(gap: float, loss: float, gap_tol: float) -> bool:
    """qp.py's test ``gap <= gap_tol * max(loss, 1e-12) + 1e-15`` (Python's max keeps a
    NaN first argument)."""
    scale = 1e-12 if loss < 1e-12 else loss
    return gap <= gap_tol * scale + 1e-15


_converged_k = kernel("boolean(float64, float64, float64)")(_converged)


def _pymax(a: float, b: float) -> float:
    """Python's ``max(a, b)`` on floats: ``a`` unless ``b > a``."""
    return b if b > a else a


_pymax_k = kernel("float64(float64, float64)")(_pymax)


@kernel("UniTuple(float64, 4)(float64, boolean, float64, float64, float64, float64, float64, "
        "float64, float64, int64)")
def mobility(demand: float, has_yaw: bool, yaw_moment: float, total: float, yaw: float,
             max_abs_y: float, f_ref: float, abs_tol: float, rel_tol: float,
             n: int) -> tuple[float, float, float, float]:
    """qp_result.compose's numbers, in its order and with its operations: (unallocated
    force, unallocated yaw moment, 1.0 when the demand is beyond capacity, 1.0 when the
    yaw moment is; else 0.0)."""
    unalloc = demand - total
    tol = abs_tol + rel_tol * abs(demand)
    beyond = abs(unalloc) > _pymax_k(tol, 1e-4 * f_ref * n)
    yaw_miss = yaw_moment - yaw if has_yaw else 0.0
    lever = _pymax_k(max_abs_y, 1.0)
    yaw_beyond = abs(yaw_miss) > 0.01 * (abs(yaw_miss + yaw) + abs(demand) * lever) \
        + tol * lever
    return unalloc, yaw_miss, 1.0 if beyond else 0.0, 1.0 if yaw_beyond else 0.0

_STAGE_ARGS = ("float64, float64, float64, boolean, float64[:], float64[:], float64[:], "
               "float64[:], float64[:], float64[:], float64[:], float64[:], float64[:], "
               "float64[:], float64[:], float64[:], boolean, float64[:], float64[:], "
               "float64[:, :]")


@kernel(f"UniTuple(float64, {N_OUT})({_STAGE_ARGS}, boolean, float64[:, :], float64[:], "
        "int64[:], float64[:], boolean[:], float64[:], float64[:])")
def native_cycle(speed: float, demand: float, yaw_moment: float, has_yaw: bool, load: F64,
                 friction: F64, b: F64, c: F64, e: F64, radius: F64, eta_pos: F64,
                 eta_neg: F64, max_torque: F64, min_torque: F64, max_power: F64, y: F64,
                 has_rate: bool, prev: F64, step: F64, inp: F64, warm: bool, work: F64,
                 vec: F64, ptrs: I64, torque: F64, saturated: B8, force_out: F64,
                 slip_out: F64) -> tuple[float, ...]:
    """One cycle (stage_problem's arguments first, in its order; ``vec`` laid out by
    :func:`vec_layout`).  A STAGE_* outcome other than STAGE_OK: only ``inp`` was written
    (the rest of the tuple NaN).  Else the ``info`` block in ``vec`` holds (R_*): the
    outcome, iterations, OSQP iterations, OSQP time s, last status, events recorded, note
    tail, buffer parity of the final point, f_ref, then, for OUT_DONE, finish_cycle's 13
    values and :func:`mobility`'s four; and the tuple is (OUT_USUAL when done with nothing
    to add, else the outcome; iterations, OSQP iterations, OSQP time s, then the result's
    Σ F, Σ y F, unallocated force and yaw moment, slip loss, driveline loss, η_δ, η_M,
    p_x, p_μ).  Finish code FINAL_OK: the outputs hold the result and the last point was
    stored (native_path sets the warm flag)."""
    nan = np.nan
    code0 = stage_problem(speed, demand, yaw_moment, has_yaw, load, friction, b, c, e, radius,
                          eta_pos, eta_neg, max_torque, min_torque, max_power, y, has_rate,
                          prev, step, inp)
    if code0 != STAGE_OK:
        return (float(code0), nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    n = inp.shape[1]
    nv = 2 * n + 2
    nr = 3 * n + 4
    nnz = 8 * n + 4
    con = work[W_CON:W_CON + N_CONST]
    bparts = work[W_BPARTS:W_BPARTS + N_BPART]
    f0 = work[W_F]
    f_other = work[W_F + 1]
    m0 = work[W_M:W_M + N_MODEL]
    m_other = work[W_M + N_MODEL:W_M + 2 * N_MODEL]
    bnd = work[W_BND:W_BND + 2]
    bnd_other = work[W_BND + 2:W_BND + 4]
    last_f = work[W_LAST_F]
    last_m = work[W_LAST_M:W_LAST_M + N_MODEL]
    scratch = work[W_SCRATCH]
    yhat = work[W_YHAT]
    px = vec[0:nv]
    q = vec[nv:2 * nv]
    lower = vec[2 * nv:2 * nv + nr]
    upper = vec[2 * nv + nr:2 * nv + 2 * nr]
    x0 = vec[2 * nv + 2 * nr:3 * nv + 2 * nr]
    y0 = vec[3 * nv + 2 * nr:3 * nv + 3 * nr]
    a_data = vec[3 * nv + 3 * nr:3 * nv + 3 * nr + nnz]
    xbuf = vec[3 * nv + 3 * nr + nnz:4 * nv + 3 * nr + nnz]
    cfg = vec[4 * nv + 3 * nr + nnz:4 * nv + 3 * nr + nnz + N_CFG]
    o_events = 4 * nv + 3 * nr + nnz + N_CFG
    o_info = o_events + N_EVENT * events_rows(cfg)
    out = vec[o_info:o_info + N_INFO]
    out[:] = nan
    has_power = speed > SPEED_EPS_MPS
    f_ref, y_ref, ok0, y_changed = setup_cycle(
        inp, cfg[C_PEAK_MARGIN], has_rate, speed, has_power, demand, warm, last_f, last_m,
        con, bparts, f0, m0, bnd, work[W_Y_CACHE])
    if y_changed > 0.0:  # qp.py's _update_yaw_row
        for i in range(n):
            yv = inp[I_Y, i]
            yhat[i] = yv / y_ref
            a_data[4 * i + 1] = yhat[i]
            a_data[4 * n + 4 * i + 1] = -yv / y_ref
        osqp_set_a(ptrs, a_data)
    power_ok = ok0 > 0.0
    tol_far = cfg[C_BOUND_TOL] + cfg[C_ITER_TOL] * f_ref
    gap_tol = cfg[C_GAP_TOL]
    max_relin = int(cfg[C_MAX_RELIN])
    structured = cfg[C_STRUCTURED] > 0.0
    solve_s = 0.0
    iterations = 0
    osqp_iters = 0
    n_events = 0
    parity = 0
    status = 0
    have_good = False
    trust_start = True
    tail = TAIL_NOT_CONVERGED
    gap = nan
    loss1 = nan
    ok1 = nan
    for it in range(1, max_relin + 1):
        iterations = it
        try_start = trust_start and it < max_relin
        target, started, code, gap, loss1, ok1 = prepare_and_start(
            m0, f0, bnd, f_ref, y_ref, demand, has_yaw, yaw_moment, cfg[C_YAW_WEIGHT],
            structured, px, q, lower, upper, yhat, x0, y0, try_start, f_other, m_other, con,
            tol_far, bparts, has_power, has_rate, scratch, bnd_other)
        use_osqp = True
        if started > 0.0 and try_start:
            use_osqp = code != -1.0 or (ok1 > 0.0 and _converged_k(gap, loss1, gap_tol))
        if use_osqp:
            st, it_osqp, t_s = osqp_solve_qp(ptrs, q, lower, upper, px, started > 0.0, x0,
                                             y0, xbuf)
            status = int(st)
            n_iter = int(it_osqp)
            solve_s += t_s
            osqp_iters += n_iter
            trust_start = trust_start and n_iter <= 1
            if not (status == 1 or status == 2 or status == 7 or status == 8):
                out[R_OUTCOME] = float(OUT_BAD_STATUS)
                break
            finished = not (status == 7 or status == 8)
            code, gap, loss1, ok1 = after_qp(xbuf, finished, f0, f_other, m0, m_other, con,
                                             bnd, target, f_ref, tol_far, px, bparts,
                                             has_power, has_rate, demand, scratch, bnd_other)
            if code == -2.0:
                out[R_OUTCOME] = float(OUT_NOT_FINITE)
                break
            if not finished or code >= 0.0:
                ev = vec[o_events + N_EVENT * n_events:o_events + N_EVENT * (n_events + 1)]
                ev[0] = it
                ev[1] = 0.0 if code < 0.0 else 1.0
                ev[2] = status
                if code >= 0.0:
                    w = int(code)
                    ev[3] = w
                    ev[4] = (xbuf[w] - xbuf[n + w]) * f_ref
                    ev[5] = bnd[0, w]
                    ev[6] = bnd[1, w]
                n_events += 1
                if it < max_relin:
                    continue
                if have_good:
                    tail = TAIL_KEPT  # the last finished point: f0, m0, bnd as they are
                    break
                gap, loss1, ok1 = relinearise(f0, f_other, m0, m_other, con, bnd, px, f_ref,
                                              bparts, has_power, has_rate, demand, scratch,
                                              bnd_other)
        power_ok = ok1 > 0.0
        f0, f_other = f_other, f0
        m0, m_other = m_other, m0
        bnd, bnd_other = bnd_other, bnd
        parity ^= 1
        have_good = True
        if use_osqp and power_ok and _converged_k(gap, loss1, gap_tol):
            tail = TAIL_NONE
            break
    if out[R_OUTCOME] != out[R_OUTCOME]:  # no fallback: the final point is f0 / m0 with bounds bnd
        if not power_ok:
            out[R_OUTCOME] = float(OUT_HOLD)
        else:
            out[R_OUTCOME] = float(OUT_DONE)
            for i in range(n):
                force_out[i] = f0[i]
                slip_out[i] = m0[M_SLIP, i]
            fin = finish_cycle(inp, speed, demand, force_out, slip_out, bnd,
                               cfg[C_ABS_TOL], cfg[C_REL_TOL], cfg[C_SAT_FRACTION], torque,
                               saturated)
            for k in range(13):
                out[R_FINAL + k] = fin[k]
            mob = mobility(demand, has_yaw, yaw_moment, fin[3], fin[4], fin[12], f_ref,
                           cfg[C_ABS_TOL], cfg[C_REL_TOL], n)
            for k in range(4):
                out[R_MOBILITY + k] = mob[k]
            if fin[0] == FINAL_OK:
                last_f[:] = f0
                last_m[:, :] = m0
    out[R_ITERATIONS] = iterations
    out[R_OSQP_ITERS] = osqp_iters
    out[R_SOLVE_S] = solve_s
    out[R_STATUS] = status
    out[R_EVENTS] = n_events
    out[R_TAIL] = tail
    out[R_PARITY] = parity
    out[R_F_REF] = f_ref
    # The usual outcome (finished and checked, no note, no mobility mode) and the result's
    # numbers in the tuple; everything in ``info`` (read there on the rare paths).
    usual = (out[R_OUTCOME] == OUT_DONE and out[R_FINAL] == FINAL_OK and n_events == 0
             and tail == TAIL_NONE and out[R_MOBILITY + 2] == 0.0
             and out[R_MOBILITY + 3] == 0.0)
    f = R_FINAL
    return (float(OUT_USUAL) if usual else out[R_OUTCOME], out[R_ITERATIONS],
            out[R_OSQP_ITERS], out[R_SOLVE_S], out[f + 3], out[f + 4], out[R_MOBILITY],
            out[R_MOBILITY + 1], out[f + 6], out[f + 7] - out[f + 5], out[f + 8], out[f + 9],
            out[f + 10], out[f + 11])
