"""The control cycle's own compiled calls (pipeline.py), each the fusion of kernels that ran
one after the other with Python in between, the same functions called in the same order (so
the numbers are bit for bit theirs):

- :func:`accept_kernel`: the estimate's per-wheel shape check and :func:`usable_wheel_speeds`
  (``Pipeline._accept_estimate``);
- :func:`traction_terms`: core.dynamics.traction_kernel with its result flat;
- :func:`accept_and_traction`: the two above in one call (a cycle with a new frame);
- :func:`tail_kernel`: the safety gate's safety.gate_kernel, then monitor.monitor_kernel on
  the command it made.

Why: a kernel call costs ~0.4 µs plus ~0.1 µs per array argument before it runs, and on
8 wheels the work inside is less than that.  Where a fused call declines (TypeError from the
dispatch: not float64 arrays) or reports a case it does not handle, the caller takes the
Python path it replaces, which decides and raises as before.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .core.dynamics import traction_kernel
from .core.jit import kernel
from .errors import InputError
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
