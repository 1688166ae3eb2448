"""The drivelines the optimum is compared against, behind the same interface: open
differentials (equal torque), a fixed load-proportional split, and a locked driveline (wheel
speeds tied by the kinematics, forces follow and can be negative: circulating power)."""

from __future__ import annotations

import numpy as np

from ..core import tire
from ..core.types import AllocationProblem, AllocationResult, AllocationStatus
from ..core.vehicle import FloatArray
from ..errors import InputError
from .problem import (
    ForceBounds,
    check_structure,
    find_bad_numbers,
    force_bounds,
    power_safe_forces,
    tyres_of,
)
from .result import build_result, fallback_result, load_proportional_forces
from .settings import AllocatorSettings

_LOCKED_BISECTIONS = 60


class _Baseline:
    """Shared checks and result assembly; subclasses give ``_forces``."""

    name = "baseline"

    def __init__(self, n_wheels: int, settings: AllocatorSettings | None = None) -> None:
        if n_wheels < 1:
            raise ValueError("n_wheels must be ≥ 1")
        self._n = n_wheels
        self._s = settings or AllocatorSettings()

    def reset(self) -> None:
        """Baselines keep no state."""

    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        n = check_structure(problem)
        if n != self._n:
            raise InputError(f"problem has {n} wheels, this allocator was built for {self._n}")
        bad = find_bad_numbers(problem)
        if bad is not None:
            return fallback_result(problem, self._s, f"{self.name}: invalid input")
        bounds = force_bounds(problem, self._s.peak_margin)
        force, slip = self._forces(problem, bounds)
        force = np.clip(force, bounds.lower_n, bounds.upper_n)
        # The power limit moves with the slip (V_t): reduce onto a safe point at this slip.
        clipped = power_safe_forces(problem, force, slip)
        if not np.array_equal(clipped, force):
            slip = np.where(clipped == force, slip, self._slip_of(problem, clipped))
            force = clipped
        if not np.all(np.isfinite(force)) or not np.all(np.isfinite(slip)):
            return fallback_result(problem, self._s, f"{self.name}: non-finite result")
        short = problem.required_force_n - float(np.sum(force))
        tol = self._s.force_residual_abs_n + 1e-4 * abs(problem.required_force_n)
        status = AllocationStatus.SATURATED if abs(short) > tol else AllocationStatus.BASELINE
        msg = f"{self.name}: cannot deliver {short:.1f} N of the demand" if abs(short) > tol else ""
        return build_result(problem, force, slip, status, bounds, self._s, message=msg)

    @staticmethod
    def _slip_of(problem: AllocationProblem, force: FloatArray) -> FloatArray:
        t = tyres_of(problem)
        return tire.slip_from_force(force, t.normal_load_n, t.friction, t.b, t.c, t.e)

    def _forces(self, problem: AllocationProblem,
                bounds: ForceBounds) -> tuple[FloatArray, FloatArray]:
        raise NotImplementedError


class EqualTorqueAllocator(_Baseline):
    """Open differentials: every driven wheel gets the same torque, so the wheel with the
    least grip (or torque headroom) limits them all."""

    name = "equal_torque"

    def _forces(self, problem: AllocationProblem,
                bounds: ForceBounds) -> tuple[FloatArray, FloatArray]:
        r = problem.rolling_radius_m
        demand = problem.required_force_n
        driven = (problem.max_torque_nm > 0.0) if demand >= 0.0 else (problem.min_torque_nm < 0.0)
        if not np.any(driven):
            return np.zeros(self._n), np.zeros(self._n)
        torque = demand / float(np.sum(1.0 / r[driven]))
        cap_hi = float(np.min((bounds.upper_n * r)[driven]))
        cap_lo = float(np.max((bounds.lower_n * r)[driven]))
        torque = min(max(torque, cap_lo), cap_hi)
        force = np.where(driven, torque / r, 0.0)
        return np.asarray(force, dtype=float), self._slip_of(problem, force)


class LoadProportionalAllocator(_Baseline):
    """F_i ∝ R_z,i, clipped to each wheel's limits (a fixed-ratio, load-aware driveline)."""

    name = "load_proportional"

    def _forces(self, problem: AllocationProblem,
                bounds: ForceBounds) -> tuple[FloatArray, FloatArray]:
        force = load_proportional_forces(problem, bounds)
        return force, self._slip_of(problem, force)


class LockedAllocator(_Baseline):
    """Locked (positively engaged) driveline: the wheel speeds keep fixed ratios — equal, or
    the ratios of ``wheel_speed_radps`` when measured — and one common scale is found so the
    kinematic slips ``s_i = 1 − V_x / (ω_i r_i)`` give Σ F = F_req.  A wheel with a smaller
    rolling radius runs at lower slip and can end up braking (negative force) while the
    others drive: power circulates through the driveline."""

    name = "locked"

    def _forces(self, problem: AllocationProblem,
                bounds: ForceBounds) -> tuple[FloatArray, FloatArray]:
        t = tyres_of(problem)
        driven = (problem.max_torque_nm > 0.0) | (problem.min_torque_nm < 0.0)
        if not np.any(driven):
            return np.zeros(self._n), np.zeros(self._n)
        ratio = np.ones(self._n)
        w = problem.wheel_speed_radps
        if w is not None:
            wd = np.asarray(w, dtype=float)[driven]
            if np.all(np.isfinite(wd)) and np.all(wd > 0.0):
                ratio[driven] = wd / float(np.mean(wd))
        vt_unit = ratio * problem.rolling_radius_m  # V_t,i per unit common wheel speed
        s_pk = tire.peak_slip(t.b, t.c, t.e) * (1.0 - 1e-6)

        def forces_at(u: float) -> tuple[FloatArray, FloatArray]:
            # u = V_x / ω_common: s_i = 1 − u / (ratio_i r_i), held on the stable branch.
            slip = np.clip(1.0 - u / vt_unit, -s_pk, s_pk)
            return np.where(driven, tire.force_n(slip, t.normal_load_n, t.friction, t.b, t.c,
                                                 t.e), 0.0), slip

        demand = problem.required_force_n
        lo_u, hi_u = 0.0, 3.0 * float(np.max(vt_unit[driven]))
        for _ in range(_LOCKED_BISECTIONS):
            mid = 0.5 * (lo_u + hi_u)
            total = float(np.sum(forces_at(mid)[0]))
            if total > demand:
                lo_u = mid  # too much force: the wheels turn too fast, raise u
            else:
                hi_u = mid
        force, slip = forces_at(0.5 * (lo_u + hi_u))
        return np.asarray(force, dtype=float), np.asarray(np.where(driven, slip, 0.0))
