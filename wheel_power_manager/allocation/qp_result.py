"""The optimal allocator's final checks and result, from its work arrays in one kernel call
(result_kernels.finish_cycle).  result.build_result is the numpy form of the same numbers
(the fallback uses it; the tests compare the two).  :func:`compose` and
:func:`failure_message` are the part after the kernel, shared with the compiled cycle
(native_kernels.py), which runs finish_cycle itself."""

from __future__ import annotations

import numpy as np

from ..core.types import AllocationProblem, AllocationResult, AllocationStatus, new_record
from .result_kernels import FINAL_NOT_FINITE, FINAL_OK, FINAL_SUM, finish_cycle
from .settings import AllocatorSettings

_SATURATED, _OPTIMAL = AllocationStatus.SATURATED, AllocationStatus.OPTIMAL


def finish(problem: AllocationProblem, inp: np.ndarray, force: np.ndarray, slip: np.ndarray,
           bnd: np.ndarray, settings: AllocatorSettings, f_ref: float, *, note: str,
           osqp_iterations: int, solve_time_us: float,
           iterations: int) -> AllocationResult | str:
    """The result for ``force`` / ``slip`` on the staged problem ``inp`` (losses at the true
    speed; the record owns fresh arrays), or why the forces must not be used (non-finite,
    Σ F off the target, outside the bounds)."""
    n = force.shape[0]
    torque = np.empty(n)
    saturated = np.empty(n, dtype=bool)
    force_out = force.copy()
    slip_out = slip.copy()
    (code, err, _, total, yaw, p_in, slip_loss, source, eta_slip, eta_drl, p_x,
     p_mu, max_abs_y) = finish_cycle(inp, problem.speed_mps, problem.required_force_n,
                                     force_out, slip_out, bnd, settings.force_residual_abs_n,
                                     settings.force_residual_rel,
                                     settings.saturation_fraction, torque, saturated)
    if code != FINAL_OK:
        return failure_message(code, err)
    return compose(problem, settings, f_ref, torque, force_out, slip_out, saturated,
                   (total, yaw, p_in, slip_loss, source, eta_slip, eta_drl, p_x, p_mu,
                    max_abs_y), note=note, osqp_iterations=osqp_iterations,
                   solve_time_us=solve_time_us, iterations=iterations)


def failure_message(code: float, err: float) -> str:
    """Why finish_cycle's code (not FINAL_OK) rejects the forces."""
    if code == FINAL_NOT_FINITE:
        return "non-finite force after the solve"
    if code == FINAL_SUM:
        return f"Σ F misses the target by {err:.3g} N"
    return "a wheel force lies outside its limits"


def compose(problem: AllocationProblem, settings: AllocatorSettings, f_ref: float,
            torque: np.ndarray, force_out: np.ndarray, slip_out: np.ndarray,
            saturated: np.ndarray, values: tuple[float, ...], *, note: str,
            osqp_iterations: int, solve_time_us: float, iterations: int) -> AllocationResult:
    """The result from finish_cycle's output arrays and values (total, yaw, p_in, slip loss,
    source power, η_δ, η_M, p_x, p_μ, largest |y|), which passed its checks; the arrays
    become the record's own."""
    total, yaw, p_in, slip_loss, source, eta_slip, eta_drl, p_x, p_mu, max_abs_y = values
    n = force_out.shape[0]
    s = settings
    demand = problem.required_force_n
    unalloc = demand - total
    tol = s.force_residual_abs_n + s.force_residual_rel * abs(demand)
    mobility = abs(unalloc) > max(tol, 1e-4 * f_ref * n)
    mz = problem.yaw_moment_nm
    # A yaw moment the wheels cannot give is a saturation too (the force may still be met).
    # The yaw row is a heavily weighted soft constraint, so it yields a little wherever that
    # is much cheaper: only a miss beyond 1 % of the demand's scale (|M_z| + |F_xΣ| at the
    # largest lever arm) says the wheels cannot give it.
    yaw_miss = 0.0 if mz is None else mz - yaw
    lever = max(max_abs_y, 1.0)  # the staged y (the problem's, checked finite)
    yaw_beyond = abs(yaw_miss) > 0.01 * (abs(yaw_miss + yaw) + abs(demand) * lever) \
        + tol * lever
    msg = result_message(problem, mobility, yaw_beyond, yaw_miss, note, iterations,
                         osqp_iterations)
    return make_record(mobility or yaw_beyond, torque, force_out, slip_out, total, yaw,
                       unalloc, yaw_miss, saturated, slip_loss, source - p_in, eta_slip,
                       eta_drl, solve_time_us, iterations, p_x, p_mu, msg)


def result_message(problem: AllocationProblem, beyond: bool, yaw_beyond: bool,
                   yaw_miss: float, note: str, iterations: int, osqp_iterations: int) -> str:
    """The result's message: the mobility-mode notes (demand, yaw moment beyond
    capacity), the cycle's ``note``, the QP and OSQP iteration counts."""
    msg = (f"mobility mode: demand {problem.required_force_n:.1f} N beyond capacity"
           if beyond else "")
    if yaw_beyond:
        msg = ((msg + "; ") if msg else "") + (
            f"mobility mode: yaw moment {problem.yaw_moment_nm:.1f} N·m beyond capacity by "
            f"{yaw_miss:.1f}")
    return (msg + f"{note}; {iterations} QP(s), {osqp_iterations} OSQP iterations").lstrip("; ")


def make_record(saturated_status: bool, torque: np.ndarray, force: np.ndarray,
                slip: np.ndarray, total: float, yaw: float, unalloc: float, yaw_miss: float,
                saturated: np.ndarray, slip_loss: float, driveline_loss: float,
                eta_slip: float, eta_drl: float, solve_time_us: float, iterations: int,
                p_x: float, p_mu: float, message: str) -> AllocationResult:
    """The AllocationResult of these values (new_record: AllocationResult's own
    ``__init__`` costs 6.5 µs here)."""
    return new_record(AllocationResult, {
        "status": _SATURATED if saturated_status else _OPTIMAL,
        "torque_nm": torque, "force_n": force, "slip": slip, "total_force_n": total,
        "yaw_moment_nm": yaw, "unallocated_force_n": unalloc,
        "unallocated_yaw_moment_nm": yaw_miss, "saturated": saturated,
        "slip_loss_w": slip_loss, "driveline_loss_w": driveline_loss,
        "slip_efficiency": eta_slip, "driveline_efficiency": eta_drl,
        "solve_time_us": solve_time_us, "iterations": iterations, "p_x": p_x, "p_mu": p_mu,
        "message": message})
