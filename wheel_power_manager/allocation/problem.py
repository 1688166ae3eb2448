"""Building an :class:`AllocationProblem` from a vehicle, checking it, and turning it into
per-wheel force bounds (friction, torque, power and rate limits)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..core.types import AllocationProblem
from ..core.vehicle import FloatArray, VehicleParams
from ..errors import InputError
from .cycle_kernels import C_MIN_AT_E1, N_INPUT, STAGE_OK
from .wheel_loss import TyreArrays

_PER_WHEEL = ("normal_load_n", "friction", "tire_b", "tire_c", "tire_e", "rolling_radius_m",
              "efficiency_positive", "efficiency_negative", "max_torque_nm", "min_torque_nm",
              "max_power_w", "y_m")
#: magnitudes beyond this (N, N·m, W, m) are taken as corrupt data, not as physics
_ABSURD = 1e9
#: below this speed no power limit applies (P / V would overflow)
_SPEED_EPS_MPS = 1e-6
_OPTIONAL_PER_WHEEL = ("previous_torque_nm", "max_torque_step_nm", "wheel_speed_radps")


def _per_wheel(name: str, value: ArrayLike, n: int) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f"{name}: expected {n} values (one per wheel), got shape {arr.shape}")
    return arr.copy()


def build_problem(vehicle: VehicleParams, *, speed_mps: float, required_force_n: float,
                  normal_load_n: ArrayLike, friction: ArrayLike, tire_b: ArrayLike,
                  tire_c: ArrayLike, tire_e: ArrayLike,
                  rolling_radius_m: ArrayLike | None = None,
                  yaw_moment_nm: float | None = None,
                  previous_torque_nm: ArrayLike | None = None,
                  max_torque_step_nm: ArrayLike | None = None,
                  wheel_speed_radps: ArrayLike | None = None) -> AllocationProblem:
    """One cycle's problem for ``vehicle``: efficiencies, limits and ``y_m`` come from the
    vehicle; non-driven wheels get zero torque and power limits.  Per-wheel arguments are
    arrays in the vehicle's wheel order or scalars (broadcast).  Raises InputError on a
    length mismatch."""
    n = vehicle.n_wheels
    driven = vehicle.driven
    radius = vehicle.rolling_radius_m if rolling_radius_m is None else rolling_radius_m

    def opt(name: str, value: ArrayLike | None) -> FloatArray | None:
        return None if value is None else _per_wheel(name, value, n)

    return AllocationProblem(
        speed_mps=float(speed_mps),
        required_force_n=float(required_force_n),
        normal_load_n=_per_wheel("normal_load_n", normal_load_n, n),
        friction=_per_wheel("friction", friction, n),
        tire_b=_per_wheel("tire_b", tire_b, n),
        tire_c=_per_wheel("tire_c", tire_c, n),
        tire_e=_per_wheel("tire_e", tire_e, n),
        rolling_radius_m=_per_wheel("rolling_radius_m", radius, n),
        efficiency_positive=vehicle.efficiency_positive.copy(),
        efficiency_negative=vehicle.efficiency_negative.copy(),
        max_torque_nm=np.where(driven, vehicle.max_torque_nm, 0.0),
        min_torque_nm=np.where(driven, vehicle.min_torque_nm, 0.0),
        max_power_w=np.where(driven, vehicle.max_power_w, 0.0),
        y_m=vehicle.wheel_y_m.copy(),
        yaw_moment_nm=None if yaw_moment_nm is None else float(yaw_moment_nm),
        previous_torque_nm=opt("previous_torque_nm", previous_torque_nm),
        max_torque_step_nm=opt("max_torque_step_nm", max_torque_step_nm),
        wheel_speed_radps=opt("wheel_speed_radps", wheel_speed_radps),
    )


def _shape(value: ArrayLike) -> tuple[int, ...]:
    # ``np.shape`` is a Python-level wrapper; an array's own attribute costs nothing.
    if isinstance(value, np.ndarray):
        return tuple(value.shape)
    return tuple(np.shape(value))


def check_structure(problem: AllocationProblem) -> int:
    """Raise InputError unless every per-wheel array is 1-D with the same, non-zero length.
    Returns the number of wheels."""
    loads = np.asarray(problem.normal_load_n)
    if loads.ndim != 1 or loads.shape[0] == 0:
        raise InputError(f"normal_load_n: expected a non-empty 1-D array, got shape "
                         f"{loads.shape}")
    n = int(loads.shape[0])
    for name in _PER_WHEEL:
        shape = _shape(getattr(problem, name))
        if shape != (n,):
            raise InputError(f"{name}: expected {n} values (one per wheel), got shape {shape}")
    for name in _OPTIONAL_PER_WHEEL:
        value = getattr(problem, name)
        if value is not None and _shape(value) != (n,):
            raise InputError(f"{name}: expected {n} values (one per wheel), got shape "
                             f"{np.shape(value)}")
    return n


def find_bad_numbers(problem: AllocationProblem) -> str | None:
    """The first non-finite or non-physical number in a well-formed problem, or None."""
    # One kernel pass over every number (staging.stage); the detailed search below runs
    # only when something is wrong.
    from .staging import stage  # staging imports this module

    if stage(problem, np.empty((N_INPUT, problem.n_wheels))) == STAGE_OK:
        return None
    return describe_bad_numbers(problem)


def describe_bad_numbers(problem: AllocationProblem) -> str | None:
    """find_bad_numbers' detailed search: names the first bad number, or None."""
    v = problem.speed_mps
    if not np.isfinite(v) or v < 0.0 or v > 1e3:
        return f"speed_mps = {v} (must be finite and ≥ 0; reverse is not optimised)"
    if not np.isfinite(problem.required_force_n) or abs(problem.required_force_n) > _ABSURD:
        return f"required_force_n = {problem.required_force_n} is not finite"
    if problem.yaw_moment_nm is not None and not np.isfinite(problem.yaw_moment_nm):
        return f"yaw_moment_nm = {problem.yaw_moment_nm} is not finite"
    checks: tuple[tuple[str, FloatArray, str], ...] = (
        ("normal_load_n", problem.normal_load_n, "≥ 0"),
        ("friction", problem.friction, "≥ 0"),
        ("tire_b", problem.tire_b, "> 0"),
        ("tire_c", problem.tire_c, "in (1, 2.5)"),
        ("tire_e", problem.tire_e, "≤ 1"),
        ("rolling_radius_m", problem.rolling_radius_m, "> 0"),
        ("efficiency_positive", problem.efficiency_positive, "in (0, 1]"),
        ("efficiency_negative", problem.efficiency_negative, "in (0, 1]"),
        ("max_torque_nm", problem.max_torque_nm, "≥ 0"),
        ("min_torque_nm", problem.min_torque_nm, "≤ 0"),
        ("max_power_w", problem.max_power_w, "≥ 0"),
        ("y_m", problem.y_m, "finite"),
    )
    for name, arr, rule in checks:
        a = np.asarray(arr, dtype=float)
        finite = np.isfinite(a)
        ok = {
            "≥ 0": a >= 0.0, "> 0": a > 0.0, "≤ 0": a <= 0.0, "≤ 1": a <= 1.0,
            "in (1, 2.5)": (a > 1.0) & (a < 2.5), "in (0, 1]": (a > 0.0) & (a <= 1.0),
            "finite": finite,
        }[rule] & finite & (np.abs(a) <= _ABSURD)
        if not np.all(ok):
            i = int(np.argmin(ok))
            return f"{name}[{i}] = {a[i]} (must be {rule} and finite)"
    no_peak = (np.asarray(problem.tire_e) >= 1.0) & (np.asarray(problem.tire_c) < C_MIN_AT_E1)
    if bool(no_peak.any()):
        i = int(np.argmax(no_peak))
        return (f"tire_c[{i}] = {problem.tire_c[i]} with tire_e = 1: the Magic Formula has no "
                f"peak (needs C ≥ {C_MIN_AT_E1:.4f} when E = 1)")
    if problem.previous_torque_nm is not None and problem.max_torque_step_nm is not None:
        prev = np.asarray(problem.previous_torque_nm, dtype=float)
        step = np.asarray(problem.max_torque_step_nm, dtype=float)
        if not np.all(np.isfinite(prev) & (np.abs(prev) <= _ABSURD)):
            i = int(np.argmin(np.isfinite(prev) & (np.abs(prev) <= _ABSURD)))
            return f"previous_torque_nm[{i}] = {prev[i]} (must be finite)"
        if not np.all(np.isfinite(step) & (step >= 0.0) & (step <= _ABSURD)):
            i = int(np.argmin(np.isfinite(step) & (step >= 0.0)))
            return f"max_torque_step_nm[{i}] = {step[i]} (must be ≥ 0 and finite)"
    return None


def tyres_of(problem: AllocationProblem) -> TyreArrays:
    return TyreArrays(np.asarray(problem.normal_load_n, dtype=float),
                      np.asarray(problem.friction, dtype=float),
                      np.asarray(problem.tire_b, dtype=float),
                      np.asarray(problem.tire_c, dtype=float),
                      np.asarray(problem.tire_e, dtype=float))


@dataclass(frozen=True)
class ForceBounds:
    """Per-wheel force bounds of one linearisation, N.  ``lower ≤ F ≤ upper``."""

    lower_n: FloatArray
    upper_n: FloatArray


@dataclass(frozen=True)
class PowerLinearisation:
    """The wheel power per unit speed ``g(a) = a V_t / V`` (N) of the driving (pos) and
    braking (neg) branch at the operating point ``a_pos`` / ``a_neg`` (force magnitudes, N),
    with its slope.  ``g`` is convex and increasing, so the tangent bound
    ``a ≤ a0 + (P/V − g(a0)) / g'(a0)`` is never tighter than the true limit and converges
    to it quadratically as the operating point moves onto it."""

    a_pos: FloatArray
    g_pos: FloatArray
    dg_pos: FloatArray
    a_neg: FloatArray
    g_neg: FloatArray
    dg_neg: FloatArray


def force_bounds(problem: AllocationProblem, peak_margin: float,
                 power: PowerLinearisation | None = None) -> ForceBounds:
    """Friction (μ R_z (1 − margin)), torque (T/r), power (|F V_t| ≤ P, tangent-linearised
    at ``power``; at zero force when None) and rate limits, intersected.  Expects a problem
    without bad numbers.

    When the rate window does not meet the physical range (friction dropped under a wheel
    faster than the torque may fall), the physical limit wins: the wheel goes to the nearest
    physically allowed force.
    """
    return BoundParts(problem, peak_margin).bounds(power)


class BoundParts:
    """The parts of :func:`force_bounds` that do not depend on the power linearisation,
    computed once per problem: the allocator re-linearises the power limit several times a
    cycle on the same problem."""

    def __init__(self, problem: AllocationProblem, peak_margin: float) -> None:
        r = problem.rolling_radius_m
        peak = problem.friction * problem.normal_load_n * (1.0 - peak_margin)
        v = problem.speed_mps
        self.hi = np.minimum(peak, problem.max_torque_nm / r)
        self.lo = np.maximum(-peak, problem.min_torque_nm / r)
        self.p_over_v = problem.max_power_w / v if v > _SPEED_EPS_MPS else None
        self.rate: tuple[FloatArray, FloatArray] | None = None
        if problem.previous_torque_nm is not None and problem.max_torque_step_nm is not None:
            self.rate = ((problem.previous_torque_nm - problem.max_torque_step_nm) / r,
                         (problem.previous_torque_nm + problem.max_torque_step_nm) / r)

    def bounds(self, power: PowerLinearisation | None = None) -> ForceBounds:
        """:func:`force_bounds` with the power limit linearised at ``power``."""
        hi, lo = self.hi, self.lo
        p_over_v = self.p_over_v
        if p_over_v is not None:
            if power is None:
                hi = np.minimum(hi, p_over_v)
                lo = np.maximum(lo, -p_over_v)
            else:
                hi = np.minimum(hi, power.a_pos + (p_over_v - power.g_pos) / power.dg_pos)
                lo = np.maximum(lo, -(power.a_neg + (p_over_v - power.g_neg) / power.dg_neg))
        hi = np.maximum(hi, 0.0)
        lo = np.minimum(lo, 0.0)
        if self.rate is not None:
            rate_lo, rate_hi = self.rate
            # Clipping the window onto [lo, hi] gives the intersection when they meet and
            # the nearest physical limit (a point) when they do not.
            lo, hi = (np.minimum(np.maximum(rate_lo, lo), hi),
                      np.minimum(np.maximum(rate_hi, lo), hi))
        return ForceBounds(np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))


def power_safe_forces(problem: AllocationProblem, force_n: FloatArray,
                      slip: FloatArray) -> FloatArray:
    """Forces reduced where ``|F V_t| > P``: to ``P (1 − s) / V`` at the current slip, which
    is below the true limit (a smaller force has a smaller slip), so the result is safe."""
    v = problem.speed_mps
    if v <= _SPEED_EPS_MPS:
        return force_n
    v_t = v / (1.0 - slip)
    cap = problem.max_power_w / v_t
    return np.asarray(np.minimum(np.maximum(force_n, -cap), cap), dtype=float)
