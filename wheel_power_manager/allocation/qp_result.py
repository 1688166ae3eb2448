"""The optimal allocator's final checks and result, from its work arrays in one kernel call
(result_kernels.finish_cycle).  result.build_result is the numpy form of the same numbers
(the fallback uses it; the tests compare the two)."""

from __future__ import annotations

import numpy as np

from ..core.types import AllocationProblem, AllocationResult, AllocationStatus, new_record
from .result_kernels import FINAL_NOT_FINITE, FINAL_OK, FINAL_SUM, finish_cycle
from .settings import AllocatorSettings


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
    s = settings
    demand = problem.required_force_n
    (code, err, _, total, yaw, p_in, slip_loss, source, eta_slip, eta_drl, p_x,
     p_mu, max_abs_y) = finish_cycle(inp, problem.speed_mps, demand, force_out, slip_out,
                                     bnd, s.force_residual_abs_n, s.force_residual_rel,
                                     s.saturation_fraction, torque, saturated)
    if code != FINAL_OK:
        if code == FINAL_NOT_FINITE:
            return "non-finite force after the solve"
        if code == FINAL_SUM:
            return f"Σ F misses the target by {err:.3g} N"
        return "a wheel force lies outside its limits"
    unalloc = demand - total
    tol = s.force_residual_abs_n + s.force_residual_rel * abs(demand)
    mobility = abs(unalloc) > max(tol, 1e-4 * f_ref * n)
    msg = f"mobility mode: demand {demand:.1f} N beyond capacity" if mobility else ""
    mz = problem.yaw_moment_nm
    # A yaw moment the wheels cannot give is a saturation too (the force may still be met).
    # The yaw row is a heavily weighted soft constraint, so it yields a little wherever that
    # is much cheaper: only a miss beyond 1 % of the demand's scale (|M_z| + |F_xΣ| at the
    # largest lever arm) says the wheels cannot give it.
    yaw_miss = 0.0 if mz is None else mz - yaw
    lever = max(max_abs_y, 1.0)  # the staged y (the problem's, checked finite)
    if abs(yaw_miss) > 0.01 * (abs(yaw_miss + yaw) + abs(demand) * lever) + tol * lever:
        msg = ((msg + "; ") if msg else "") + (
            f"mobility mode: yaw moment {mz:.1f} N·m beyond capacity by {yaw_miss:.1f}")
        mobility = True
    msg = (msg + f"{note}; {iterations} QP(s), {osqp_iterations} OSQP iterations").lstrip("; ")
    # new_record: AllocationResult's own __init__ costs 6.5 µs here.
    return new_record(AllocationResult, {
        "status": AllocationStatus.SATURATED if mobility else AllocationStatus.OPTIMAL,
        "torque_nm": torque, "force_n": force_out, "slip": slip_out, "total_force_n": total,
        "yaw_moment_nm": yaw, "unallocated_force_n": unalloc,
        "unallocated_yaw_moment_nm": yaw_miss, "saturated": saturated,
        "slip_loss_w": slip_loss, "driveline_loss_w": source - p_in,
        "slip_efficiency": eta_slip, "driveline_efficiency": eta_drl,
        "solve_time_us": solve_time_us, "iterations": iterations, "p_x": p_x, "p_mu": p_mu,
        "message": msg})
