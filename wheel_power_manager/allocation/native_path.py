"""The optimal allocator's cycle through the compiled kernel (native_kernels.native_cycle)
that calls OSQP's C API itself: the call, then what the kernel leaves to Python (the note,
a fallback's message, the rare power-limit hold) done exactly as qp.py's ``_solve`` does.

The kernel returns an outcome: a staging code (nothing but the staging block written: the
caller takes the step-by-step path), a fallback (the OSQP status, a non-finite iterate),
the hold (the final point is above a power limit: qp.py's _conclude takes it from the
buffers the kernel leaves) or done (finish_cycle's values, checked here as qp_result.finish
checks them).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..core.types import AllocationProblem, AllocationResult, AllocationStatus
from .cycle_kernels import STAGE_OK
from .native_kernels import (
    OUT_BAD_STATUS,
    OUT_DONE,
    OUT_HOLD,
    OUT_NOT_FINITE,
    OUT_USUAL,
    TAIL_KEPT,
    TAIL_NOT_CONVERGED,
    native_cycle,
)
from .qp_result import compose, failure_message, make_record, result_message
from .result import fallback_result
from .result_kernels import FINAL_OK

_EMPTY = np.zeros(0)
_OPTIMAL = AllocationStatus.OPTIMAL
_new_object = object.__new__
_set_attribute = object.__setattr__
#: stands in for the problem where result_message does not read it
_NO_PROBLEM: AllocationProblem = _new_object(AllocationProblem)

if TYPE_CHECKING:
    from .qp import OptimalAllocator


def far_text(i: int, raw: float, lo: float, hi: float) -> str:
    """The note for a QP iterate far outside wheel ``i``'s box [lo, hi] (its force raw)."""
    return f"QP result outside the bounds at wheel {i}: {raw:.1f} N not in [{lo:.1f}, {hi:.1f}]"


def run_native(alloc: OptimalAllocator, problem: AllocationProblem) -> AllocationResult | None:
    """One cycle of ``alloc`` on ``problem`` through the compiled kernel, or None when the
    problem does not stage cleanly (then only the staging block was written, as by
    ``_stage_and_set_up``)."""
    p = problem
    n = alloc._n
    w = p.wheel_speed_radps  # only its length is checked (staging.stage)
    if w is not None and getattr(w, "shape", None) != (n,):
        return None
    native = alloc._native
    assert native is not None
    if not native.is_open:  # its memory is freed: the compiled call would read it
        raise RuntimeError("OSQP solver used after close()")
    prev, step = p.previous_torque_nm, p.max_torque_step_nm  # staging.rate_inputs, inline
    if prev is None or step is None:
        has_rate, prev, step = False, _EMPTY, _EMPTY
    else:
        has_rate = True
    mz = p.yaw_moment_nm
    torque = np.empty(n)
    saturated = np.empty(n, dtype=bool)
    force_out = np.empty(n)
    slip_out = np.empty(n)
    try:
        # The scalars as they are: the dispatch converts numbers to float64 exactly as
        # float() does, and refuses anything else (the step-by-step path then decides).
        t = native_cycle(
            p.speed_mps, p.required_force_n, 0.0 if mz is None else mz, mz is not None,
            p.normal_load_n, p.friction, p.tire_b, p.tire_c, p.tire_e,
            p.rolling_radius_m, p.efficiency_positive, p.efficiency_negative,
            p.max_torque_nm, p.min_torque_nm, p.max_power_w, p.y_m, has_rate, prev, step,
            alloc._inp, alloc._warm, alloc._work, alloc._vec, native.pointers, torque,
            saturated, force_out, slip_out)
    except (TypeError, ValueError):  # the dispatch refused the types: nothing ran
        return None
    if (t[0] == OUT_USUAL and type(p.required_force_n) is float
            and (mz is None or type(mz) is float)):
        # The usual cycle: no note, no mobility mode, and the kernel's numbers are those
        # compose computes on Python floats.  The record built here as make_record does
        # (a call with 18 arguments costs more than the dictionary).
        alloc._warm = True
        iterations, osqp_iters = int(t[1]), int(t[2])
        key = (iterations, osqp_iters)
        msg = _COUNTS.get(key)
        if msg is None:
            msg = _COUNTS[key] = result_message(problem, False, False, 0.0, "", iterations,
                                                osqp_iters)
        obj = _new_object(AllocationResult)
        _set_attribute(obj, "__dict__", {
            "status": _OPTIMAL, "torque_nm": torque, "force_n": force_out, "slip": slip_out,
            "total_force_n": t[4], "yaw_moment_nm": t[5], "unallocated_force_n": t[6],
            "unallocated_yaw_moment_nm": t[7], "saturated": saturated, "slip_loss_w": t[8],
            "driveline_loss_w": t[9], "slip_efficiency": t[10], "driveline_efficiency": t[11],
            "solve_time_us": 1e6 * t[3], "iterations": iterations, "p_x": t[12],
            "p_mu": t[13], "message": msg})
        return obj
    if t[0] < OUT_DONE:
        assert t[0] != STAGE_OK
        return None
    alloc._warm = False
    return _rare(alloc, problem, alloc._info.tolist(), (torque, saturated, force_out, slip_out))


def usual_message(iterations: int, osqp_iterations: int) -> str:
    """The message of a usual cycle's result (no note, no mobility mode), as run_native
    makes it (result_message reads nothing of the problem then)."""
    key = (iterations, osqp_iterations)
    msg = _COUNTS.get(key)
    if msg is None:
        msg = _COUNTS[key] = result_message(_NO_PROBLEM, False, False, 0.0, "", iterations,
                                            osqp_iterations)
    return msg


def finish_rare(alloc: OptimalAllocator, problem: AllocationProblem,
                outputs: tuple[np.ndarray, ...]) -> AllocationResult:
    """What run_native does after a native_cycle call on ``problem`` whose outcome is
    neither a staging code nor OUT_USUAL (the call made elsewhere: optimal_step.py), from
    the buffers it left and its output arrays ``outputs`` (torque, saturated, force, slip)."""
    alloc._warm = False
    return _rare(alloc, problem, alloc._info.tolist(), outputs)


def _rare(alloc: OptimalAllocator, problem: AllocationProblem, t: list[float],
          outputs: tuple[np.ndarray, ...]) -> AllocationResult:
    """What qp.py's ``_solve`` does after the loop on a cycle with a note, a fallback, the
    hold or a mobility mode (or problem scalars that are not floats), from the kernel's
    ``info`` block ``t`` (native_kernels.R_*) and output arrays."""
    code = t[0]
    native = alloc._native
    assert native is not None
    if not native.is_open:  # its memory is freed: the compiled call would read it
        raise RuntimeError("OSQP solver used after close()")
    s = alloc._s
    iterations = int(t[1])
    solve_us = 1e6 * t[3]
    if code == OUT_BAD_STATUS:
        return fallback_result(problem, s, f"OSQP status '{native.status_name(int(t[4]))}'",
                               solve_time_us=solve_us, iterations=iterations)
    if code == OUT_NOT_FINITE:
        return fallback_result(problem, s, "OSQP iterate not finite",
                               solve_time_us=solve_us, iterations=iterations)
    note = ""
    n_events = int(t[5])
    if n_events:  # qp.py keeps the last pass's note only
        it, kind, status, wheel, raw, lo, hi = alloc._events[n_events - 1]
        why = (native.status_name(int(status)) if kind == 0.0
               else far_text(int(wheel), float(raw), float(lo), float(hi)))
        note = f"; QP {int(it)} unfinished ({why}), resumed"
    if t[6] == TAIL_KEPT:
        note += "; kept the last finished point"
    elif t[6] == TAIL_NOT_CONVERGED:
        note += f"; not converged in {s.max_relinearisations} re-linearisations"
    osqp_iters = int(t[2])
    f_ref = t[8]
    if code == OUT_HOLD:
        k = int(t[7])
        try:
            result = alloc._conclude(problem, alloc._f[k], alloc._m[k], alloc._bnd[k], f_ref,
                                     False, note, osqp_iters, t[3], iterations)
        except (FloatingPointError, ValueError, ArithmeticError) as exc:
            result = fallback_result(problem, s, f"numerical error: {exc}")
        return result
    assert code == OUT_DONE
    if t[9] != FINAL_OK:
        return fallback_result(problem, s, failure_message(t[9], t[10]),
                               solve_time_us=solve_us, iterations=iterations)
    alloc._warm = True
    torque, saturated, force_out, slip_out = outputs
    mz = problem.yaw_moment_nm
    if type(problem.required_force_n) is not float or (mz is not None and type(mz) is not float):
        # compose's arithmetic on the problem's own scalars (an int or a numpy scalar
        # gives its own result type): the kernel's numbers are those of Python floats
        return compose(problem, s, f_ref, torque, force_out, slip_out, saturated, tuple(t[12:22]),
                       note=note, osqp_iterations=osqp_iters, solve_time_us=solve_us,
                       iterations=iterations)
    beyond, yaw_beyond = t[24] > 0.0, t[25] > 0.0
    msg = result_message(problem, beyond, yaw_beyond, t[23], note, iterations, osqp_iters)
    return make_record(beyond or yaw_beyond, torque, force_out, slip_out, t[12], t[13],
                       t[22], t[23], saturated, t[15], t[16] - t[14], t[17], t[18],
                       solve_us, iterations, t[19], t[20], msg)


#: result_message for (QPs, OSQP iterations) without notes (bounded by the settings'
#: max_relinearisations × osqp_max_iter)
_COUNTS: dict[tuple[int, int], str] = {}
