"""The replay's per-cycle bookkeeping on wheel arrays as compiled kernels (core/jit.py).

A replay does, besides the pipeline, a few per-wheel computations every cycle: the power
balance of the measured torques (the "recorded" row), their total force (``--demand
torques``) and the slip statistics.  In numpy they are ~25 small-array calls per cycle,
~150 µs here; as kernels, a few µs.  The numpy forms they replace are the test oracle
(test_replay_io): :func:`~wheel_power_manager.core.efficiency.power_balance` with the
engine's clipping for :func:`recorded_balance`, ``np.sum`` for :func:`measured_force`, the
array form of :class:`~.metrics.SlipTracker` for :func:`track_slips`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel

F64 = npt.NDArray[np.float64]
B1 = npt.NDArray[np.bool_]
I64 = npt.NDArray[np.int64]

#: the slip used for the recorded torques is clipped to this (a wheel at |s| = 1 would make
#: F / (1 - s) blow up)
SLIP_CLIP = 0.99
#: :func:`recorded_balance` output: PowerBalance's fields in its order
(B_INPUT, B_SLIP, B_ROLLING, B_OUTPUT, B_DRIVELINE, B_TRANSMISSION, B_ENGINE, B_SLIP_EFF,
 B_DRL_EFF) = range(9)
N_BALANCE = 9
#: input arrays are typed read-only (the vehicle's arrays are; a writable one converts)
_IN = "Array(float64, 1, 'A', readonly=True)"
_IN_B = "Array(boolean, 1, 'A', readonly=True)"


@kernel(f"boolean({_IN}, {_IN_B}, {_IN}, {_IN}, {_IN}, {_IN}, {_IN}, float64, {_IN}, {_IN}, "
        "float64, float64, float64[:])")
def recorded_balance(held: F64, driven: B1, radius: F64, nominal_radius: F64, slip: F64,
                     loads: F64, rolling_coef: F64, speed: float, eff_pos: F64,
                     eff_neg: F64, eta_source: float, eps_w: float, out: F64) -> bool:
    """Eq. 3-7 for the measured torques ``held`` with the estimate's radii (nominal where
    not estimated), slips (NaN → 0, clipped to ±SLIP_CLIP) and loads (NaN → 0), rolling
    resistance ``rolling_coef`` × load per wheel.  False,
    ``out`` untouched, when a driven wheel has no finite measured torque."""
    n = held.shape[0]
    for i in range(n):
        if driven[i] and not math.isfinite(held[i]):
            return False
    sum_g = 0.0
    sum_gs = 0.0
    source = 0.0
    rolling = 0.0
    for i in range(n):
        r = radius[i] if math.isfinite(radius[i]) else nominal_radius[i]
        torque = held[i] if math.isfinite(held[i]) else 0.0
        s = slip[i]
        if math.isnan(s):
            s = 0.0
        s = min(max(s, -SLIP_CLIP), SLIP_CLIP)
        load = loads[i] if math.isfinite(loads[i]) else 0.0
        g = (torque / r) / (1.0 - s)  # F V_t / V
        sum_g += g
        sum_gs += g * s
        p = g * speed
        source += p / eff_pos[i] if p >= 0.0 else p * eff_neg[i]
        rolling += rolling_coef[i] * load
    p_in = sum_g * speed
    p_slip = sum_gs * speed
    p_roll = rolling * abs(speed)
    engine = source / eta_source if source >= 0.0 else source * eta_source
    out[B_INPUT] = p_in
    out[B_SLIP] = p_slip
    out[B_ROLLING] = p_roll
    out[B_OUTPUT] = p_in - p_slip - p_roll
    out[B_DRIVELINE] = source - p_in
    out[B_TRANSMISSION] = engine - source
    out[B_ENGINE] = engine
    out[B_SLIP_EFF] = 1.0 if abs(sum_g) < eps_w else 1.0 - sum_gs / sum_g
    if abs(p_in) < eps_w:
        drl = 1.0
    elif p_in > 0.0:
        drl = p_in / source if source > 0.0 else 0.0
    else:
        drl = source / p_in if source < 0.0 else 0.0
    out[B_DRL_EFF] = drl
    return True


@kernel(f"float64({_IN}, {_IN_B}, {_IN})")
def measured_force(held: F64, driven: B1, radius: F64) -> float:
    """Σ T_i / r_i over the wheels with a finite measured torque; NaN when a driven wheel
    has none."""
    total = 0.0
    for i in range(held.shape[0]):
        if math.isfinite(held[i]):
            total += held[i] / radius[i]
        elif driven[i]:
            return math.nan
    return total


@kernel(f"void(float64, {_IN}, {_IN_B}, float64, float64[:], float64[:], int64[:], boolean[:], "
        "float64[:])")
def track_slips(dt: float, slip: F64, valid: B1, threshold: float, max_abs: F64,
                time_over: F64, events: I64, was_over: B1, time_sum: F64) -> None:
    """One cycle of the slip statistics: |slip| of the valid wheels with a finite slip (0
    otherwise) → largest, time above ``threshold``, upward crossings, time integral."""
    for i in range(slip.shape[0]):
        s = abs(slip[i]) if valid[i] and math.isfinite(slip[i]) else 0.0
        over = s > threshold
        if s > max_abs[i]:
            max_abs[i] = s
        if over:
            time_over[i] += dt
            if not was_over[i]:
                events[i] += 1
        was_over[i] = over
        time_sum[i] += dt * s


@kernel(f"boolean({_IN}, {_IN}, float64[:], float64[:], float64[:])")
def merge_wheels(speed_in: F64, torque_in: F64, speed: F64, torque: F64, held: F64) -> bool:
    """A wheel sample into the frame being assembled: its finite speeds into ``speed``, its
    finite torques into ``torque`` and ``held``; True when it carried a torque."""
    got_torque = False
    for i in range(speed_in.shape[0]):
        if math.isfinite(speed_in[i]):
            speed[i] = speed_in[i]
        if math.isfinite(torque_in[i]):
            torque[i] = torque_in[i]
            held[i] = torque_in[i]
            got_torque = True
    return got_torque
