"""The drivelines the optimum is compared against, behind the same interface: open
differentials (equal torque), a fixed load-proportional split, and a locked driveline (wheel
speeds tied by the kinematics, forces follow and can be negative: circulating power).

A cycle is one kernel call on a work block allocated once (baseline_kernels.baseline_allocate):
staging and checking the problem (cycle_kernels.stage_problem), the bounds, the split and its
clipping onto the bounds and the power limit (baseline_kernels.baseline_cycle), and the
result's quantities (result_kernels.result_quantities, the numbers of result.build_result).
A problem it declines takes those steps one by one (staging.stage first), which decide as
they always did.  The replay runs a baseline beside the optimal allocator every cycle, so it
must cost no more than the optimum.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..core.types import AllocationProblem, AllocationResult, AllocationStatus
from ..errors import InputError
from .baseline_kernels import (
    EQUAL_TORQUE,
    LOAD_PROPORTIONAL,
    LOCKED,
    N_WORK,
    baseline_allocate,
    baseline_cycle,
)
from .cycle_kernels import N_BPART, N_INPUT, STAGE_BAD_NUMBER, STAGE_BAD_SHAPE, STAGE_OK
from .problem import check_structure, describe_bad_numbers
from .result import fallback_result
from .result_kernels import result_quantities
from .settings import AllocatorSettings
from .staging import stage

_NO_SPEEDS = np.zeros(0)
# core.types.new_record written out (the call is a fifth of the record's cost)
_new = object.__new__
_set = object.__setattr__


class _Baseline:
    """Shared checks and result assembly; subclasses name their strategy (``_kind``)."""

    name = "baseline"
    _kind = EQUAL_TORQUE

    def __init__(self, n_wheels: int, settings: AllocatorSettings | None = None) -> None:
        if n_wheels < 1:
            raise ValueError("n_wheels must be ≥ 1")
        self._n = n_wheels
        self._s = settings or AllocatorSettings()
        # One work block for the fused call (baseline_kernels.baseline_allocate); the
        # step-by-step path works on the same rows.
        self._work = np.zeros((N_WORK, n_wheels))
        self._inp = self._work[:N_INPUT]
        self._bparts = self._work[N_INPUT:N_INPUT + N_BPART]
        self._bnd = self._work[N_INPUT + N_BPART:]

    def reset(self) -> None:
        """Baselines keep no state."""

    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        # The whole cycle in one kernel call when the problem stages cleanly; anything else
        # (bad numbers, lengths or types, a split that is not finite) takes the step-by-step
        # path, which stages it again and decides as it always did.
        p = problem
        prev = p.previous_torque_nm
        step = p.max_torque_step_nm
        if prev is None or step is None:  # (staging.rate_inputs)
            has_rate = False
            prev = step = _NO_SPEEDS
        else:
            has_rate = True
        w = p.wheel_speed_radps
        mz = p.yaw_moment_nm
        n = self._n
        s = self._s
        force = np.empty(n)
        slip = np.empty(n)
        torque = np.empty(n)
        saturated = np.empty(n, dtype=bool)
        try:
            speed = float(p.speed_mps)
            demand = float(p.required_force_n)
            q = baseline_allocate(
                speed, demand, 0.0 if mz is None else float(mz), mz is not None,
                p.normal_load_n, p.friction, p.tire_b, p.tire_c, p.tire_e, p.rolling_radius_m,
                p.efficiency_positive, p.efficiency_negative, p.max_torque_nm,
                p.min_torque_nm, p.max_power_w, p.y_m, has_rate, prev, step, self._work,
                self._kind, s.peak_margin, s.saturation_fraction, w is not None,
                _NO_SPEEDS if w is None else w, force, slip, torque, saturated)
        except (TypeError, ValueError):  # the dispatch refused the types: nothing ran
            return self._allocate_stepwise(problem)
        if q[0] != STAGE_OK:
            return self._allocate_stepwise(problem)
        return self._result(problem, demand, force, slip, torque, saturated, q)

    def _allocate_stepwise(self, problem: AllocationProblem) -> AllocationResult:
        code = stage(problem, self._inp)
        if code == STAGE_BAD_SHAPE:
            n = check_structure(problem)  # raises for a malformed problem
            if n != self._n:
                raise InputError(f"problem has {n} wheels, this allocator was built for "
                                 f"{self._n}")
            # The right length, but wheel speeds that are not a float array (a list).
            problem = replace(problem, wheel_speed_radps=np.asarray(problem.wheel_speed_radps,
                                                                    dtype=float))
            code = stage(problem, self._inp)
        s = self._s
        if code == STAGE_BAD_NUMBER and describe_bad_numbers(problem) is not None:
            return fallback_result(problem, s, f"{self.name}: invalid input")
        n = self._n
        force = np.empty(n)
        slip = np.empty(n)
        speed = float(problem.speed_mps)
        demand = float(problem.required_force_n)
        has_rate = problem.previous_torque_nm is not None and \
            problem.max_torque_step_nm is not None
        w = problem.wheel_speed_radps
        speeds = _NO_SPEEDS if w is None else np.asarray(w, dtype=float)
        finite = baseline_cycle(self._kind, self._inp, s.peak_margin, has_rate, speed, demand,
                                w is not None, speeds, self._bparts, self._bnd, force, slip)
        if not finite:
            return fallback_result(problem, s, f"{self.name}: non-finite result")
        torque = np.empty(n)
        saturated = np.empty(n, dtype=bool)
        q = result_quantities(self._inp, speed, demand, force, slip, self._bnd,
                              s.saturation_fraction, torque, saturated)
        return self._result(problem, demand, force, slip, torque, saturated, (STAGE_OK, *q))

    def _result(self, problem: AllocationProblem, demand: float, force: np.ndarray,
                slip: np.ndarray, torque: np.ndarray, saturated: np.ndarray,
                q: tuple[float, ...]) -> AllocationResult:
        """The record; ``q``: a code, then result_kernels.result_quantities' nine values."""
        _, total, yaw, p_in, slip_loss, source, eta_slip, eta_drl, p_x, p_mu = q
        s = self._s
        short = demand - total
        tol = s.force_residual_abs_n + 1e-4 * abs(demand)
        short_of_demand = abs(short) > tol
        mz = problem.yaw_moment_nm
        # new_record written out: AllocationResult's own __init__ costs 6.5 µs here.
        result = _new(AllocationResult)
        _set(result, "__dict__", {
            "status": (AllocationStatus.SATURATED if short_of_demand
                       else AllocationStatus.BASELINE),
            "torque_nm": torque, "force_n": force, "slip": slip, "total_force_n": total,
            "yaw_moment_nm": yaw, "unallocated_force_n": short,
            "unallocated_yaw_moment_nm": 0.0 if mz is None else mz - yaw,
            "saturated": saturated, "slip_loss_w": slip_loss,
            "driveline_loss_w": source - p_in, "slip_efficiency": eta_slip,
            "driveline_efficiency": eta_drl, "solve_time_us": 0.0, "iterations": 0,
            "p_x": p_x, "p_mu": p_mu,
            "message": (f"{self.name}: cannot deliver {short:.1f} N of the demand"
                        if short_of_demand else "")})
        return result


class EqualTorqueAllocator(_Baseline):
    """Open differentials: every driven wheel gets the same torque, so the wheel with the
    least grip (or torque headroom) limits them all."""

    name = "equal_torque"
    _kind = EQUAL_TORQUE


class LoadProportionalAllocator(_Baseline):
    """F_i ∝ R_z,i, clipped to each wheel's limits (a fixed-ratio, load-aware driveline)."""

    name = "load_proportional"
    _kind = LOAD_PROPORTIONAL


class LockedAllocator(_Baseline):
    """Locked (positively engaged) driveline: the wheel speeds keep fixed ratios — equal, or
    the ratios of ``wheel_speed_radps`` when measured — and one common scale is found so the
    kinematic slips ``s_i = 1 − V_x / (ω_i r_i)`` give Σ F = F_req.  A wheel with a smaller
    rolling radius runs at lower slip and can end up braking (negative force) while the
    others drive: power circulates through the driveline."""

    name = "locked"
    _kind = LOCKED
