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
_IN2 = "Array(float64, 2, 'A', readonly=True)"
#: core.efficiency's "no power" threshold, W (the efficiencies of a zero flow are 1)
EPS_W = 1e-9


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


#: :func:`track_slips` state rows (one array: one kernel argument)
(S_MAX, S_OVER_S, S_EVENTS, S_WAS_OVER, S_SUM) = range(5)
N_SLIP_STATE = 5
#: :func:`meter_add` sums: EnergyTotals' nine integrals in its order, then the cycle count
N_METER = 10


@kernel(f"void(float64, {_IN}, {_IN_B}, float64, float64[:, :])")
def track_slips(dt: float, slip: F64, valid: B1, threshold: float, state: F64) -> None:
    """One cycle of the slip statistics: |slip| of the valid wheels with a finite slip (0
    otherwise) → largest, time above ``threshold``, upward crossings (counted in a float:
    exact), time integral; ``state`` rows S_*."""
    for i in range(slip.shape[0]):
        s = abs(slip[i]) if valid[i] and math.isfinite(slip[i]) else 0.0
        over = s > threshold
        if s > state[S_MAX, i]:
            state[S_MAX, i] = s
        if over:
            state[S_OVER_S, i] += dt
            if state[S_WAS_OVER, i] == 0.0:
                state[S_EVENTS, i] += 1.0
        state[S_WAS_OVER, i] = 1.0 if over else 0.0
        state[S_SUM, i] += dt * s


@kernel("void(float64[:], boolean, float64, float64, float64, float64, float64, float64, "
        "float64, float64, float64)")
def meter_values(sums: F64, electric: bool, dt: float, speed: float, engine: float,
                 wheel_input: float, output: float, slip_loss: float, driveline_loss: float,
                 rolling_loss: float, unmet_force: float) -> None:
    """One cycle of :class:`~.metrics.EnergyMeter`'s sums (N_METER layout), the operations
    of its Python form in the same order (Python's ``max(p, 0.0)``: p unless p < 0)."""
    source = engine if electric else (0.0 if engine < 0.0 else engine)
    sums[0] += dt
    sums[1] += dt * abs(speed)
    sums[2] += dt * source
    if wheel_input > 0.0:  # traction phase
        sums[3] += dt * wheel_input
        sums[4] += dt * output
        sums[5] += dt * slip_loss
        sums[6] += dt * driveline_loss
    sums[7] += dt * rolling_loss
    if math.isfinite(unmet_force):
        sums[8] += dt * abs(unmet_force * speed)
    sums[9] += 1.0


#: :func:`meter_rows` row: dt, speed, engine, wheel input, output, slip loss, driveline
#: loss, rolling loss (W), unmet force (N)
N_METER_ROW = 9


@kernel(f"void(float64[:], boolean, {_IN})")
def meter_rows(sums: F64, electric: bool, rows: F64) -> None:
    """:func:`meter_values` for each N_METER_ROW-long row of the flat ``rows``, in order."""
    for k in range(rows.shape[0] // N_METER_ROW):
        r = k * N_METER_ROW
        meter_values(sums, electric, rows[r], rows[r + 1], rows[r + 2], rows[r + 3],
                     rows[r + 4], rows[r + 5], rows[r + 6], rows[r + 7], rows[r + 8])


@kernel(f"void(float64[:], boolean, float64, float64, {_IN}, float64)")
def meter_add(sums: F64, electric: bool, dt: float, speed: float, b: F64,
              unmet_force: float) -> None:
    """:func:`meter_values` for the balance ``b`` (B_* layout)."""
    meter_values(sums, electric, dt, speed, b[B_ENGINE], b[B_INPUT], b[B_OUTPUT], b[B_SLIP],
                 b[B_DRIVELINE], b[B_ROLLING], unmet_force)


#: The engine's workspace (one 2-D array, one kernel argument): rows W_*, as wide as the
#: widest of them.  The frames' held torques, the slip tracker's state and the recorded
#: meter's sums are views of it.
W_HELD = 0
W_RADIUS, W_ROLLING, W_EFF_POS, W_EFF_NEG = 1, 2, 3, 4  # the vehicle's per-wheel constants
W_SLIP = 5  # N_SLIP_STATE rows
W_METER = W_SLIP + N_SLIP_STATE
W_BALANCE = W_METER + 1
W_PARAMS = W_BALANCE + 1
#: the strategies' numbers of the cycle: P_STRATEGIES slots of N_METER_ROW values, each
#: the strategy's index (its meter is row W_STRATEGY + index; < 0: an empty slot), then
#: meter_rows' row without dt (speed, engine, wheel input, ..., unmet force)
W_INPUT = W_PARAMS + 1
#: the first strategy's meter sums (N_METER of them); one row per strategy
W_STRATEGY = W_INPUT + 1
#: rows of a workspace without strategy rows
N_WORKSPACE = W_STRATEGY
#: W_PARAMS columns: control period, source efficiency, electric (1) or fuel (0), slip-event
#: threshold, number of wheels, number of strategy slots
P_DT, P_ETA_SOURCE, P_ELECTRIC, P_THRESHOLD, P_WHEELS, P_STRATEGIES = range(6)
N_PARAMS = 6


@kernel(f"boolean(float64[:, :], {_IN_B}, boolean, {_IN}, {_IN}, {_IN}, float64, {_IN}, "
        f"{_IN_B})")
def cycle_books(ws: F64, driven: B1, fresh: bool, radius: F64, ref_slip: F64, loads: F64,
                speed: float, slip: F64, valid: B1) -> bool:
    """The engine's per-cycle sums in one call on its workspace ``ws``: each strategy's
    meter (:func:`meter_values` of its W_INPUT slot), then, when ``fresh``, the recorded
    torques' balance (:func:`recorded_balance`, with the reference estimate's ``radius``,
    ``ref_slip``, ``loads`` and ``speed``) into the W_BALANCE row and the recorded meter
    (:func:`meter_add`); then the primary's slips (:func:`track_slips`).  True when the
    balance was filled."""
    p = ws[W_PARAMS]
    dt = p[P_DT]
    n = int(p[P_WHEELS])
    electric = p[P_ELECTRIC] != 0.0
    x = ws[W_INPUT]
    for j in range(int(p[P_STRATEGIES])):
        r = j * N_METER_ROW
        i = int(x[r])
        if i >= 0:
            meter_values(ws[W_STRATEGY + i, :N_METER], electric, dt, x[r + 1], x[r + 2],
                         x[r + 3], x[r + 4], x[r + 5], x[r + 6], x[r + 7], x[r + 8])
    got = False
    if fresh:
        balance = ws[W_BALANCE, :N_BALANCE]
        got = recorded_balance(ws[W_HELD, :n], driven, radius, ws[W_RADIUS, :n], ref_slip,
                               loads, ws[W_ROLLING, :n], speed, ws[W_EFF_POS, :n],
                               ws[W_EFF_NEG, :n], p[P_ETA_SOURCE], EPS_W, balance)
        if got:
            meter_add(ws[W_METER, :N_METER], electric, dt, speed, balance, 0.0)
    track_slips(dt, slip, valid, p[P_THRESHOLD], ws[W_SLIP:W_SLIP + N_SLIP_STATE, :n])
    return got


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
