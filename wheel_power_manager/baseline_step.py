"""A baseline pipeline's cycle after the estimate's intake in one kernel call
(pipeline_kernels.baseline_step): the inverse dynamics, the baseline's allocation
(``EqualTorqueAllocator.allocate`` and its kin), the safety gate and the power monitor.

Why: the replay runs a baseline pipeline beside the optimal one every cycle, and on 8 wheels
the work of each of those steps is smaller than a kernel call and the records around it.
The pipeline takes it only when its allocator is exactly one of the project's baseline
classes (not a subclass, nothing patched on the instance), so what ``allocate`` does is
known; it computes the same numbers in the same order as the steps it replaces and builds
the same records.  Anything it does not handle (an input the kernel's types refuse, an
inverse dynamics or a staging that declines, a split that is not finite) answers None with
nothing changed (only the allocator's scratch block written), and the pipeline takes its
usual path, which decides and raises as it always did.  test_pipeline_baseline compares the
two record for record.  (compare_step.py: the replay's comparison strategies, the intake in
the same call and the records made when read.)
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from .allocation.baselines import EqualTorqueAllocator, LoadProportionalAllocator, LockedAllocator
from .core.dynamics import TractionDemand
from .core.efficiency import MobilityIndices, PowerBalance
from .core.types import AllocationResult, AllocationStatus, Estimate, TorqueCommand
from .core.vehicle import FloatArray
from .cycle_tail import demand_terms
from .diagnostics import ALLOCATION_LEVEL, ERROR, OK, STALE, WARN, DeferredDiagnostic, Diagnostic
from .diagnostics import allocator_diagnostic as _alloc_diag
from .pipeline_kernels import BSTEP_OK, N_BSTEP_ROWS, baseline_step
from .pipeline_types import CycleOutput
from .safety import GateSettings

if TYPE_CHECKING:
    from .pipeline import Pipeline

__all__ = ["BaselineStep", "baseline_step_for"]

_BASELINES = (EqualTorqueAllocator, LoadProportionalAllocator, LockedAllocator)
_NO_SPEEDS = np.zeros(0)
_BOOL = np.dtype(np.bool_)
_BASELINE = AllocationStatus.BASELINE
_SATURATED = AllocationStatus.SATURATED
_BASELINE_LEVEL = ALLOCATION_LEVEL.get(_BASELINE, ERROR)
_SATURATED_LEVEL = ALLOCATION_LEVEL.get(_SATURATED, ERROR)
_GATE_OK = Diagnostic("safety_gate", OK, "torque enabled")
_ESTIMATOR_OK = Diagnostic("estimator", OK, "all wheels valid")
#: a cycle's numbers between BaselineStep._compute and _build (see _compute's return)
_Raw = tuple[float, Estimate, bool, bool, tuple[bool, float | None, bool, float, float], float,
             tuple[float, ...], float, bool, tuple[FloatArray, FloatArray, FloatArray,
                                                  npt.NDArray[np.bool_]], FloatArray,
             tuple[str, ...], bool]
# core.types.new_record written out (see cycle_tail.py)
_new = object.__new__
_set = object.__setattr__


def baseline_step_for(p: Pipeline) -> BaselineStep | None:
    """The one-call cycle for pipeline ``p``, or None when its allocator is not exactly one
    of the baseline classes."""
    a = p.allocator
    if type(a) not in _BASELINES:
        return None
    return BaselineStep(p)


class BaselineStep:
    """``Pipeline._cycle`` (after the intake) for a pipeline whose allocator is a baseline:
    :meth:`run`.  Made once per pipeline; holds the constant inputs packed."""

    def __init__(self, p: Pipeline) -> None:
        a = p.allocator
        assert isinstance(a, _BASELINES)
        self._allocator = a
        self._name = a.name
        self._residual_n = a._s.force_residual_abs_n
        self._work = a._work
        mon = p._monitor
        # (constant but the last row, the kernel's scratch)
        block = np.zeros((N_BSTEP_ROWS, p._n))
        for i, row in enumerate((*p._problem_consts, p._f, *mon._wheel_consts)):
            block[i] = row
        self._block = block
        self._period = p._period
        self._gate_settings: GateSettings | None = None
        self._step_dt = 0.0
        s = a._s
        self._fixed = np.array([*p._vehicle_consts, float(a._kind), s.peak_margin,
                                s.saturation_fraction, mon._eta_src, float(mon._fuel),
                                mon._g_e], dtype=float)
        self._n = p._n
        self._names = p.vehicle.wheel_names

    def usable(self, allocator: object) -> bool:
        """Whether ``allocator`` is the one this was made for, nothing patched on it."""
        return allocator is self._allocator and "allocate" not in allocator.__dict__

    def run(self, p: Pipeline, t_s: float, diags: list[Diagnostic | DeferredDiagnostic]
            ) -> CycleOutput | None:
        """The output of ``p._cycle(t_s, diags, None)``, or None with nothing changed."""
        raw = self._compute(p, t_s)
        if raw is None:
            return None
        est_diag = None
        if p._new_estimate:  # (in Pipeline._cycle's order: after the allocation)
            p._new_estimate = False
            est_diag = _estimator_diagnostic(raw[1])
        return self._build(p._saturated_text, raw, diags, est_diag)

    def _compute(self, p: Pipeline, t_s: float) -> _Raw | None:
        """The cycle's numbers (the kernel's and the arrays it filled), the gate's state
        advanced; None with nothing changed where the kernel declines."""
        estimate = p._estimate
        if estimate is None:
            estimate = p._prior
        wheel_fresh = (t_s - p._wheel_rx_t_s) <= p._stale_wheel_s
        demand_fresh = (t_s - p._demand_rx_t_s) <= p._stale_demand_s
        (accel, yaw_acc, has_yaw, force_n, has_force, force, force_yaw,
         force_yaw_raw) = demand_terms(p._demand)
        g = p.gate
        st = g.settings
        if st is not self._gate_settings:  # (the dt of the gate's step_up_view(period))
            self._gate_settings = st
            self._step_dt = min(max(self._period, 0.0), st.max_dt_s)
        stale_or_stop = (not wheel_fresh) or (not demand_fresh) or g._estop
        last_t = g._last_t_s
        speeds = p._wheel_speed
        n = self._n
        a_force = np.empty(n)
        a_slip = np.empty(n)
        torque = np.empty(n)
        saturated = np.empty(n, _BOOL)
        e = estimate
        try:
            v = baseline_step(
                self._block, self._fixed, e.speed_mps, accel, e.grade_rad, yaw_acc,
                has_force, force, force_yaw, has_yaw, e.normal_load_n, e.friction_peak,
                e.rolling_radius_m, e.slip, g._last, self._work, speeds is not None,
                _NO_SPEEDS if speeds is None else speeds, a_force, a_slip, torque, saturated,
                stale_or_stop, g._limits, t_s, math.nan if last_t is None else last_t,
                self._step_dt, st.max_dt_s, st.ramp_up_time_s, st.ramp_down_time_s)
        except TypeError:  # the dispatch refused the types: nothing ran
            return None
        if v[0] != BSTEP_OK:
            return None
        # -- the gate's state, as SafetyGate.apply leaves it
        g._last_t_s = t_s if last_t is None else max(last_t, t_s)
        # (float(traction.total_force_n), as Pipeline._allocate takes it)
        required = force if has_force else v[2]
        short = required - v[8]
        short_of_demand = abs(short) > self._residual_n + 1e-4 * abs(required)
        n_bad = v[17]
        safe_state = stale_or_stop or n_bad > 0.0
        reasons: tuple[str, ...] = ()
        if safe_state:
            reasons = g._reasons(torque, torque, False, int(n_bad), wheel_fresh, demand_fresh)
        return (t_s, estimate, wheel_fresh, demand_fresh, (has_yaw, force_n, has_force,
                force_yaw, force_yaw_raw), required, v, short, short_of_demand,
                (a_force, a_slip, torque, saturated), g._last.copy(), reasons, safe_state)

    def _build(self, text: dict[bytes, str], raw: _Raw,
               diags: list[Diagnostic | DeferredDiagnostic],
               est_diag: Diagnostic | None) -> CycleOutput:
        """The records of the cycle :meth:`_compute` ran (``text``: the pipeline's saturation
        texts; ``est_diag``: the estimator's diagnostic, when the cycle reports one)."""
        (t_s, estimate, wheel_fresh, demand_fresh, demand, required, v, short,
         short_of_demand, arrays, command_torque, reasons, safe_state) = raw
        has_yaw, force_n, has_force, force_yaw, force_yaw_raw = demand
        a_force, a_slip, torque, saturated = arrays
        (_, _, _, inertia, grade, rolling, drag, yaw_t, total, yaw, p_in, slip_loss, source,
         eta_slip, eta_drl, p_x, p_mu, _, w_in, w_slip, w_roll, w_out, w_drl, w_trans, w_engine,
         m_eta_slip, m_eta_drl, m_p_x, m_p_mu, drive, grip, per_km) = v
        # -- the records, as the steps make them
        # TractionDemand and the AllocationResult as traction_record and _Baseline.record
        # make them, written out here (a call and a dict each: a tenth of the cycle)
        traction = _new(TractionDemand)
        if has_force:
            # (the record keeps the demand's own values; the allocation took floats)
            yaw_t = force_yaw
            assert force_n is not None
            _set(traction, "__dict__", {
                "total_force_n": force_n, "inertia_force_n": force_n - (rolling + grade + drag),
                "grade_force_n": grade, "rolling_resistance_n": rolling, "air_drag_n": drag,
                "yaw_moment_nm": force_yaw_raw})
        else:
            _set(traction, "__dict__", {
                "total_force_n": required, "inertia_force_n": inertia, "grade_force_n": grade,
                "rolling_resistance_n": rolling, "air_drag_n": drag, "yaw_moment_nm": yaw_t})
        allocation = _new(AllocationResult)
        _set(allocation, "__dict__", {
            "status": _SATURATED if short_of_demand else _BASELINE, "torque_nm": torque,
            "force_n": a_force, "slip": a_slip, "total_force_n": total, "yaw_moment_nm": yaw,
            "unallocated_force_n": short,
            "unallocated_yaw_moment_nm": yaw_t - yaw if has_yaw else 0.0,
            "saturated": saturated, "slip_loss_w": slip_loss, "driveline_loss_w": source - p_in,
            "slip_efficiency": eta_slip, "driveline_efficiency": eta_drl, "solve_time_us": 0.0,
            "iterations": 0, "p_x": p_x, "p_mu": p_mu,
            "message": (f"{self._name}: cannot deliver {short:.1f} N of the demand"
                        if short_of_demand else "")})
        command = _new(TorqueCommand)
        _set(command, "__dict__", {"t_s": float(t_s), "torque_nm": command_torque,
                                   "safe_state": safe_state, "reasons": reasons})
        balance = _new(PowerBalance)
        _set(balance, "__dict__", {
            "wheel_input_w": w_in, "slip_loss_w": w_slip, "rolling_loss_w": w_roll,
            "output_w": w_out, "driveline_loss_w": w_drl, "transmission_loss_w": w_trans,
            "engine_w": w_engine, "slip_efficiency": m_eta_slip,
            "driveline_efficiency": m_eta_drl})
        mobility = _new(MobilityIndices)
        _set(mobility, "__dict__", {
            "p_x": m_p_x, "p_mu": m_p_mu, "max_traction_n": drive, "grip_traction_n": grip,
            "resistance_n": rolling + grade + drag})  # (TractionDemand.resistance_n)
        # -- the diagnostics, in Pipeline._cycle's order
        if est_diag is not None:
            diags.append(est_diag)
        deferred = _new(DeferredDiagnostic)
        deferred.name = "allocator"
        deferred.level = _SATURATED_LEVEL if short_of_demand else _BASELINE_LEVEL
        deferred._build = _alloc_diag
        deferred._args = (allocation, saturated.tobytes(), self._names, text)
        diags.append(deferred)
        if safe_state:
            level = STALE if not (wheel_fresh and demand_fresh) else ERROR
            diags.append(Diagnostic("safety_gate", level, "; ".join(reasons)))
        else:
            diags.append(_GATE_OK)
        out = _new(CycleOutput)
        _set(out, "__dict__", {
            "t_s": t_s, "estimate": estimate, "traction": traction, "allocation": allocation,
            "command": command, "balance": balance, "mobility": mobility,
            "consumption_per_km": per_km, "diagnostic_parts": tuple(diags)})
        return out


def _estimator_diagnostic(estimate: Estimate) -> Diagnostic:
    """The estimator's diagnostic of a cycle on a new estimate (Pipeline._cycle's)."""
    return (Diagnostic("estimator", WARN, "; ".join(estimate.warnings))
            if estimate.warnings else _ESTIMATOR_OK)
