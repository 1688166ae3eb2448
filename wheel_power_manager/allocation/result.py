"""Turning per-wheel forces into an :class:`AllocationResult` (losses, efficiencies, mobility
indices, saturation flags) with numpy and core/efficiency.py, and the safe fallback split
used whenever anything is wrong.  The fallback uses this form; the baselines and the optimal
allocator compute the same numbers in kernels (result_kernels.py)."""

from __future__ import annotations

import numpy as np

from ..core import efficiency, tire
from ..core.types import AllocationProblem, AllocationResult, AllocationStatus
from ..core.vehicle import BoolArray, FloatArray
from .cycle_kernels import C_MIN_AT_E1
from .problem import (
    ForceBounds,
    find_bad_numbers,
    force_bounds,
    power_safe_forces,
)
from .settings import AllocatorSettings
from .wheel_loss import wheel_loss_w


def saturation_flags(force_n: FloatArray, bounds: ForceBounds, fraction: float) -> BoolArray:
    """True where a wheel sits on its upper bound (> 0) or on a non-zero lower bound."""
    span = np.maximum(bounds.upper_n - bounds.lower_n, 1.0)
    tol = fraction * span + 1e-6
    at_hi = (bounds.upper_n > tol) & (force_n >= bounds.upper_n - tol)
    at_lo = (np.abs(bounds.lower_n) > tol) & (force_n <= bounds.lower_n + tol)
    return np.asarray(at_hi | at_lo)


def build_result(problem: AllocationProblem, force_n: FloatArray, slip: FloatArray,
                 status: AllocationStatus, bounds: ForceBounds, settings: AllocatorSettings,
                 *, message: str = "", solve_time_us: float = 0.0,
                 iterations: int = 0) -> AllocationResult:
    """Everything the caller wants to know about ``force_n`` on a problem without bad
    numbers (losses at the true speed, not the floored one used by the cost)."""
    force_n = np.asarray(force_n, dtype=float)
    v = problem.speed_mps
    r = problem.rolling_radius_m
    torque = np.minimum(np.maximum(force_n * r, problem.min_torque_nm), problem.max_torque_nm)
    total = float(force_n.sum())
    yaw = float(np.dot(problem.y_m, force_n))
    flows = efficiency.power_flows(force_n, slip, v, problem.efficiency_positive,
                                   problem.efficiency_negative)
    # p_x counts what the wheels can put down this instant: friction, torque and power (the
    # power cap at the current slip, P (1 − s) / V).
    torque_cap = problem.max_torque_nm
    if v > 1e-6:
        torque_cap = np.minimum(torque_cap, problem.max_power_w * (1.0 - slip) / v * r)
    mob = efficiency.mobility_indices(problem.required_force_n, problem.normal_load_n,
                                      problem.friction, torque_cap, r)
    mz = problem.yaw_moment_nm
    return AllocationResult(
        status=status,
        torque_nm=np.asarray(torque, dtype=float),
        force_n=np.asarray(force_n, dtype=float),
        slip=np.asarray(slip, dtype=float),
        total_force_n=total,
        yaw_moment_nm=yaw,
        unallocated_force_n=problem.required_force_n - total,
        unallocated_yaw_moment_nm=0.0 if mz is None else mz - yaw,
        saturated=saturation_flags(force_n, bounds, settings.saturation_fraction),
        slip_loss_w=flows.slip_loss_w,
        driveline_loss_w=flows.source_w - flows.input_w,
        slip_efficiency=flows.slip_efficiency,
        driveline_efficiency=flows.driveline_efficiency,
        solve_time_us=solve_time_us,
        iterations=iterations,
        p_x=mob.p_x,
        p_mu=mob.p_mu,
        message=message,
    )


def total_loss_w(problem: AllocationProblem, force_n: FloatArray, slip: FloatArray) -> float:
    """Σ per-wheel loss at the true speed, W."""
    return float(np.sum(wheel_loss_w(force_n, slip, problem.efficiency_positive,
                                     problem.efficiency_negative, problem.speed_mps)))


def _finite_or(arr: FloatArray | None, n: int, default: float) -> FloatArray:
    if arr is None:
        return np.full(n, default)
    a = np.asarray(arr, dtype=float)
    return np.where(np.isfinite(a), a, default)


def load_proportional_forces(problem: AllocationProblem, bounds: ForceBounds) -> FloatArray:
    """F_i ∝ R_z,i over the wheels that can take force in the demanded direction, clipped to
    the bounds (no redistribution: this is a fixed-ratio split)."""
    demand = problem.required_force_n
    can = bounds.upper_n > 0.0 if demand >= 0.0 else bounds.lower_n < 0.0
    weights = np.where(can, np.maximum(problem.normal_load_n, 0.0), 0.0)
    total = float(np.sum(weights))
    share = weights / total if total > 0.0 else np.zeros_like(weights)
    return np.asarray(np.clip(demand * share, bounds.lower_n, bounds.upper_n), dtype=float)


def fallback_result(problem: AllocationProblem, settings: AllocatorSettings, reason: str,
                    *, solve_time_us: float = 0.0, iterations: int = 0) -> AllocationResult:
    """Load-proportional split clipped to the limits, status FALLBACK.  Works on any
    well-formed problem, bad numbers included: a wheel with any invalid datum gets zero
    torque, the output torques are always finite and inside the (valid) limits."""
    n = problem.n_wheels
    bad = find_bad_numbers(problem)
    if bad is None:
        safe = problem
        valid = np.ones(n, dtype=bool)
    else:
        safe, valid = _sanitised(problem)
    bounds = force_bounds(safe, settings.peak_margin)
    bounds = ForceBounds(np.where(valid, bounds.lower_n, 0.0), np.where(valid, bounds.upper_n, 0.0))
    force = load_proportional_forces(safe, bounds)
    slip = _slip(safe, force)
    # The power bound used V_t at zero slip; step back onto a safe point at the actual slip.
    force = power_safe_forces(safe, force, slip)
    slip = _slip(safe, force)
    message = f"fallback: {reason}" if bad is None else f"fallback: {reason}; bad input: {bad}"
    return build_result(safe, force, slip, AllocationStatus.FALLBACK, bounds, settings,
                        message=message, solve_time_us=solve_time_us, iterations=iterations)


def _slip(problem: AllocationProblem, force: FloatArray) -> FloatArray:
    s = tire.slip_from_force(force, problem.normal_load_n, problem.friction, problem.tire_b,
                             problem.tire_c, problem.tire_e)
    return np.asarray(s, dtype=float)


def _sanitised(problem: AllocationProblem) -> tuple[AllocationProblem, BoolArray]:
    """A copy with every invalid number replaced by a harmless one, and the mask of wheels
    whose data were all valid."""
    n = problem.n_wheels

    def fin(a: FloatArray) -> BoolArray:
        return np.asarray(np.isfinite(np.asarray(a, dtype=float)), dtype=bool)

    valid = (fin(problem.normal_load_n) & (problem.normal_load_n >= 0.0)
             & fin(problem.friction) & (problem.friction >= 0.0)
             & fin(problem.tire_b) & (problem.tire_b > 0.0)
             & fin(problem.tire_c) & (problem.tire_c > 1.0) & (problem.tire_c < 2.5)
             & fin(problem.tire_e) & (problem.tire_e <= 1.0)
             & ~((problem.tire_e >= 1.0) & (problem.tire_c < C_MIN_AT_E1))
             & fin(problem.rolling_radius_m) & (problem.rolling_radius_m > 0.0)
             & fin(problem.max_torque_nm) & (problem.max_torque_nm >= 0.0)
             & fin(problem.min_torque_nm) & (problem.min_torque_nm <= 0.0)
             & fin(problem.max_power_w) & (problem.max_power_w >= 0.0))
    speed = problem.speed_mps
    speed = abs(speed) if np.isfinite(speed) else 0.0
    demand = problem.required_force_n if np.isfinite(problem.required_force_n) else 0.0
    eta_p = _finite_or(problem.efficiency_positive, n, 1.0)
    eta_n = _finite_or(problem.efficiency_negative, n, 1.0)
    prev = problem.previous_torque_nm
    step = problem.max_torque_step_nm
    rate_ok = prev is not None and step is not None
    if rate_ok:
        prev_a = _finite_or(prev, n, 0.0)
        step_a = np.maximum(_finite_or(step, n, 0.0), 0.0)
    safe = AllocationProblem(
        speed_mps=float(speed),
        required_force_n=float(demand),
        normal_load_n=np.where(valid, problem.normal_load_n, 0.0),
        friction=np.where(valid, problem.friction, 0.0),
        tire_b=np.where(valid, problem.tire_b, 10.0),
        tire_c=np.where(valid, problem.tire_c, 1.9),
        tire_e=np.where(valid, problem.tire_e, 0.97),
        rolling_radius_m=np.where(valid, problem.rolling_radius_m, 1.0),
        efficiency_positive=np.clip(np.where(eta_p > 0.0, eta_p, 1.0), 1e-3, 1.0),
        efficiency_negative=np.clip(np.where(eta_n > 0.0, eta_n, 1.0), 1e-3, 1.0),
        max_torque_nm=np.where(valid, problem.max_torque_nm, 0.0),
        min_torque_nm=np.where(valid, problem.min_torque_nm, 0.0),
        max_power_w=np.where(valid, problem.max_power_w, 0.0),
        y_m=_finite_or(problem.y_m, n, 0.0),
        yaw_moment_nm=None,
        previous_torque_nm=prev_a if rate_ok else None,
        max_torque_step_nm=step_a if rate_ok else None,
        wheel_speed_radps=None,
    )
    return safe, valid
