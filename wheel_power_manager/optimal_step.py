"""The optimal pipeline's cycle after the estimate's intake in one kernel call
(optimal_kernels.optimal_step): the inverse dynamics, the optimal allocator's compiled SQP
cycle (``OptimalAllocator.allocate`` through native_path.run_native), the safety gate and
the power monitor.

Why: what is left of the cycle around the compiled SQP cycle (the problem record, the
allocator's output arrays, four kernel calls, their checks) cost as much as the SQP cycle's
own Python and more than the gate's and the monitor's work.  As baseline_step.py does for
the baselines, the pipeline takes it only when its allocator is exactly OptimalAllocator
(not a subclass, ``allocate`` not patched on the instance) with its compiled OSQP path open,
so what ``allocate`` does is known; the same numbers come out in the same order and the same
records are built.  What it does not handle goes the usual way:

- an input the kernel's types refuse, an inverse dynamics that declines, a problem that
  does not stage cleanly: None with nothing changed (only the allocator's staging block and
  the block's scratch row written, which the usual path writes again), and the pipeline
  takes its usual path, which decides and raises as it always did;
- an SQP cycle with another outcome than the usual one (a note, a fallback, the hold, a
  mobility mode): the gate is untouched, and the cycle finishes on the pipeline's own path
  with the allocator's step replaced by native_path.finish_rare on what the kernel left,
  which is what run_native does after the same call.

The call's overhead is kept down (each array argument costs ~0.1 µs of dispatch, a fresh
array ~0.5 µs): an estimate the pipeline's estimator made on the rows of its output array
(its OutputRing.made) goes in as that one array (optimal_kernels.optimal_step_rows, else
optimal_step with the arrays one by one); the cycle's output arrays are the rows of one
array of a small ring, handed out again only when nothing refers to them (reference counts,
as estimation.record.OutputRing does), so no record ever sees its arrays change.

test_pipeline_optimal compares it with pipelines that take every step's Python path,
record for record; test_pipeline_optimal_rows the packed call with the general one.
"""

from __future__ import annotations

import math
from sys import getrefcount
from typing import TYPE_CHECKING

import numpy as np

from .allocation.native_path import finish_rare, usual_message
from .allocation.qp import OptimalAllocator
from .core.dynamics import TractionDemand
from .core.efficiency import MobilityIndices, PowerBalance
from .core.types import (
    AllocationProblem,
    AllocationResult,
    AllocationStatus,
    Estimate,
    TorqueCommand,
)
from .core.vehicle import BoolArray, FloatArray
from .cycle_tail import demand_terms
from .diagnostics import ALLOCATION_LEVEL, ERROR, OK, STALE, WARN, DeferredDiagnostic, Diagnostic
from .diagnostics import allocator_diagnostic as _alloc_diag
from .errors import InputError
from .optimal_kernels import (
    FIX_MAX_DT,
    FIX_RAMP_DOWN,
    FIX_RAMP_UP,
    FIX_STEP_DT,
    N_OSTEP_FIXED,
    N_OSTEP_ROWS,
    N_OUT_ROWS,
    O_ACCEPT,
    OSTEP_OK,
    OSTEP_RARE,
    optimal_step,
    optimal_step_rows,
)
from .pipeline_kernels import ACCEPT_BAD_ESTIMATE, ACCEPT_BAD_SPEEDS, ACCEPT_FRESH
from .pipeline_types import CycleOutput
from .safety import GateSettings

if TYPE_CHECKING:
    from .pipeline import Pipeline

__all__ = ["OptimalStep", "optimal_step_for"]

_NO_SPEEDS = np.zeros(0)
_NO_FLAGS = np.zeros(0, dtype=bool)
_BOOL = np.dtype(np.bool_)
#: what Pipeline.step hands over with a new frame: its time, the estimate, the wheel speeds
Intake = tuple[float, Estimate, "FloatArray | None"]
_OPTIMAL = AllocationStatus.OPTIMAL
_OPTIMAL_LEVEL = ALLOCATION_LEVEL.get(_OPTIMAL, ERROR)
_GATE_OK = Diagnostic("safety_gate", OK, "torque enabled")
_ESTIMATOR_OK = Diagnostic("estimator", OK, "all wheels valid")
# core.types.new_record written out (see cycle_tail.py)
_new = object.__new__
_set = object.__setattr__
_UNSET = object()
#: a set of the cycle's output arrays: optimal_step_rows' ``outs``, its rows (torque, force,
#: slip, usable wheel speeds, command), the saturation flags and the fields of an
#: AllocationResult on them
_Outputs = tuple[FloatArray, tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray],
                 BoolArray, dict[str, object]]
#: the keys of the AllocationResult record made below, in its order
_RESULT_FIELDS = ("status", "torque_nm", "force_n", "slip", "total_force_n", "yaw_moment_nm",
                  "unallocated_force_n", "unallocated_yaw_moment_nm", "saturated",
                  "slip_loss_w", "driveline_loss_w", "slip_efficiency", "driveline_efficiency",
                  "solve_time_us", "iterations", "p_x", "p_mu", "message")


def _refs(s: _Outputs) -> int:
    """The reference counts of a set's arrays added up: each is at least what it is while
    only the ring holds the set, so the sum is that sum exactly when nothing else refers to
    any of them (no record, view or pipeline state)."""
    outs, rows, saturated, _ = s
    r0, r1, r2, r3, r4 = rows
    return (getrefcount(outs) + getrefcount(saturated) + getrefcount(r0) + getrefcount(r1)
            + getrefcount(r2) + getrefcount(r3) + getrefcount(r4))


def optimal_step_for(p: Pipeline) -> OptimalStep | None:
    """The one-call cycle for pipeline ``p``, or None when its allocator is not exactly
    OptimalAllocator with its compiled OSQP path."""
    a = p.allocator
    if type(a) is not OptimalAllocator or a._native is None:
        return None
    return OptimalStep(p)


class OptimalStep:
    """``Pipeline._cycle`` (after the intake) for a pipeline whose allocator is the
    optimal one on its compiled path: :meth:`run`.  Made once per pipeline; holds the
    constant inputs packed."""

    def __init__(self, p: Pipeline) -> None:
        a = p.allocator
        assert isinstance(a, OptimalAllocator)
        self._allocator = a
        mon = p._monitor
        # (constant but the last row, the kernel's scratch)
        block = np.zeros((N_OSTEP_ROWS, p._n))
        for i, row in enumerate((*p._problem_consts, p._f, *mon._wheel_consts)):
            block[i] = row
        self._block = block
        self._period = p._period
        self._gate_settings: GateSettings | None = None
        # (then the gate's settings, FIX_*, written when they change)
        fixed = np.zeros(N_OSTEP_FIXED)
        fixed[:FIX_STEP_DT] = (*p._vehicle_consts, mon._eta_src, float(mon._fuel), mon._g_e)
        self._fixed = fixed
        self._n = p._n
        self._shape = (p._n,)
        self._names = p.vehicle.wheel_names
        #: the estimator whose output arrays (its OutputRing.made) go in as one
        self._estimator = p.estimator
        #: cycle_tail.demand_terms of the demand _terms_of (kept: its identity is checked)
        self._terms_of: object = _UNSET
        self._terms = demand_terms(None)
        #: the output arrays, reused once nothing refers to them (np.empty costs ~0.5 µs in a
        #: replay's cycle, and each array argument of the call ~0.1 µs)
        self._sets = [self._new_set() for _ in range(4)]
        #: (iterations, OSQP iterations) as the kernel gives them → iterations, message
        self._counts: dict[tuple[float, float], tuple[int, str]] = {}
        self._free = _refs(self._sets[0])
        self._next = 0

    def __getstate__(self) -> dict[str, object]:
        # A copy (deepcopy, pickle) would unlink the rows from their array: new sets then.
        return {k: v for k, v in self.__dict__.items() if k not in ("_sets", "_free")}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._sets = [self._new_set() for _ in range(4)]
        self._free = _refs(self._sets[0])
        self._next = 0

    def _new_set(self) -> _Outputs:
        outs = np.empty((N_OUT_ROWS, self._n))
        rows = (outs[0], outs[1], outs[2], outs[3], outs[4])
        saturated = np.empty(self._n, _BOOL)
        # an OPTIMAL AllocationResult's fields on them, in its order, the numbers to be set
        template = dict.fromkeys(_RESULT_FIELDS)
        template.update({"status": _OPTIMAL, "torque_nm": rows[0], "force_n": rows[1],
                         "slip": rows[2], "saturated": saturated})
        return outs, rows, saturated, template

    def usable(self, allocator: object) -> bool:
        """Whether ``allocator`` is the one this was made for, nothing patched on it, its
        compiled path there and open (a closed one: the usual path raises)."""
        if allocator is not self._allocator or "allocate" in allocator.__dict__:
            return False
        native = self._allocator._native
        return native is not None and native.is_open

    def run(self, p: Pipeline, t_s: float, diags: list[Diagnostic | DeferredDiagnostic],
            intake: Intake | None = None) -> CycleOutput | None:
        """The output of ``p._cycle(t_s, diags, None)``, or None with nothing changed.

        With ``intake`` (a new frame's time, the estimator's estimate and the frame's wheel
        speeds), first what ``Pipeline.step`` does with them (``_accept_fast``, or the
        conversion of ``_accept_estimate``), raising as it does; then None means that the
        intake is done and the cycle still to run."""
        speeds = p._wheel_speed
        if speeds is not None and speeds.shape != self._shape:
            if intake is not None:
                self._intake(p, intake)
            return None  # (run_native and the gate decide)
        if intake is None:
            estimate = p._estimate
            if estimate is None:
                estimate = p._prior
            new_speeds = _NO_SPEEDS
            valid = _NO_FLAGS
            rx_t = math.nan
        else:
            rx_t, estimate, given = intake
            new_speeds = _NO_SPEEDS if given is None else given
            valid = estimate.wheel_valid
        demand_fresh = (t_s - p._demand_rx_t_s) <= p._stale_demand_s
        d = p._demand
        if d is not self._terms_of:  # (a demand holds for cycles: read once; it is frozen)
            self._terms = demand_terms(d)
            self._terms_of = d
        (accel, yaw_acc, has_yaw, force_n, has_force, force, force_yaw,
         force_yaw_raw) = self._terms
        g = p.gate
        st = g.settings
        fixed = self._fixed
        if st is not self._gate_settings:  # (the dt of the gate's step_up_view(period))
            self._gate_settings = st
            fixed[FIX_STEP_DT] = min(max(self._period, 0.0), st.max_dt_s)
            fixed[FIX_MAX_DT] = st.max_dt_s
            fixed[FIX_RAMP_UP] = st.ramp_up_time_s
            fixed[FIX_RAMP_DOWN] = st.ramp_down_time_s
        last_t = g._last_t_s
        a = self._allocator
        native = a._native
        assert native is not None
        # output arrays nothing else refers to (the next set of the ring, else a new one)
        k = self._next
        sets = self._sets
        self._next = k + 1 if k + 1 < len(sets) else 0
        arrays = sets[k]
        if _refs(arrays) != self._free:
            arrays = sets[k] = self._new_set()
        outs, (torque, force_out, slip_out, usable, command_nm), saturated, template = arrays
        e = estimate
        # an estimate the estimator made on the rows of one array: that array for them
        made = self._estimator._ring.made if p.estimator is self._estimator else None
        rows = made[1] if made is not None and made[0] is e else None
        packed = rows is not None
        try:
            if rows is not None:
                v = optimal_step_rows(
                    self._block, fixed, rows, valid, g._last, g._limits,
                    _NO_SPEEDS if speeds is None else speeds, new_speeds, outs, saturated,
                    a._inp, a._work, a._vec, native.pointers, e.speed_mps, accel,
                    e.grade_rad, yaw_acc, force, force_yaw, rx_t, p._wheel_rx_t_s,
                    p._stale_wheel_s, t_s, math.nan if last_t is None else last_t,
                    has_force, has_yaw, speeds is not None, intake is not None,
                    new_speeds is not _NO_SPEEDS, demand_fresh, g._estop, a._warm)
            else:
                v = optimal_step(
                    self._block, fixed, e.speed_mps, accel, e.grade_rad, yaw_acc,
                    has_force, force, force_yaw, has_yaw, e.normal_load_n, e.friction_peak,
                    e.rolling_radius_m, e.slip, g._last, speeds is not None,
                    _NO_SPEEDS if speeds is None else speeds, intake is not None, valid,
                    new_speeds is not _NO_SPEEDS, new_speeds, usable, rx_t,
                    p._wheel_rx_t_s, p._stale_wheel_s, demand_fresh, g._estop, g._limits,
                    t_s, math.nan if last_t is None else last_t, fixed[FIX_STEP_DT],
                    st.max_dt_s, st.ramp_up_time_s, st.ramp_down_time_s, a._inp, a._warm,
                    a._work, a._vec, native.pointers, torque, saturated, force_out,
                    slip_out)
        except (TypeError, ValueError):  # the dispatch refused the types: nothing ran
            if intake is None:
                return None
            self._intake(p, intake)  # the intake's own way, then the cycle without it
            return self.run(p, t_s, diags)
        if intake is not None:  # (as Pipeline._accept_fast leaves the state)
            accepted = v[O_ACCEPT]
            if accepted == ACCEPT_BAD_ESTIMATE:
                raise InputError(f"estimate: per-wheel arrays must have {self._n} values")
            p._estimate = estimate
            p._new_estimate = True
            if accepted == ACCEPT_FRESH:
                p._wheel_rx_t_s = rx_t
                p._wheel_speed = usable
            elif accepted == ACCEPT_BAD_SPEEDS:
                raise InputError(f"{new_speeds.shape} wheel speeds for {self._n} wheels")
        wheel_fresh = v[O_ACCEPT + 1] == 1.0
        stale_or_stop = (not wheel_fresh) or (not demand_fresh) or g._estop
        code = v[0]
        if code != OSTEP_OK and code != OSTEP_RARE:
            return None
        # -- the inverse dynamics' record, as traction_record makes it
        rolling, grade, drag = v[5], v[4], v[6]
        traction = _new(TractionDemand)
        if has_force:
            # (float(traction.total_force_n) and its yaw moment, as Pipeline._allocate
            # takes them; the record keeps the demand's own values)
            assert force_n is not None
            _set(traction, "__dict__", {
                "total_force_n": force_n, "inertia_force_n": force_n - (rolling + grade + drag),
                "grade_force_n": grade, "rolling_resistance_n": rolling, "air_drag_n": drag,
                "yaw_moment_nm": force_yaw_raw})
        else:
            _set(traction, "__dict__", {
                "total_force_n": v[2], "inertia_force_n": v[3], "grade_force_n": grade,
                "rolling_resistance_n": rolling, "air_drag_n": drag, "yaw_moment_nm": v[7]})
        if code == OSTEP_RARE:
            # the SQP cycle ran to a rare outcome (the gate untouched): the pipeline's own
            # path with run_native's finish on what the kernel left in place of allocate
            outputs = (torque, saturated, force_out, slip_out)

            def finish(problem: AllocationProblem) -> AllocationResult:
                return finish_rare(a, problem, outputs)

            return p._cycle(t_s, diags, traction, finish)
        (_, _, _, _, _, _, _, _, _, it, osqp_it, solve_s, total, yaw, unalloc, yaw_miss,
         slip_loss, drl_loss, eta_slip, eta_drl, p_x, p_mu, n_bad, w_in, w_slip, w_roll,
         w_out, w_drl, w_trans, w_engine, m_eta_slip, m_eta_drl, m_p_x, m_p_mu, drive, grip,
         per_km, _, _) = v
        # -- the allocator's and the gate's state, as run_native and SafetyGate.apply leave it
        a._warm = True
        # (max(last_t, t_s): t_s only when larger; both finite)
        g._last_t_s = t_s if last_t is None or t_s > last_t else last_t
        # -- the records, as the steps make them
        counts = self._counts.get((it, osqp_it))
        if counts is None:  # (the message of these counts, made once)
            iterations, osqp_iters = int(it), int(osqp_it)
            counts = self._counts[(it, osqp_it)] = (
                iterations, usual_message(iterations, osqp_iters))
        iterations, message = counts
        allocation = _new(AllocationResult)
        # (the set's fields with the scalars set: an 18-entry dict literal costs more)
        r = template.copy()
        r["total_force_n"] = total
        r["yaw_moment_nm"] = yaw
        r["unallocated_force_n"] = unalloc
        r["unallocated_yaw_moment_nm"] = yaw_miss
        r["slip_loss_w"] = slip_loss
        r["driveline_loss_w"] = drl_loss
        r["slip_efficiency"] = eta_slip
        r["driveline_efficiency"] = eta_drl
        r["solve_time_us"] = 1e6 * solve_s
        r["iterations"] = iterations
        r["p_x"] = p_x
        r["p_mu"] = p_mu
        r["message"] = message
        _set(allocation, "__dict__", r)
        safe_state = stale_or_stop or n_bad > 0.0
        reasons: tuple[str, ...] = ()
        if safe_state:
            reasons = g._reasons(torque, torque, False, int(n_bad), wheel_fresh, demand_fresh)
        command = _new(TorqueCommand)
        # (the kernel's copy of the gate's torque on the packed call)
        _set(command, "__dict__", {"t_s": float(t_s),
                                   "torque_nm": command_nm if packed else g._last.copy(),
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
        if p._new_estimate:
            p._new_estimate = False
            diags.append(Diagnostic("estimator", WARN, "; ".join(estimate.warnings))
                         if estimate.warnings else _ESTIMATOR_OK)
        deferred = _new(DeferredDiagnostic)
        deferred.name = "allocator"
        deferred.level = _OPTIMAL_LEVEL
        deferred._build = _alloc_diag
        deferred._args = (allocation, saturated.tobytes(), self._names, p._saturated_text)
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

    @staticmethod
    def _intake(p: Pipeline, intake: Intake) -> None:
        """Pipeline.step's intake of a new frame's estimate, its own way."""
        rx_t, estimate, speeds = intake
        if not p._accept_fast(rx_t, estimate, speeds, False)[0]:
            p._accept_estimate(rx_t, estimate, speeds)
