"""The optimal pipeline's cycle after the estimate's intake in one compiled call
(:func:`optimal_step`, used by optimal_step.py): the inverse dynamics, the optimal
allocator's compiled SQP cycle (allocation.native_kernels.native_cycle, OSQP's C API
included) and the safety gate with the power monitor behind it (pipeline_kernels
.tail_kernel), the calls the pipeline makes one by one, in their order, on the same
numbers.

Why: the kernel calls and the Python between them (the problem record, the allocator's
output arrays and checks, the gate's and the monitor's calls) cost more than the work
inside them on 8 wheels; each array argument of a call costs ~0.1 µs, so the pipeline's
constant arrays come in one block (as pipeline_kernels.baseline_step's), and
:func:`optimal_step_rows` takes the estimate's arrays as the estimator's one output array,
the outputs as the rows of one array and the gate's settings with the constants.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .allocation.native_kernels import N_OUT, OUT_DONE, OUT_USUAL, native_cycle
from .core.jit import kernel
from .estimation.fused import O_LOAD, O_MU, O_RADIUS, O_SLIP
from .pipeline_kernels import (
    ACCEPT_FRESH,
    ACCEPT_NOT_FRESH,
    N_BSTEP_CONSTS,
    N_BSTEP_ROWS,
    accept_kernel,
    tail_kernel,
    traction_terms,
)

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B8 = npt.NDArray[np.bool_]

#: optimal_step's first value: how far it went (the caller finishes or takes the usual path)
OSTEP_NO_TRACTION = 0.0  # the inverse dynamics declined: nothing written
OSTEP_NO_STAGING = 1.0  # native_cycle's staging declined: only its staging block written
OSTEP_RARE = 2.0  # native_cycle ran to an outcome other than OUT_USUAL: the gate untouched
OSTEP_OK = 3.0
#: ``block``'s rows: those of pipeline_kernels.baseline_step's block
N_OSTEP_ROWS = N_BSTEP_ROWS
#: the returned tuple: the code, traction_terms' 7, native_cycle's N_OUT, tail_kernel's 15
O_NATIVE = 8
O_TAIL = O_NATIVE + N_OUT
N_CYCLE_OUT = O_TAIL + 15
#: then accept_kernel's code (ACCEPT_NOT_FRESH without an intake) and 1.0 where the wheel
#: states count as fresh
O_ACCEPT = N_CYCLE_OUT
N_OSTEP_OUT = O_ACCEPT + 2
#: optimal_step_rows' ``fixed``: optimal_step's eight (vehicle constants, monitor), then the
#: gate's step dt, max dt, ramp-up and ramp-down times (rewritten when its settings change)
FIX_STEP_DT, FIX_MAX_DT, FIX_RAMP_UP, FIX_RAMP_DOWN = range(8, 12)
N_OSTEP_FIXED = 12
#: optimal_step_rows' ``outs`` rows: the allocation's torque, force and slip, the usable
#: wheel speeds of the intake, the command (the gate's ``last_nm`` after an OSTEP_OK cycle)
R_TORQUE, R_FORCE, R_SLIP, R_USABLE, R_COMMAND = range(5)
N_OUT_ROWS = 5

_IN = "Array(float64, 1, 'A', readonly=True)"
_IN2 = "Array(float64, 2, 'A', readonly=True)"
_F = "float64[:]"
_BOOL_IN = "Array(boolean, 1, 'A', readonly=True)"


@kernel(f"UniTuple(float64, {N_CYCLE_OUT})(float64[:, :], {_IN}, float64, float64, float64, "
        f"float64, boolean, float64, float64, boolean, {_F}, {_F}, {_F}, {_IN}, {_F}, "
        f"boolean, {_IN}, boolean, {_IN2}, float64, float64, float64, float64, float64, "
        f"float64, float64[:, :], boolean, float64[:, :], {_F}, int64[:], {_F}, boolean[:], "
        f"{_F}, {_F})")
def optimal_cycle(block: F64, fixed: F64, speed_mps: float, accel_x_mps2: float,
                 grade_rad: float, yaw_accel_radps2: float, has_force: bool, force_n: float,
                 force_yaw_nm: float, has_yaw: bool, load: F64, friction: F64, radius: F64,
                 slip_estimate: F64, last_nm: F64, has_speeds: bool, wheel_speed: F64,
                 stale_or_stop: bool, gate_limits: F64, t_s: float, last_t_s: float,
                 step_dt_s: float, max_dt_s: float, ramp_up_time_s: float,
                 ramp_down_time_s: float, inp: F64, warm: bool, work: F64, vec: F64,
                 ptrs: I64, torque: F64, saturated: B8, force_out: F64, slip_out: F64
                 ) -> tuple[float, ...]:
    """An optimal pipeline's cycle after the estimate's intake: :func:`traction_terms`
    (``fixed[:5]`` its vehicle constants), the demanded force in its place where there is
    one (``has_force``: ``force_n``, yaw moment ``force_yaw_nm``), native_cycle on the
    problem Pipeline._allocate builds (``block`` rows as baseline_step's: the problem's
    constant arrays, f, the monitor's wheel constants, scratch for the rate step, the gate's
    step_up_view(period); the previous torque is the gate's ``last_nm``, staged before the
    gate writes it; ``inp`` to ``slip_out``: the allocator's buffers and outputs, as
    native_path.run_native passes them), then, on its usual outcome, :func:`tail_kernel`
    on its torques after ``t_s - last_t_s`` as SafetyGate.apply reckons it (``last_t_s``
    NaN: no cycle yet; ``fixed[5:8]``: the monitor's source efficiency, fuel flag,
    specific consumption).

    Returns N_CYCLE_OUT values: the OSTEP_* code, traction_terms' seven, native_cycle's
    N_OUT (from O_NATIVE), tail_kernel's fifteen (from O_TAIL); NaN after the part where it
    stopped.  Only OSTEP_OK has written the gate's ``last_nm``.
    """
    nan = np.nan
    t = traction_terms(block[9], load, speed_mps, accel_x_mps2, grade_rad, yaw_accel_radps2,
                       fixed)
    if t[0] != 1.0:
        return (OSTEP_NO_TRACTION, t[0], t[1], t[2], t[3], t[4], t[5], t[6], nan, nan, nan,
                nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    demand = force_n if has_force else t[1]
    yaw = force_yaw_nm if has_force else t[6]
    step = block[N_OSTEP_ROWS - 1]
    full_scale = gate_limits[2]
    for i in range(step.shape[0]):  # (SafetyGate.step_up_view: the same two operations)
        step[i] = full_scale[i] * step_dt_s / ramp_up_time_s
    q = native_cycle(speed_mps, demand, yaw if has_yaw else 0.0, has_yaw, load, friction,
                     block[0], block[1], block[2], radius, block[3], block[4], block[5],
                     block[6], block[7], block[8], True, last_nm, step, inp, warm, work, vec,
                     ptrs, torque, saturated, force_out, slip_out)
    if q[0] < OUT_DONE:
        return (OSTEP_NO_STAGING, t[0], t[1], t[2], t[3], t[4], t[5], t[6], q[0], q[1], q[2],
                q[3], q[4], q[5], q[6], q[7], q[8], q[9], q[10], q[11], q[12], q[13], nan, nan,
                nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    if q[0] != OUT_USUAL:
        return (OSTEP_RARE, t[0], t[1], t[2], t[3], t[4], t[5], t[6], q[0], q[1], q[2], q[3],
                q[4], q[5], q[6], q[7], q[8], q[9], q[10], q[11], q[12], q[13], nan, nan, nan,
                nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    # SafetyGate.apply's dt: min(max(t_s - last, 0.0), max_dt_s) as Python's min and max
    # pick (t_s and last are finite)
    if last_t_s != last_t_s:
        dt = max_dt_s
    else:
        dt = t_s - last_t_s
        dt = 0.0 if dt < 0.0 else dt
        dt = max_dt_s if max_dt_s < dt else dt
    # F_ψ as TractionDemand.resistance_n adds it up (the demanded force leaves it alone)
    resistance = t[4] + t[3] + t[5]
    g = tail_kernel(torque, stale_or_stop, wheel_speed, has_speeds, gate_limits, last_nm,
                    dt, ramp_up_time_s, ramp_down_time_s, radius, slip_estimate, load,
                    friction, block[N_BSTEP_CONSTS:N_BSTEP_CONSTS + 4], speed_mps, resistance,
                    fixed[5], fixed[6] != 0.0, fixed[7])
    return (OSTEP_OK, t[0], t[1], t[2], t[3], t[4], t[5], t[6], q[0], q[1], q[2], q[3], q[4],
            q[5], q[6], q[7], q[8], q[9], q[10], q[11], q[12], q[13], g[0], g[1], g[2], g[3],
            g[4], g[5], g[6], g[7], g[8], g[9], g[10], g[11], g[12], g[13], g[14])


@kernel(f"UniTuple(float64, {N_OSTEP_OUT})(float64[:, :], {_IN}, float64, float64, float64, "
        f"float64, boolean, float64, float64, boolean, {_F}, {_F}, {_F}, {_IN}, {_F}, "
        f"boolean, {_F}, boolean, {_BOOL_IN}, boolean, {_IN}, {_F}, float64, float64, "
        f"float64, boolean, boolean, {_IN2}, float64, float64, float64, float64, float64, "
        f"float64, float64[:, :], boolean, float64[:, :], {_F}, int64[:], {_F}, boolean[:], "
        f"{_F}, {_F})")
def optimal_step(block: F64, fixed: F64, speed_mps: float, accel_x_mps2: float,
                 grade_rad: float, yaw_accel_radps2: float, has_force: bool, force_n: float,
                 force_yaw_nm: float, has_yaw: bool, load: F64, friction: F64, radius: F64,
                 slip_estimate: F64, last_nm: F64, has_speeds: bool, wheel_speed: F64,
                 intake: bool, wheel_valid: B8, has_new_speeds: bool, new_speeds: F64,
                 usable: F64, rx_t_s: float, wheel_rx_t_s: float, stale_wheel_s: float,
                 demand_fresh: bool, estop: bool, gate_limits: F64, t_s: float,
                 last_t_s: float, step_dt_s: float, max_dt_s: float, ramp_up_time_s: float,
                 ramp_down_time_s: float, inp: F64, warm: bool, work: F64, vec: F64,
                 ptrs: I64, torque: F64, saturated: B8, force_out: F64, slip_out: F64
                 ) -> tuple[float, ...]:
    """With ``intake``, first Pipeline._accept_estimate of the estimate (the one whose
    arrays come in) as pipeline_kernels.accept_kernel does it (``wheel_valid``, the new
    wheel speeds, ``usable`` written); a length it finds wrong ends it there (NaN but its
    code).  Then the wheel states' freshness as Pipeline._cycle judges it (the wheels'
    arrival time ``wheel_rx_t_s``, or ``rx_t_s`` where the intake found them fresh) and
    :func:`optimal_cycle`, its wheel speeds ``usable`` where the intake found them fresh,
    else ``wheel_speed`` (``has_speeds``: there are some).  Returns optimal_cycle's
    N_CYCLE_OUT values, accept_kernel's code (ACCEPT_NOT_FRESH without the intake) and 1.0
    where the wheel states count as fresh (else 0.0)."""
    nan = np.nan
    code = ACCEPT_NOT_FRESH
    rx = wheel_rx_t_s
    if intake:
        code = accept_kernel(slip_estimate, load, radius, friction, wheel_valid,
                             has_new_speeds, new_speeds, usable)
        if code < 0:
            return (nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                    nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                    nan, nan, nan, nan, nan, nan, nan, float(code), nan)
        if code == ACCEPT_FRESH:
            rx = rx_t_s
    wheel_fresh = (t_s - rx) <= stale_wheel_s
    stale_or_stop = (not wheel_fresh) or (not demand_fresh) or estop
    fresh_speeds = code == ACCEPT_FRESH
    speeds = usable if fresh_speeds else wheel_speed
    any_speeds = fresh_speeds or has_speeds
    fresh = 1.0 if wheel_fresh else 0.0
    r = optimal_cycle(block, fixed, speed_mps, accel_x_mps2, grade_rad, yaw_accel_radps2,
                      has_force, force_n, force_yaw_nm, has_yaw, load, friction, radius,
                      slip_estimate, last_nm, any_speeds, speeds,
                      stale_or_stop, gate_limits, t_s, last_t_s, step_dt_s, max_dt_s,
                      ramp_up_time_s, ramp_down_time_s, inp, warm, work, vec, ptrs, torque,
                      saturated, force_out, slip_out)
    return (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11], r[12], r[13],
            r[14], r[15], r[16], r[17], r[18], r[19], r[20], r[21], r[22], r[23], r[24], r[25],
            r[26], r[27], r[28], r[29], r[30], r[31], r[32], r[33], r[34], r[35], r[36],
            float(code), fresh)


@kernel(f"UniTuple(float64, {N_OSTEP_OUT})(float64[:, :], {_IN}, float64[:, :], {_BOOL_IN}, "
        f"{_F}, {_IN2}, {_F}, {_IN}, float64[:, :], boolean[:], float64[:, :], float64[:, :], "
        "float64[:], int64[:], float64, float64, float64, float64, float64, float64, float64, "
        "float64, float64, float64, float64, boolean, boolean, boolean, boolean, boolean, "
        "boolean, boolean, boolean)")
def optimal_step_rows(block: F64, fixed: F64, rows: F64, wheel_valid: B8, last_nm: F64,
                      gate_limits: F64, wheel_speed: F64, new_speeds: F64, outs: F64,
                      saturated: B8, inp: F64, work: F64, vec: F64, ptrs: I64,
                      speed_mps: float, accel_x_mps2: float, grade_rad: float,
                      yaw_accel_radps2: float, force_n: float, force_yaw_nm: float,
                      rx_t_s: float, wheel_rx_t_s: float, stale_wheel_s: float, t_s: float,
                      last_t_s: float, has_force: bool, has_yaw: bool, has_speeds: bool,
                      intake: bool, has_new_speeds: bool, demand_fresh: bool, estop: bool,
                      warm: bool) -> tuple[float, ...]:
    """:func:`optimal_step` with fewer arguments (each array argument costs ~0.1 µs of
    dispatch): the estimate's per-wheel arrays as the rows of ``rows``, the estimator's
    output array (layout estimation.fused.O_*), the gate's settings in ``fixed``
    (FIX_*), the outputs (torque, force, slip, usable speeds) as the rows of ``outs``
    (R_*), the command copied into its R_COMMAND row after an OSTEP_OK cycle.  The same
    call on the same numbers: the same values."""
    r = optimal_step(block, fixed, speed_mps, accel_x_mps2, grade_rad, yaw_accel_radps2,
                     has_force, force_n, force_yaw_nm, has_yaw, rows[O_LOAD], rows[O_MU],
                     rows[O_RADIUS], rows[O_SLIP], last_nm, has_speeds, wheel_speed, intake,
                     wheel_valid, has_new_speeds, new_speeds, outs[R_USABLE], rx_t_s,
                     wheel_rx_t_s, stale_wheel_s, demand_fresh, estop, gate_limits, t_s,
                     last_t_s, fixed[FIX_STEP_DT], fixed[FIX_MAX_DT], fixed[FIX_RAMP_UP],
                     fixed[FIX_RAMP_DOWN], inp, warm, work, vec, ptrs, outs[R_TORQUE],
                     saturated, outs[R_FORCE], outs[R_SLIP])
    if r[0] == OSTEP_OK:
        command = outs[R_COMMAND]
        for i in range(min(command.shape[0], last_nm.shape[0])):
            command[i] = last_nm[i]
    return r
