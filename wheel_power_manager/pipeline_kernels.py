"""The control cycle's own compiled calls (pipeline.py), each the fusion of kernels that ran
one after the other with Python in between, the same functions called in the same order (so
the numbers are bit for bit theirs):

- :func:`accept_kernel`: the estimate's per-wheel shape check and :func:`usable_wheel_speeds`
  (``Pipeline._accept_estimate``);
- :func:`traction_terms`: core.dynamics.traction_kernel with its result flat;
- :func:`accept_and_traction`: the two above in one call (a cycle with a new frame);
- :func:`tail_kernel`: the safety gate's safety.gate_kernel, then monitor.monitor_kernel on
  the command it made;
- :func:`baseline_step`: a baseline pipeline's cycle after the intake, the inverse dynamics,
  the baseline's allocation and :func:`tail_kernel` (baseline_step.py);
- :func:`compare_cycle`: :func:`accept_kernel` then :func:`baseline_step`, a baseline
  pipeline's whole cycle on an estimate made elsewhere (the replay's comparison strategies,
  compare_step.ComparisonStep.compare); :func:`compare_cycle_rows` the same on an estimate
  whose arrays are the rows of its estimator's output array (one argument for four).

Why: a kernel call costs ~0.4 µs plus ~0.1 µs per array argument before it runs, and on
8 wheels the work inside is less than that.  Where a fused call declines (TypeError from the
dispatch: not float64 arrays) or reports a case it does not handle, the caller takes the
Python path it replaces, which decides and raises as before.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .allocation.baseline_kernels import baseline_allocate
from .allocation.cycle_kernels import STAGE_OK
from .core.dynamics import traction_kernel
from .core.jit import kernel
from .errors import InputError
from .estimation.fused import O_LOAD, O_MU, O_RADIUS, O_SLIP
from .monitor import monitor_kernel
from .safety import gate_kernel

F64 = npt.NDArray[np.float64]

_IN = "Array(float64, 1, 'A', readonly=True)"
_IN2 = "Array(float64, 2, 'A', readonly=True)"
_BOOL_IN = "Array(boolean, 1, 'A', readonly=True)"

#: accept_kernel's answers
ACCEPT_BAD_ESTIMATE = -2  # a per-wheel array of the estimate has another length
ACCEPT_BAD_SPEEDS = -1  # wheel speeds of another length
ACCEPT_NOT_FRESH = 0  # no wheel has a finite speed and a valid state (or no speeds given)
ACCEPT_FRESH = 1


@kernel(f"boolean({_IN}, {_BOOL_IN}, float64[:])")
def usable_wheel_speeds(speed_radps: F64, valid: npt.NDArray[np.bool_], out_radps: F64
                        ) -> bool:
    """``out_radps`` = the speeds with 0 where not finite (what the gate and the allocator
    get); True when at least one wheel has a finite speed and a valid state, i.e. when the
    wheel states count as fresh."""
    n = out_radps.shape[0]
    if speed_radps.shape[0] != n or valid.shape[0] != n:
        raise InputError("usable_wheel_speeds: one speed and one flag per wheel needed")
    any_usable = False
    for i in range(n):
        w = speed_radps[i]
        finite = np.isfinite(w)
        out_radps[i] = w if finite else 0.0
        any_usable = any_usable or (finite and valid[i])
    return any_usable


@kernel(f"int64({_IN}, {_IN}, {_IN}, {_IN}, {_BOOL_IN}, boolean, {_IN}, float64[:])")
def accept_kernel(slip: F64, normal_load_n: F64, rolling_radius_m: F64, friction_peak: F64,
                  wheel_valid: npt.NDArray[np.bool_], has_speeds: bool, speed_radps: F64,
                  out_radps: F64) -> int:
    """Every per-wheel array of the estimate has ``out_radps``' length (else
    ACCEPT_BAD_ESTIMATE), then, with speeds, :func:`usable_wheel_speeds` into ``out_radps``
    (ACCEPT_BAD_SPEEDS for another length; ACCEPT_FRESH or ACCEPT_NOT_FRESH)."""
    n = out_radps.shape[0]
    if (slip.shape[0] != n or normal_load_n.shape[0] != n or rolling_radius_m.shape[0] != n
            or friction_peak.shape[0] != n or wheel_valid.shape[0] != n):
        return ACCEPT_BAD_ESTIMATE
    if not has_speeds:
        return ACCEPT_NOT_FRESH
    if speed_radps.shape[0] != n:
        return ACCEPT_BAD_SPEEDS
    return ACCEPT_FRESH if usable_wheel_speeds(speed_radps, wheel_valid, out_radps) \
        else ACCEPT_NOT_FRESH


@kernel(f"UniTuple(float64, 7)({_IN}, {_IN}, float64, float64, float64, float64, {_IN})")
def traction_terms(rolling_resistance: F64, normal_load_n: F64, speed_mps: float,
                   accel_x_mps2: float, grade_rad: float, yaw_accel_radps2: float,
                   vehicle_consts: F64) -> tuple[float, float, float, float, float, float,
                                                 float]:
    """core.dynamics.traction_kernel (``vehicle_consts``: mass, rotating mass factor, air
    density, drag area, yaw inertia): 1.0 then TractionDemand's fields in order, or 0.0 then
    zeros where it declines."""
    ok, t = traction_kernel(rolling_resistance, normal_load_n, speed_mps, accel_x_mps2,
                            grade_rad, yaw_accel_radps2, vehicle_consts[0], vehicle_consts[1],
                            vehicle_consts[2], vehicle_consts[3], vehicle_consts[4])
    return 1.0 if ok else 0.0, t[0], t[1], t[2], t[3], t[4], t[5]


@kernel(f"UniTuple(float64, 8)({_IN}, {_IN}, {_IN}, {_IN}, {_BOOL_IN}, boolean, {_IN}, "
        f"float64[:], {_IN}, float64, float64, float64, float64, {_IN})")
def accept_and_traction(slip: F64, normal_load_n: F64, rolling_radius_m: F64,
                        friction_peak: F64, wheel_valid: npt.NDArray[np.bool_],
                        has_speeds: bool, speed_radps: F64, out_radps: F64,
                        rolling_resistance: F64, speed_mps: float, accel_x_mps2: float,
                        grade_rad: float, yaw_accel_radps2: float, vehicle_consts: F64
                        ) -> tuple[float, ...]:
    """:func:`accept_kernel`, then, unless it found a length wrong, :func:`traction_terms`
    on the estimate's loads (a cycle with a new frame).  Returns accept_kernel's code, then
    traction_terms' seven values (zeros after a wrong length)."""
    code = accept_kernel(slip, normal_load_n, rolling_radius_m, friction_peak, wheel_valid,
                         has_speeds, speed_radps, out_radps)
    if code < 0:
        return float(code), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    t = traction_terms(rolling_resistance, normal_load_n, speed_mps, accel_x_mps2, grade_rad,
                       yaw_accel_radps2, vehicle_consts)
    return float(code), t[0], t[1], t[2], t[3], t[4], t[5], t[6]


@kernel(f"UniTuple(float64, 15)({_IN}, boolean, {_IN}, boolean, {_IN2}, float64[:], float64, "
        f"float64, float64, {_IN}, {_IN}, {_IN}, {_IN}, {_IN2}, float64, float64, float64, "
        "boolean, float64)")
def tail_kernel(target: F64, stale_or_stop: bool, wheel_speed_radps: F64, has_speeds: bool,
                gate_limits: F64, last_nm: F64, dt_s: float, ramp_up_time_s: float,
                ramp_down_time_s: float, radius_m: F64, slip: F64, normal_load_n: F64,
                friction: F64, wheel_consts: F64, speed_mps: float, resistance_n: float,
                source_efficiency: float, fuel: bool, fuel_gpkwh: float
                ) -> tuple[float, ...]:
    """safety.gate_kernel (``gate_limits`` rows: min torque, max torque, full scale, max
    power; ``last_nm`` becomes the command), then monitor.monitor_kernel on that command
    with the gate's max torque.  Returns the gate's count of non-finite targets, then the
    monitor's 14 values."""
    n_bad = gate_kernel(target, stale_or_stop, wheel_speed_radps, has_speeds, gate_limits[3],
                        gate_limits[0], gate_limits[1], gate_limits[2], last_nm, dt_s,
                        ramp_up_time_s, ramp_down_time_s)
    m = monitor_kernel(last_nm, radius_m, slip, normal_load_n, friction, gate_limits[1],
                       wheel_consts, speed_mps, resistance_n, source_efficiency, fuel,
                       fuel_gpkwh)
    return (float(n_bad), m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], m[9], m[10],
            m[11], m[12], m[13])


#: baseline_step's first value: which part declined (the caller takes the Python path)
BSTEP_NO_TRACTION = 0.0  # the inverse dynamics declined (an input not finite)
BSTEP_NO_ALLOCATION = 1.0  # baseline_allocate did not give STAGE_OK
BSTEP_OK = 2.0
#: the rows of baseline_step's ``block``: the problem's constant arrays, f, the monitor's
#: wheel constants (monitor.CycleMonitor._wheel_consts), then one row of scratch
N_BSTEP_CONSTS = 10
N_BSTEP_ROWS = N_BSTEP_CONSTS + 4 + 1

_F = "float64[:]"


@kernel(f"UniTuple(float64, 32)(float64[:, :], {_IN}, float64, float64, float64, float64, "
        f"boolean, float64, float64, boolean, {_F}, {_F}, {_F}, {_IN}, {_F}, float64[:, :], "
        f"boolean, {_F}, {_F}, {_F}, {_F}, boolean[:], boolean, {_IN2}, float64, float64, "
        "float64, float64, float64, float64)")
def baseline_step(block: F64, fixed: F64, speed_mps: float, accel_x_mps2: float,
                  grade_rad: float, yaw_accel_radps2: float, has_force: bool, force_n: float,
                  force_yaw_nm: float, has_yaw: bool, load: F64, friction: F64, radius: F64,
                  slip_estimate: F64, last_nm: F64, work: F64, has_speeds: bool,
                  wheel_speed: F64, force: F64, slip: F64, torque: F64,
                  saturated: npt.NDArray[np.bool_], stale_or_stop: bool, gate_limits: F64,
                  t_s: float, last_t_s: float, step_dt_s: float, max_dt_s: float,
                  ramp_up_time_s: float, ramp_down_time_s: float) -> tuple[float, ...]:
    """A baseline pipeline's cycle after the estimate's intake, the calls the pipeline makes
    one by one, in their order: :func:`traction_terms` (``fixed[:5]`` its vehicle
    constants), the demanded force in its place where there is one (``has_force``:
    ``force_n``, yaw moment ``force_yaw_nm``), baseline_kernels.baseline_allocate on the
    problem Pipeline._allocate builds (``block`` rows, N_BSTEP_ROWS: tire B, C, E,
    efficiencies +/-, max and min torque, max power, y, the rolling resistance f, the
    monitor's four wheel-constant rows, then scratch for the rate step, which is the gate's
    step_up_view(period) (full scale × ``step_dt_s`` / ramp-up time, its numbers);
    ``fixed[5:8]``: the strategy, peak margin, saturation fraction; the previous torque is
    the gate's ``last_nm``, staged before the gate writes it), then :func:`tail_kernel` on
    its torques after ``t_s - last_t_s`` as SafetyGate.apply reckons it (``last_t_s`` NaN:
    no cycle yet; ``fixed[8:11]``: the monitor's source efficiency, fuel flag, specific
    consumption).

    Returns 32 values: BSTEP_OK / BSTEP_NO_TRACTION / BSTEP_NO_ALLOCATION, traction_terms'
    seven, baseline_allocate's nine after its code, tail_kernel's fifteen.  Where a part
    declines it returns there with NaN after it, the gate untouched (only the allocator's
    scratch ``work`` and ``block``'s scratch row written).
    """
    nan = np.nan
    t = traction_terms(block[9], load, speed_mps, accel_x_mps2, grade_rad, yaw_accel_radps2,
                       fixed)
    if t[0] != 1.0:
        return (BSTEP_NO_TRACTION, t[0], t[1], t[2], t[3], t[4], t[5], t[6], nan, nan, nan,
                nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                nan, nan, nan, nan, nan)
    demand = force_n if has_force else t[1]
    yaw = force_yaw_nm if has_force else t[6]
    step = block[N_BSTEP_ROWS - 1]
    full_scale = gate_limits[2]
    for i in range(step.shape[0]):  # (SafetyGate.step_up_view: the same two operations)
        step[i] = full_scale[i] * step_dt_s / ramp_up_time_s
    q = baseline_allocate(speed_mps, demand, yaw if has_yaw else 0.0, has_yaw, load, friction,
                          block[0], block[1], block[2], radius, block[3], block[4],
                          block[5], block[6], block[7], block[8], True, last_nm, step,
                          work, int(fixed[5]), fixed[6], fixed[7], has_speeds, wheel_speed,
                          force, slip, torque, saturated)
    if q[0] != float(STAGE_OK):
        return (BSTEP_NO_ALLOCATION, t[0], t[1], t[2], t[3], t[4], t[5], t[6], nan, nan, nan,
                nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                nan, nan, nan, nan, nan)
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
                    fixed[8], fixed[9] != 0.0, fixed[10])
    return (BSTEP_OK, t[0], t[1], t[2], t[3], t[4], t[5], t[6], q[1], q[2], q[3], q[4], q[5],
            q[6], q[7], q[8], q[9], g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8], g[9],
            g[10], g[11], g[12], g[13], g[14])


#: compare_cycle's ``ws`` rows: baseline_step's ``block`` (N_BSTEP_ROWS rows, the first n
#: columns), its ``fixed`` (the first N_FIXED columns), the wheel speeds of the pipeline's
#: last fresh wheel states (the first n columns)
WS_FIXED = N_BSTEP_ROWS
WS_SPEEDS = N_BSTEP_ROWS + 1
N_WS_ROWS = N_BSTEP_ROWS + 2
#: ``fixed`` after baseline_step's eleven: the allocator's force residual, the pipeline's
#: stale-wheel age, then the gate's step dt (baseline_step's step_dt_s), max dt, ramp-up and
#: ramp-down times (rewritten when the gate's settings change)
(FIX_RESIDUAL, FIX_STALE_WHEEL, FIX_STEP_DT, FIX_MAX_DT, FIX_RAMP_UP,
 FIX_RAMP_DOWN) = range(11, 17)
N_FIXED = 17
#: compare_cycle's ``cyc``: six per-wheel rows (C_* × n: the usable wheel speeds, the
#: allocation's force, slip and torque, the command, the saturation flags as 1.0 / 0.0),
#: then baseline_step's 32 values
C_SPEEDS, C_FORCE, C_SLIP, C_TORQUE, C_COMMAND, C_SATURATED = range(6)
N_CYCLE_ROWS = 6
N_CYCLE_VALUES = 32
#: compare_cycle's answer: its first nine values are the replay's books, then these
R_CODE, R_ACCEPT, R_BAD, R_SHORT, R_WHEEL_FRESH = range(9, 14)


@kernel(f"UniTuple(float64, 14)(float64[:, :], float64[:, :], {_F}, {_IN2}, {_IN}, {_F}, "
        f"{_F}, {_F}, {_BOOL_IN}, boolean, {_IN}, boolean, {_F}, float64, float64, float64, "
        "float64, float64, boolean, float64, float64, boolean, float64, float64, float64, "
        "boolean, boolean, float64)")
def compare_cycle(ws: F64, work: F64, last_nm: F64, gate_limits: F64, slip_estimate: F64,
                  load: F64, radius: F64, friction: F64, wheel_valid: npt.NDArray[np.bool_],
                  has_speeds: bool, speed_radps: F64, has_prev: bool, cyc: F64, slot: float,
                  speed_mps: float, accel_x_mps2: float, grade_rad: float,
                  yaw_accel_radps2: float, has_force: bool, force_n: float,
                  force_yaw_nm: float, has_yaw: bool, t_s: float, rx_t_s: float,
                  wheel_rx_t_s: float, demand_fresh: bool, estop: bool, last_t_s: float
                  ) -> tuple[float, ...]:
    """A baseline pipeline's ``supply_estimate(rx_t_s, estimate, speed_radps)`` then
    ``step(t_s, None, demand)`` (compare_step.ComparisonStep.compare): :func:`accept_kernel`
    into ``cyc``'s C_SPEEDS row, then :func:`baseline_step` (``ws`` rows WS_*) on those
    speeds when fresh (kept in the WS_SPEEDS row), else on the pipeline's previous ones
    (that row, if ``has_prev``), the wheel states fresh as Pipeline._cycle judges it
    (``wheel_rx_t_s``: when they last were), its arrays into ``cyc``'s rows and its 32
    values after them.

    Returns 14 values: the replay's books (``slot``, the speed, the balance's engine, wheel
    input, output, slip loss, driveline loss, rolling loss, the unallocated force), then at
    R_CODE baseline_step's code (-1.0: the intake declined, R_ACCEPT its code), R_ACCEPT
    accept_kernel's code, R_BAD the gate's count of non-finite targets, R_SHORT 1.0 when
    the allocation is short of the demand (AllocationStatus.SATURATED), R_WHEEL_FRESH 1.0
    when the wheel states are fresh.  Where anything declines, only ``cyc`` and
    baseline_step's scratch are written.
    """
    nan = np.nan
    n = last_nm.shape[0]
    usable = cyc[C_SPEEDS * n:(C_SPEEDS + 1) * n]
    code = accept_kernel(slip_estimate, load, radius, friction, wheel_valid, has_speeds,
                         speed_radps, usable)
    if code < 0:
        return (nan, nan, nan, nan, nan, nan, nan, nan, nan, -1.0, float(code), nan, nan, nan)
    fixed = ws[WS_FIXED, :N_FIXED]
    if code == ACCEPT_FRESH:
        rx = rx_t_s
        speeds = usable
        with_speeds = True
    else:
        rx = wheel_rx_t_s
        speeds = ws[WS_SPEEDS, :n]
        with_speeds = has_prev
    wheel_fresh = (t_s - rx) <= fixed[FIX_STALE_WHEEL]
    stale_or_stop = (not wheel_fresh) or (not demand_fresh) or estop
    saturated = np.empty(n, dtype=np.bool_)
    v = baseline_step(ws[:N_BSTEP_ROWS, :n], fixed, speed_mps, accel_x_mps2, grade_rad,
                      yaw_accel_radps2, has_force, force_n, force_yaw_nm, has_yaw, load,
                      friction, radius, slip_estimate, last_nm, work, with_speeds, speeds,
                      cyc[C_FORCE * n:(C_FORCE + 1) * n], cyc[C_SLIP * n:(C_SLIP + 1) * n],
                      cyc[C_TORQUE * n:(C_TORQUE + 1) * n], saturated, stale_or_stop,
                      gate_limits, t_s, last_t_s, fixed[FIX_STEP_DT], fixed[FIX_MAX_DT],
                      fixed[FIX_RAMP_UP], fixed[FIX_RAMP_DOWN])
    if v[0] != BSTEP_OK:
        return (nan, nan, nan, nan, nan, nan, nan, nan, nan, v[0], float(code), nan, nan, nan)
    prev = ws[WS_SPEEDS]
    for i in range(n):
        if code == ACCEPT_FRESH:  # (the pipeline's speeds from now on)
            prev[i] = usable[i]
        cyc[C_COMMAND * n + i] = last_nm[i]
        cyc[C_SATURATED * n + i] = 1.0 if saturated[i] else 0.0
    base = N_CYCLE_ROWS * n
    for i in range(N_CYCLE_VALUES):
        cyc[base + i] = v[i]
    # BaselineStep._compute's unallocated force and its test, the same operations
    required = force_n if has_force else v[2]
    short = required - v[8]
    short_of_demand = abs(short) > fixed[FIX_RESIDUAL] + 1e-4 * abs(required)
    return (slot, speed_mps, v[24], v[18], v[21], v[19], v[22], v[20], short, BSTEP_OK,
            float(code), v[17], 1.0 if short_of_demand else 0.0, 1.0 if wheel_fresh else 0.0)


@kernel(f"UniTuple(float64, 14)(float64[:, :], float64[:, :], {_F}, {_IN2}, float64[:, :], "
        f"{_BOOL_IN}, boolean, {_IN}, boolean, {_F}, float64, float64, float64, float64, "
        "float64, boolean, float64, float64, boolean, float64, float64, float64, boolean, "
        "boolean, float64)")
def compare_cycle_rows(ws: F64, work: F64, last_nm: F64, gate_limits: F64, rows: F64,
                       wheel_valid: npt.NDArray[np.bool_], has_speeds: bool,
                       speed_radps: F64, has_prev: bool, cyc: F64, slot: float,
                       speed_mps: float, accel_x_mps2: float, grade_rad: float,
                       yaw_accel_radps2: float, has_force: bool, force_n: float,
                       force_yaw_nm: float, has_yaw: bool, t_s: float, rx_t_s: float,
                       wheel_rx_t_s: float, demand_fresh: bool, estop: bool, last_t_s: float
                       ) -> tuple[float, ...]:
    """:func:`compare_cycle` with the estimate's slip, loads, radii and friction as the rows
    of ``rows``, the estimator's output array (layout estimation.fused.O_*): three array
    arguments fewer (~0.15 µs of dispatch each).  The same call on the same arrays."""
    return compare_cycle(ws, work, last_nm, gate_limits, rows[O_SLIP], rows[O_LOAD],
                         rows[O_RADIUS], rows[O_MU], wheel_valid, has_speeds, speed_radps,
                         has_prev, cyc, slot, speed_mps, accel_x_mps2, grade_rad,
                         yaw_accel_radps2, has_force, force_n, force_yaw_nm, has_yaw, t_s,
                         rx_t_s, wheel_rx_t_s, demand_fresh, estop, last_t_s)
