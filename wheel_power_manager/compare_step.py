"""A baseline pipeline as one of the replay's comparison strategies: the split deployment's
``supply_estimate(rx_t_s, estimate, speeds)`` then ``step(t_s, None, demand)``, on the
estimate the recorded strategy's pipeline made (open loop), in one kernel call
(pipeline_kernels.compare_cycle: the intake with baseline_step.py's cycle), and the cycle's
records (CycleOutput and the rest) made only when somebody reads them (:class:`LazyCycle`,
pipeline_types.CycleOutputs).

Why: a replay runs a comparison strategy every cycle, but what it needs of it is a handful
of numbers (the energy meter's, cycles.csv's engine power); the records and the two calls
cost more than the allocation itself.  The numbers are the kernel's, the records are made
from them by BaselineStep._build, the code that makes the usual path's, so they are the
same record for record.  Where the two calls would not both take the fast paths (anything
the kernels refuse or decline), :meth:`ComparisonStep.compare` answers None with nothing
changed and the caller makes them.  test_replay_compare compares it with them and with the
Python path.  An estimate its estimator made on the rows of one array (the estimator's
OutputRing.made, estimation.record.NEWEST) goes in as that array
(pipeline_kernels.compare_cycle_rows: three array arguments fewer).
"""

from __future__ import annotations

import math
from math import isfinite
from sys import getrefcount
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .baseline_step import BaselineStep, _estimator_diagnostic, _Raw
from .core.types import AllocationStatus, Demand, Estimate
from .core.vehicle import FloatArray
from .cycle_tail import demand_terms
from .diagnostics import DeferredDiagnostic, Diagnostic
from .estimation.record import NEWEST as _NEWEST
from .pipeline_kernels import (
    ACCEPT_FRESH,
    BSTEP_OK,
    C_COMMAND,
    C_FORCE,
    C_SATURATED,
    C_SLIP,
    C_TORQUE,
    FIX_MAX_DT,
    FIX_RAMP_DOWN,
    FIX_RAMP_UP,
    FIX_STEP_DT,
    N_BSTEP_ROWS,
    N_CYCLE_ROWS,
    N_CYCLE_VALUES,
    N_FIXED,
    N_WS_ROWS,
    R_ACCEPT,
    R_BAD,
    R_CODE,
    R_SHORT,
    R_WHEEL_FRESH,
    WS_FIXED,
    WS_SPEEDS,
    compare_cycle,
    compare_cycle_rows,
)
from .pipeline_types import CycleOutput
from .safety import GateSettings

if TYPE_CHECKING:
    from .pipeline import Pipeline

__all__ = ["ComparisonStep", "LazyCycle", "comparison_step_for"]

_NO_SPEEDS = np.zeros(0)
_BASELINE = AllocationStatus.BASELINE
_SATURATED = AllocationStatus.SATURATED
_new_tuple = tuple.__new__
#: sys.getrefcount of a ring array nothing else refers to (the ring's list, its speeds
#: view's base, the local name, the call's argument), and of that view (its list, the local
#: name, the argument); np.empty costs ~1 µs in a replay's cycle, the check a tenth of it
_RING_FREE = 4
_VIEW_FREE = 3
_NAN = math.nan
_UNSET = object()
#: compare_cycle's answer where its dispatch refused the types
_DECLINED = (_NAN,) * 14


def comparison_step_for(p: Pipeline) -> ComparisonStep | None:
    """The comparison cycle of pipeline ``p``, or None when it has no baseline one-call cycle
    (pipeline.baseline_step_for)."""
    base = p._baseline_step
    return None if base is None else ComparisonStep(base, p)


class ComparisonStep:
    """:meth:`compare` for the pipeline whose BaselineStep is ``base``.  Made once per
    pipeline; holds compare_cycle's constants packed."""

    def __init__(self, base: BaselineStep, p: Pipeline) -> None:
        self._base = base
        self._allocator = base._allocator
        self._work = base._work
        self._n = n = p._n
        self._period = p._period
        #: compare_cycle's workspace: baseline_step's block and fixed values, the values of
        #: the pipeline's wheel speeds as last seen (_prev, the pipeline's _wheel_speed then)
        ws = np.zeros((N_WS_ROWS, max(n, N_FIXED)))
        ws[:N_BSTEP_ROWS, :n] = base._block
        ws[WS_FIXED, :len(base._fixed)] = base._fixed
        ws[WS_FIXED, len(base._fixed):N_FIXED] = (base._residual_n, p._stale_wheel_s,
                                                  0.0, 0.0, 0.0, 0.0)
        self._ws = ws
        self._gate_settings: GateSettings | None = None
        self._prev: FloatArray | None = None
        #: cycle_tail.demand_terms of the demand _terms_of (kept: its identity is checked)
        self._terms_of: object = _UNSET
        self._terms = demand_terms(None)
        #: the size of compare_cycle's output array, and a few of them for reuse
        self._cyc_size = N_CYCLE_ROWS * n + N_CYCLE_VALUES
        self._ring = [np.empty(self._cyc_size) for _ in range(3)]
        #: their first n values (the wheel speeds the cycle takes), the view made once
        self._views = [c[:n] for c in self._ring]
        self._ring_next = 0
        self._succ = (1, 2, 0)  # (the next slot of the ring)

    def compare(self, p: Pipeline, t_s: float, rx_t_s: float, estimate: Estimate,
                wheel_speed_radps: FloatArray | None, demand: Demand | None, slot: float
                ) -> LazyCycle | None:
        """``p.supply_estimate(rx_t_s, estimate, wheel_speed_radps)`` then ``p.step(t_s,
        None, demand)`` (the replay's open-loop comparison strategies) in one kernel call
        (pipeline_kernels.compare_cycle), the cycle's records made only when read
        (:meth:`LazyCycle.output`); ``slot``: the strategy's index in the replay's books
        (:attr:`LazyCycle.books`).  None, with nothing changed (but scratch), where the two
        calls would not both take the fast paths (the fast paths off, another allocator, a
        time not finite, an estimate or speeds the kernels refuse or decline): the caller
        then makes the two calls, which decide and raise as they always did."""
        a = p.allocator
        if not (p._fast_paths and p._baseline_step is self._base and a is self._allocator
                and "allocate" not in a.__dict__ and isfinite(rx_t_s) and isfinite(t_s)):
            return None
        # step's first part, Pipeline._take_inputs (undone below where the cycle declines:
        # supply_estimate could raise before step takes anything)
        last_in = p._last_t_s
        taken = None
        diags: list[Diagnostic | DeferredDiagnostic]
        if last_in is None or t_s >= last_in:  # (no warning: its usual cases written out)
            if demand is None:
                diags = []
                p._last_t_s = t_s
            elif (demand.force_n is None and demand.yaw_moment_nm is None
                  and isfinite(demand.accel_x_mps2) and isfinite(demand.yaw_accel_radps2)):
                taken = (p._demand, p._demand_rx_t_s)
                diags = []
                p._last_t_s = t_s
                p._demand = demand  # (Pipeline._take_demand: a finite acceleration demand)
                p._demand_rx_t_s = t_s
            else:
                taken = (p._demand, p._demand_rx_t_s)
                diags = p._take_inputs(t_s, demand)
        else:
            taken = (p._demand, p._demand_rx_t_s)
            diags = p._take_inputs(t_s, demand)
        d = p._demand
        if d is not self._terms_of:  # (a demand holds for cycles: read once)
            self._terms = demand_terms(d)
            self._terms_of = d
        terms = self._terms
        accel, yaw_acc, has_yaw, _, has_force, force, force_yaw, _ = terms
        demand_fresh = (t_s - p._demand_rx_t_s) <= p._stale_demand_s
        g = p.gate
        if g.settings is not self._gate_settings:
            self._take_gate_settings(g.settings)
        last_t = g._last_t_s
        prev = p._wheel_speed
        if prev is not self._prev and prev is not None:
            # (set by the usual path: its values into the kernel's row, once)
            self._ws[WS_SPEEDS, :self._n] = prev
            self._prev = prev
        e = estimate
        # an output array nothing else refers to (_take_cycle written out)
        k = self._ring_next
        ring = self._ring
        self._ring_next = self._succ[k]
        cyc = ring[k]
        speeds = self._views[k]
        if (getrefcount(cyc) != _RING_FREE or getrefcount(speeds) != _VIEW_FREE
                or speeds.base is not cyc):  # (a copy of this would hold unlinked ones)
            cyc = ring[k] = np.empty(self._cyc_size)
            speeds = self._views[k] = cyc[:self._n]
        made = _NEWEST[0]
        try:
            if made is not None and made[0] is e:  # (an estimator's rows: one argument)
                r = compare_cycle_rows(
                    self._ws, self._work, g._last, g._limits, made[1], e.wheel_valid,
                    wheel_speed_radps is not None,
                    _NO_SPEEDS if wheel_speed_radps is None else wheel_speed_radps,
                    prev is not None, cyc, slot, e.speed_mps, accel, e.grade_rad, yaw_acc,
                    has_force, force, force_yaw, has_yaw, t_s, rx_t_s, p._wheel_rx_t_s,
                    demand_fresh, g._estop, _NAN if last_t is None else last_t)
            else:
                r = compare_cycle(
                    self._ws, self._work, g._last, g._limits, e.slip, e.normal_load_n,
                    e.rolling_radius_m, e.friction_peak, e.wheel_valid,
                    wheel_speed_radps is not None,
                    _NO_SPEEDS if wheel_speed_radps is None else wheel_speed_radps,
                    prev is not None, cyc, slot, e.speed_mps, accel, e.grade_rad, yaw_acc,
                    has_force, force, force_yaw, has_yaw, t_s, rx_t_s, p._wheel_rx_t_s,
                    demand_fresh, g._estop, _NAN if last_t is None else last_t)
        except TypeError:  # the dispatch refused the types: nothing ran
            r = _DECLINED
        if r[R_CODE] != BSTEP_OK:
            p._last_t_s = last_in
            if taken is not None:
                p._demand, p._demand_rx_t_s = taken
            return None
        # -- the state supply_estimate and step leave (the estimator's diagnostic, which the
        # intake flags and the cycle reports, goes with the records)
        p._estimate = e
        p._new_estimate = False
        if r[R_ACCEPT] == ACCEPT_FRESH:  # (the kernel's WS_SPEEDS row holds them too)
            p._wheel_rx_t_s = rx_t_s
            p._wheel_speed = self._prev = speeds
        # (max(last_t, t_s): t_s only when larger; both finite)
        g._last_t_s = t_s if last_t is None or t_s > last_t else last_t
        if r[R_WHEEL_FRESH] != 0.0 and demand_fresh and not g._estop and r[R_BAD] == 0.0:
            return _new_tuple(LazyCycle, (r[:R_CODE], r,
                                          _BASELINE if r[R_SHORT] == 0.0 else _SATURATED,
                                          False, e, self, p._saturated_text, diags, t_s,
                                          True, demand_fresh, terms, (), cyc))
        wheel_fresh = r[R_WHEEL_FRESH] != 0.0  # the safe state (the gate's reasons now)
        n = self._n
        torque = cyc[C_TORQUE * n:(C_TORQUE + 1) * n]
        reasons = g._reasons(torque, torque, False, int(r[R_BAD]), wheel_fresh, demand_fresh)
        return _new_tuple(LazyCycle, (r[:R_CODE], r,
                                      _BASELINE if r[R_SHORT] == 0.0 else _SATURATED, True,
                                      e, self, p._saturated_text, diags, t_s, wheel_fresh,
                                      demand_fresh, terms, reasons, cyc))

    def _take_gate_settings(self, st: GateSettings) -> None:
        """The gate's settings into compare_cycle's fixed values (the dt of the gate's
        step_up_view(period) as BaselineStep reckons it)."""
        self._gate_settings = st
        f = self._ws[WS_FIXED]
        f[FIX_STEP_DT] = min(max(self._period, 0.0), st.max_dt_s)
        f[FIX_MAX_DT] = st.max_dt_s
        f[FIX_RAMP_UP] = st.ramp_up_time_s
        f[FIX_RAMP_DOWN] = st.ramp_down_time_s

    def output(self, c: LazyCycle) -> CycleOutput:
        """The CycleOutput of the cycle ``c``: the records the pipeline's step would have
        made (BaselineStep._build, on the numbers of BaselineStep._compute)."""
        return self._base._build(c.text, self._lazy_raw(c), list(c.diags),
                                 _estimator_diagnostic(c.estimate))

    def _lazy_raw(self, c: LazyCycle) -> _Raw:
        """BaselineStep._compute's numbers of a cycle :meth:`compare` ran."""
        cyc = c.cycle
        _, _, has_yaw, force_n, has_force, force, force_yaw, force_yaw_raw = c.demand
        n = self._n
        v = tuple(cyc[N_CYCLE_ROWS * n:N_CYCLE_ROWS * n + N_CYCLE_VALUES].tolist())
        # (the rows as arrays of their own, as the usual path makes them)
        rows = [cyc[i * n:(i + 1) * n].copy() for i in range(N_CYCLE_ROWS)]
        r = c.answer
        return (c.t_s, c.estimate, c.wheel_fresh, c.demand_fresh,
                (has_yaw, force_n, has_force, force_yaw, force_yaw_raw),
                force if has_force else v[2], v, r[8], r[R_SHORT] != 0.0,
                (rows[C_FORCE], rows[C_SLIP], rows[C_TORQUE], rows[C_SATURATED] != 0.0),
                rows[C_COMMAND], c.reasons, c.safe_state)


class LazyCycle(NamedTuple):
    """A comparison strategy's cycle (:meth:`ComparisonStep.compare`) whose records are made
    when asked for (:meth:`output`; pipeline_types.CycleOutputs keeps what it made); the
    replay's books read what they need from it directly (:attr:`books`, :attr:`status`,
    :attr:`safe_state`, :attr:`engine_w`).  (A tuple: made in one call.)"""

    #: (slot, speed, engine, wheel input, output, slip loss, driveline loss, rolling loss,
    #: unallocated force): the numbers of the replay engine's kernel input slot
    books: tuple[float, ...]
    #: pipeline_kernels.compare_cycle's answer (its first nine values: :attr:`books`)
    answer: tuple[float, ...]
    #: the allocation's status and the command's safe state
    status: AllocationStatus
    safe_state: bool
    estimate: Estimate
    step: ComparisonStep
    #: the pipeline's saturation texts, the diagnostics of the cycle's intake
    text: dict[bytes, str]
    diags: list[Diagnostic | DeferredDiagnostic]
    t_s: float
    wheel_fresh: bool
    demand_fresh: bool
    #: cycle_tail.demand_terms of the demand the cycle ran on
    demand: tuple[float, float, bool, float | None, bool, float, float, float]
    #: the gate's reasons of a safe state
    reasons: tuple[str, ...]
    #: compare_cycle's output array
    cycle: FloatArray

    @property
    def engine_w(self) -> float:
        """The power balance's engine power (CycleOutput.balance.engine_w)."""
        return self.answer[2]

    def output(self) -> CycleOutput:
        """The cycle's CycleOutput: the records the pipeline's step would have made."""
        return self.step.output(self)
