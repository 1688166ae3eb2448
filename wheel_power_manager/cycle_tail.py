"""The control cycle's fast forms (pipeline.py) of steps that were separate calls: the
inverse dynamics in one kernel call, and the safety gate with the power monitor behind it
in one (pipeline_kernels.tail_kernel).

Each does what the step it replaces does, the same numbers in the same order, for the
usual case (float64 arrays of the right length), and answers None, having changed nothing,
for anything else: the pipeline then takes the step's own Python path
(``Pipeline._traction``, ``SafetyGate.apply`` and ``CycleMonitor.evaluate``), which decides
and raises as it always did.  test_pipeline_fast compares the two paths record for record.
"""

from __future__ import annotations

import math

import numpy as np

from .core.dynamics import TractionDemand, cycle_traction
from .core.efficiency import MobilityIndices, PowerBalance
from .core.types import (
    AllocationResult,
    AllocationStatus,
    Demand,
    Estimate,
    TorqueCommand,
    new_record,
)
from .core.vehicle import FloatArray, VehicleParams
from .monitor import CycleMonitor
from .pipeline_kernels import tail_kernel, traction_terms
from .safety import SafetyGate

#: stands in for the wheel speeds when none are known (the kernel does not read it then)
_NO_SPEEDS = np.zeros(0)
# core.types.new_record written out at each record below (the call alone is a fifth of a
# record's cost, and the cycle makes half a dozen)
_new = object.__new__
_set = object.__setattr__

TailResult = tuple[TorqueCommand, PowerBalance, MobilityIndices, float]


def traction_fast(rolling_resistance: FloatArray, vehicle_consts: FloatArray,
                  demand: Demand | None, estimate: Estimate) -> TractionDemand | None:
    """``Pipeline._traction`` (core.dynamics.cycle_traction, then the demanded force where
    there is one) in one kernel call; None where the kernel declines (an input not finite
    or not a float).  ``vehicle_consts``: pipeline_kernels.traction_terms'."""
    d = demand
    try:
        terms = traction_terms(rolling_resistance, estimate.normal_load_n, estimate.speed_mps,
                               d.accel_x_mps2 if d is not None else 0.0, estimate.grade_rad,
                               d.yaw_accel_radps2 if d is not None else 0.0, vehicle_consts)
    except TypeError:
        return None
    return traction_record(d, terms, 0)


def traction_record(demand: Demand | None, v: tuple[float, ...], i: int
                    ) -> TractionDemand | None:
    """The TractionDemand of ``Pipeline._traction`` from pipeline_kernels.traction_terms'
    values ``v[i:i + 7]`` (None when it declined), with the demanded force where there
    is one."""
    if v[i] != 1.0:
        return None
    grade = v[i + 3]
    rolling = v[i + 4]
    drag = v[i + 5]
    d = demand
    traction = _new(TractionDemand)
    if d is not None and d.force_n is not None:
        yaw = d.yaw_moment_nm if d.yaw_moment_nm is not None else 0.0
        # (F_ψ added up as TractionDemand.resistance_n does)
        _set(traction, "__dict__", {
            "total_force_n": d.force_n, "inertia_force_n": d.force_n - (rolling + grade + drag),
            "grade_force_n": grade, "rolling_resistance_n": rolling, "air_drag_n": drag,
            "yaw_moment_nm": yaw})
    else:
        _set(traction, "__dict__", {
            "total_force_n": v[i + 1], "inertia_force_n": v[i + 2], "grade_force_n": grade,
            "rolling_resistance_n": rolling, "air_drag_n": drag, "yaw_moment_nm": v[i + 6]})
    return traction


def traction_python(vehicle: VehicleParams, rolling_resistance: FloatArray,
                    demand: Demand | None, estimate: Estimate) -> TractionDemand:
    """``Pipeline._traction``'s Python path: core.dynamics.cycle_traction, then the demanded
    force where there is one (raises where the inputs are bad)."""
    d = demand
    accel = d.accel_x_mps2 if d is not None else 0.0
    yaw_acc = d.yaw_accel_radps2 if d is not None else 0.0
    # A wheel without a finite load estimate carries no rolling resistance.
    traction = cycle_traction(vehicle, rolling_resistance, estimate.normal_load_n,
                              estimate.speed_mps, accel, estimate.grade_rad, yaw_acc)
    if d is not None and d.force_n is not None:
        yaw = d.yaw_moment_nm if d.yaw_moment_nm is not None else 0.0
        traction = new_record(TractionDemand, {
            "total_force_n": d.force_n, "inertia_force_n": d.force_n - traction.resistance_n,
            "grade_force_n": traction.grade_force_n,
            "rolling_resistance_n": traction.rolling_resistance_n,
            "air_drag_n": traction.air_drag_n, "yaw_moment_nm": yaw})
    return traction


def failed_allocation(n_wheels: int, total_force_n: float, message: str) -> AllocationResult:
    """The pipeline's result when its allocator raised: zeros (the gate ramps down), the
    whole demand unallocated, ``message`` saying why."""
    n = n_wheels
    zeros = np.zeros(n)
    return AllocationResult(
        status=AllocationStatus.FALLBACK, torque_nm=zeros, force_n=zeros, slip=zeros,
        total_force_n=0.0, yaw_moment_nm=0.0,
        unallocated_force_n=total_force_n, unallocated_yaw_moment_nm=0.0,
        saturated=np.zeros(n, dtype=bool), slip_loss_w=0.0, driveline_loss_w=0.0,
        slip_efficiency=1.0, driveline_efficiency=1.0, solve_time_us=0.0,
        iterations=0, p_x=float("nan"), p_mu=float("nan"), message=message)


class CycleTail:
    """``SafetyGate.apply`` then ``CycleMonitor.evaluate`` on the command, in one kernel
    call, for one pipeline's monitor and a gate for as many wheels (it reads and advances
    the gate's state as ``apply`` does)."""

    def __init__(self, monitor: CycleMonitor, n_wheels: int) -> None:
        # The monitor's constants (fixed when it is made)
        self._monitor_consts = (monitor._wheel_consts, monitor._eta_src, monitor._fuel,
                                monitor._g_e)
        self._shape = (n_wheels,)

    def run(self, g: SafetyGate, t_s: float, torque_nm: FloatArray,
            wheel_speed_radps: FloatArray | None, estimate: Estimate, resistance_n: float,
            wheel_fresh: bool, demand_fresh: bool) -> TailResult | None:
        """The command, balance, mobility and consumption of ``g.apply(t_s, torque_nm,
        ...)`` and ``monitor.evaluate(estimate, command.torque_nm, resistance_n,
        g.max_torque_view)``; None, with nothing changed, unless ``torque_nm`` is an
        array of one value per wheel and every array is float64."""
        if type(torque_nm) is not np.ndarray or torque_nm.shape != self._shape:
            return None  # apply's path: conversion, or zeros and a reason for the shape
        wheel_consts, eta_src, fuel, g_e = self._monitor_consts
        st = g.settings
        stale_or_stop = (not wheel_fresh) or (not demand_fresh) or g._estop
        last_t = g._last_t_s
        finite_t = math.isfinite(t_s)
        if last_t is None or not finite_t:
            dt = st.max_dt_s
        else:
            # Time going backwards or repeating: no time has passed (SafetyGate.apply).
            dt = min(max(t_s - last_t, 0.0), st.max_dt_s)
        has_speeds = wheel_speed_radps is not None
        speeds = _NO_SPEEDS if wheel_speed_radps is None else wheel_speed_radps
        if has_speeds and speeds.shape != self._shape:
            return None  # apply raises for it
        resistance = float(resistance_n)
        try:
            (n_bad, p_in, p_slip, p_roll, p_out, p_drl, p_trans, p_engine, eta_slip, eta_drl,
             p_x, p_mu, drive, grip, per_km) = tail_kernel(
                torque_nm, stale_or_stop, speeds, has_speeds, g._limits, g._last, dt,
                st.ramp_up_time_s, st.ramp_down_time_s, estimate.rolling_radius_m,
                estimate.slip, estimate.normal_load_n, estimate.friction_peak,
                wheel_consts, float(estimate.speed_mps), resistance, eta_src, fuel, g_e)
        except TypeError:  # the dispatch refused the types: nothing ran
            return None
        if finite_t:
            g._last_t_s = t_s if last_t is None else max(last_t, t_s)
        safe_state = stale_or_stop or n_bad > 0.0
        reasons: tuple[str, ...] = ()
        if safe_state:
            reasons = g._reasons(torque_nm, torque_nm, False, int(n_bad), wheel_fresh,
                                 demand_fresh)
        command = _new(TorqueCommand)
        _set(command, "__dict__", {"t_s": float(t_s), "torque_nm": g._last.copy(),
                                   "safe_state": safe_state, "reasons": reasons})
        balance = _new(PowerBalance)
        _set(balance, "__dict__", {
            "wheel_input_w": p_in, "slip_loss_w": p_slip, "rolling_loss_w": p_roll,
            "output_w": p_out, "driveline_loss_w": p_drl, "transmission_loss_w": p_trans,
            "engine_w": p_engine, "slip_efficiency": eta_slip, "driveline_efficiency": eta_drl})
        mobility = _new(MobilityIndices)
        _set(mobility, "__dict__", {
            "p_x": p_x, "p_mu": p_mu, "max_traction_n": drive, "grip_traction_n": grip,
            "resistance_n": resistance})
        return command, balance, mobility, per_km


def demand_terms(d: Demand | None) -> tuple[float, float, bool, float | None, bool, float,
                                              float, float]:
    """The demand as the fused cycles (baseline_step.py, optimal_step.py) read it, the way
    Pipeline._traction and Pipeline._allocate read it: (acceleration, yaw acceleration,
    whether the problem gets a yaw moment, the demanded force or None, whether there is one,
    that force as a float (0 without), the yaw moment that goes with it as a float, and as
    the demand holds it (the record keeps that))."""
    if d is None:
        return 0.0, 0.0, False, None, False, 0.0, 0.0, 0.0
    yaw_acc = d.yaw_accel_radps2
    force_n = d.force_n
    yaw_nm = d.yaw_moment_nm
    # (Pipeline._allocate: the yaw moment goes into the problem)
    has_yaw = yaw_nm is not None or yaw_acc != 0.0
    if force_n is None:
        return d.accel_x_mps2, yaw_acc, has_yaw, None, False, 0.0, 0.0, 0.0
    # the demand's yaw moment where it gives the force (the record keeps it as it is)
    force_yaw_raw = yaw_nm if yaw_nm is not None else 0.0
    return (d.accel_x_mps2, yaw_acc, has_yaw, force_n, True, float(force_n),
            float(force_yaw_raw), force_yaw_raw)
