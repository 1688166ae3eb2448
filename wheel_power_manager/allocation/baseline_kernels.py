"""The baseline drivelines (baselines.py) as compiled kernels (core/jit.py): the tyre's
stable-branch inverse, the equal-torque and load-proportional splits, the locked driveline's
bisection on its common wheel-speed scale, and the clipping onto the bounds and the power
limit, all in one call per cycle on the staged input block (cycle_kernels' ``I_*`` rows).

The reference forms are numpy: core/tire.py (``slip_from_force``, ``force_n``,
``peak_slip``), ``result.load_proportional_forces``, ``problem.force_bounds`` /
``power_safe_forces``; the formulas and their order per wheel are theirs (the tests compare).
Two differences, both round-off: sums run left to right (numpy's are pairwise), and each
wheel's Newton iteration stops when its own step is small (numpy's stops when every wheel's
is; the extra steps move a converged root by round-off only).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel
from .cycle_kernels import (
    I_B,
    I_C,
    I_E,
    I_LOAD,
    I_MU,
    I_PMAX,
    I_R,
    I_TMAX,
    I_TMIN,
    N_BPART,
    N_INPUT,
    SPEED_EPS_MPS,
    STAGE_BAD_SHAPE,
    STAGE_OK,
    bound_parts,
    power_bounds,
    stage_problem,
)
from .result_kernels import result_quantities

F64 = npt.NDArray[np.float64]

#: baseline_cycle's strategies
EQUAL_TORQUE, LOAD_PROPORTIONAL, LOCKED = 0, 1, 2
#: core/tire.py's values
_PEAK_MARGIN = 1e-9
_NEWTON_ITERATIONS = 40
#: the locked driveline's slips stay this fraction below the peak (stable branch)
_LOCKED_PEAK_MARGIN = 1e-6
_LOCKED_BISECTIONS = 60
#: rows of baseline_allocate's work block: the staged input, the bound parts, the bounds
N_WORK = N_INPUT + N_BPART + 2
#: baseline_allocate's first value when the split is not finite (after STAGE_*)
BASELINE_NOT_FINITE = 3


def _solve_phi(target: float, e: float) -> float:
    """tire._solve_phi for one wheel: x − E (x − atan x) = target, Newton from x = target."""
    x = target
    for _ in range(_NEWTON_ITERATIONS):
        g = x - e * (x - math.atan(x)) - target
        dg = 1.0 - e + e / (1.0 + x * x)
        step = g / dg
        x = x - step
        if abs(step) <= 1e-13 * (1.0 + abs(x)):
            break
    return x


_solve_phi_k = kernel("float64(float64, float64)")(_solve_phi)


def _slip_of_force(force: float, load: float, friction: float, b: float, c: float,
                   e: float) -> float:
    """tire.slip_from_force for one wheel (NaN in, NaN out)."""
    d = friction * load
    ratio = abs(force) / d if d > 0.0 else (0.0 if force == 0.0 else 1.0)
    # np.clip: NaN stays NaN
    if ratio < 0.0:
        ratio = 0.0
    if ratio > 1.0 - _PEAK_MARGIN:
        ratio = 1.0 - _PEAK_MARGIN
    x = _solve_phi_k(math.tan(math.asin(ratio) / c), e)
    if force > 0.0:
        sign = 1.0
    elif force < 0.0:
        sign = -1.0
    else:
        sign = force  # np.sign: 0 for 0 (either sign), NaN for NaN
    return sign * x / b


slip_of_force = kernel("float64(float64, float64, float64, float64, float64, float64)")(
    _slip_of_force)


@kernel("void(float64[:], float64[:, :], float64[:])")
def slips_of_forces(force: F64, inp: F64, slip: F64) -> None:
    """tire.slip_from_force over the wheels of the staged block ``inp`` into ``slip``."""
    for i in range(force.shape[0]):
        slip[i] = slip_of_force(force[i], inp[I_LOAD, i], inp[I_MU, i], inp[I_B, i],
                                inp[I_C, i], inp[I_E, i])


def _force_of_slip(slip: float, load: float, friction: float, b: float, c: float,
                   e: float) -> float:
    """tire.force_n for one wheel."""
    x = b * slip
    return friction * load * math.sin(c * math.atan(x - e * (x - math.atan(x))))


force_of_slip = kernel("float64(float64, float64, float64, float64, float64, float64)")(
    _force_of_slip)


@kernel("float64(float64, float64, float64)")
def peak_slip(b: float, c: float, e: float) -> float:
    """tire.peak_slip for one wheel."""
    return _solve_phi_k(math.tan(math.pi / (2.0 * c)), e) / b


@kernel("void(float64[:, :], float64[:, :], float64, float64[:], float64[:])")
def equal_torque_split(inp: F64, bnd: F64, demand: float, force: F64, slip: F64) -> None:
    """Open differentials: one torque on every wheel driven in the demand's direction, the
    demand's share clipped to the tightest wheel's bounds; its slips."""
    n = force.shape[0]
    inv_r = 0.0
    cap_hi = math.inf
    cap_lo = -math.inf
    any_driven = False
    for i in range(n):
        driven = inp[I_TMAX, i] > 0.0 if demand >= 0.0 else inp[I_TMIN, i] < 0.0
        if driven:
            any_driven = True
            r = inp[I_R, i]
            inv_r += 1.0 / r
            cap_hi = min(cap_hi, bnd[1, i] * r)
            cap_lo = max(cap_lo, bnd[0, i] * r)
    torque = demand / inv_r if any_driven else 0.0
    torque = cap_lo if cap_lo > torque else torque  # Python's min(max(t, lo), hi)
    torque = cap_hi if cap_hi < torque else torque
    for i in range(n):
        driven = inp[I_TMAX, i] > 0.0 if demand >= 0.0 else inp[I_TMIN, i] < 0.0
        force[i] = torque / inp[I_R, i] if driven else 0.0
    slips_of_forces(force, inp, slip)


@kernel("void(float64[:, :], float64[:, :], float64, float64[:], float64[:])")
def load_proportional_split(inp: F64, bnd: F64, demand: float, force: F64, slip: F64) -> None:
    """result.load_proportional_forces (F_i ∝ R_z,i over the wheels that can take force in
    the demand's direction, clipped to the bounds) and its slips."""
    n = force.shape[0]
    total = 0.0
    for i in range(n):
        can = bnd[1, i] > 0.0 if demand >= 0.0 else bnd[0, i] < 0.0
        w = max(inp[I_LOAD, i], 0.0) if can else 0.0
        force[i] = w
        total += w
    for i in range(n):
        share = force[i] / total if total > 0.0 else 0.0
        f = demand * share
        f = bnd[0, i] if bnd[0, i] > f else f
        force[i] = bnd[1, i] if bnd[1, i] < f else f
    slips_of_forces(force, inp, slip)


@kernel("float64(float64[:, :], float64[:], float64[:], float64[:], float64, float64[:], "
        "float64[:])")
def _locked_at(inp: F64, vt_unit: F64, s_pk: F64, driven: F64, u: float, force: F64,
               slip: F64) -> float:
    """The locked driveline at u = V_x / ω_common: slips 1 − u / (ratio_i r_i) held on the
    stable branch, the driven wheels' forces; returns Σ F."""
    total = 0.0
    for i in range(force.shape[0]):
        s = 1.0 - u / vt_unit[i]
        s = -s_pk[i] if -s_pk[i] > s else s
        s = s_pk[i] if s_pk[i] < s else s
        slip[i] = s
        f = 0.0
        if driven[i] > 0.0:
            f = force_of_slip(s, inp[I_LOAD, i], inp[I_MU, i], inp[I_B, i], inp[I_C, i],
                              inp[I_E, i])
        force[i] = f
        total += f
    return total


@kernel("void(float64[:, :], float64, boolean, float64[:], float64[:], float64[:])")
def locked_split(inp: F64, demand: float, has_speeds: bool, wheel_speed: F64, force: F64,
                 slip: F64) -> None:
    """Locked driveline: wheel speeds in fixed ratios (those of ``wheel_speed`` over the
    driven wheels when all are finite and > 0, else equal), the common scale bisected until
    Σ F = demand; the forces and slips (0 on undriven wheels) at that scale."""
    n = force.shape[0]
    driven = np.zeros(n)
    n_driven = 0
    speeds_ok = has_speeds
    w_sum = 0.0
    for i in range(n):
        if inp[I_TMAX, i] > 0.0 or inp[I_TMIN, i] < 0.0:
            driven[i] = 1.0
            n_driven += 1
            if has_speeds:
                w = wheel_speed[i]
                speeds_ok = speeds_ok and math.isfinite(w) and w > 0.0
                w_sum += w
    if n_driven == 0:
        force[:] = 0.0
        slip[:] = 0.0
        return
    w_mean = w_sum / n_driven
    vt_unit = np.empty(n)  # V_t,i per unit common wheel speed
    s_pk = np.empty(n)
    vt_max = -math.inf
    for i in range(n):
        ratio = wheel_speed[i] / w_mean if speeds_ok and driven[i] > 0.0 else 1.0
        vt_unit[i] = ratio * inp[I_R, i]
        s_pk[i] = peak_slip(inp[I_B, i], inp[I_C, i], inp[I_E, i]) * (1.0 - _LOCKED_PEAK_MARGIN)
        if driven[i] > 0.0:
            vt_max = max(vt_max, vt_unit[i])
    lo_u = 0.0
    hi_u = 3.0 * vt_max
    for _ in range(_LOCKED_BISECTIONS):
        mid = 0.5 * (lo_u + hi_u)
        if _locked_at(inp, vt_unit, s_pk, driven, mid, force, slip) > demand:
            lo_u = mid  # too much force: the wheels turn too fast, raise u
        else:
            hi_u = mid
    _locked_at(inp, vt_unit, s_pk, driven, 0.5 * (lo_u + hi_u), force, slip)
    for i in range(n):
        if driven[i] == 0.0:
            slip[i] = 0.0


def _nmin(a: float, b: float) -> float:
    """np.minimum on floats: NaN wins."""
    return a if (a <= b or a != a) else b


def _nmax(a: float, b: float) -> float:
    """np.maximum on floats: NaN wins."""
    return a if (a >= b or a != a) else b


_nmin_k = kernel("float64(float64, float64)")(_nmin)
_nmax_k = kernel("float64(float64, float64)")(_nmax)


@kernel("boolean(float64[:, :], float64[:, :], float64, float64[:], float64[:])")
def settle(inp: F64, bnd: F64, speed: float, force: F64, slip: F64) -> bool:
    """The forces clipped to ``bnd`` (the slips stay those of the split, as in the numpy
    form), then reduced onto P (1 − s) / V where above the power limit at their slip (their
    slip recomputed); returns whether every force and slip is finite."""
    finite = True
    for i in range(force.shape[0]):
        f = force[i]
        f = bnd[0, i] if f < bnd[0, i] else f  # np.clip: NaN stays NaN
        f = bnd[1, i] if f > bnd[1, i] else f
        s = slip[i]
        if speed > SPEED_EPS_MPS:
            cap = inp[I_PMAX, i] / (speed / (1.0 - s))
            held = _nmin_k(_nmax_k(f, -cap), cap)
            if held != f:  # NaN too
                s = slip_of_force(held, inp[I_LOAD, i], inp[I_MU, i], inp[I_B, i],
                                  inp[I_C, i], inp[I_E, i])
                f = held
        force[i] = f
        slip[i] = s
        finite = finite and math.isfinite(f) and math.isfinite(s)
    return finite


@kernel("boolean(int64, float64[:, :], float64, boolean, float64, float64, boolean, "
        "float64[:], float64[:, :], float64[:, :], float64[:], float64[:])")
def baseline_cycle(kind: int, inp: F64, peak_margin: float, has_rate: bool, speed: float,
                   demand: float, has_speeds: bool, wheel_speed: F64, bparts: F64, bnd: F64,
                   force: F64, slip: F64) -> bool:
    """One baseline cycle on the staged problem: the bounds (force_bounds, power limit at
    zero force) into ``bnd``, the strategy's forces and slips, :func:`settle`; returns
    whether the result is finite."""
    bound_parts(inp, peak_margin, has_rate, speed, bparts)
    # Not linearised: power_bounds reads neither the force nor the model block.
    power_bounds(bparts, speed > SPEED_EPS_MPS, has_rate, False, force, bparts, bnd)
    if kind == EQUAL_TORQUE:
        equal_torque_split(inp, bnd, demand, force, slip)
    elif kind == LOAD_PROPORTIONAL:
        load_proportional_split(inp, bnd, demand, force, slip)
    else:
        locked_split(inp, demand, has_speeds, wheel_speed, force, slip)
    return settle(inp, bnd, speed, force, slip)



_F = "float64[:]"


@kernel(f"UniTuple(float64, 10)(float64, float64, float64, boolean, {_F}, {_F}, {_F}, {_F}, "
        f"{_F}, {_F}, {_F}, {_F}, {_F}, {_F}, {_F}, {_F}, boolean, {_F}, {_F}, float64[:, :], "
        f"int64, float64, float64, boolean, {_F}, {_F}, {_F}, {_F}, boolean[:])")
def baseline_allocate(speed: float, demand: float, yaw_moment: float, has_yaw: bool,
                      load: F64, friction: F64, b: F64, c: F64, e: F64, radius: F64,
                      eta_pos: F64, eta_neg: F64, max_torque: F64, min_torque: F64,
                      max_power: F64, y: F64, has_rate: bool, prev: F64, step: F64, work: F64,
                      kind: int, peak_margin: float, saturation_fraction: float,
                      has_speeds: bool, wheel_speed: F64, force: F64, slip: F64,
                      torque: F64, saturated: npt.NDArray[np.bool_]) -> tuple[float, ...]:
    """A baseline's whole cycle, fused_kernels.staged_baseline_cycle with its arrays packed
    (a kernel call costs ~0.1 µs per array argument): cycle_kernels.stage_problem (its
    arguments in its order, the staged block being rows [0, N_INPUT) of ``work``), then, on
    STAGE_OK, :func:`baseline_cycle` (bound parts and bounds in the next N_BPART and 2 rows)
    and result_kernels.result_quantities into ``force``, ``slip``, ``torque`` and
    ``saturated`` (one entry per wheel each).  Returns (code, then result_quantities' nine
    values): the staging code (STAGE_BAD_SHAPE for wheel speeds or outputs of another
    length, BASELINE_NOT_FINITE for a split that is not finite) and NaN where that is not
    STAGE_OK."""
    nan = np.nan
    inp = work[:N_INPUT]
    bparts = work[N_INPUT:N_INPUT + N_BPART]
    bnd = work[N_INPUT + N_BPART:]
    code = stage_problem(speed, demand, yaw_moment, has_yaw, load, friction, b, c, e, radius,
                         eta_pos, eta_neg, max_torque, min_torque, max_power, y, has_rate,
                         prev, step, inp)
    if code == STAGE_OK and has_speeds and wheel_speed.shape[0] != inp.shape[1]:
        code = STAGE_BAD_SHAPE
    n = inp.shape[1]
    if code == STAGE_OK and (force.shape[0] != n or slip.shape[0] != n
                             or torque.shape[0] != n or saturated.shape[0] != n):
        code = STAGE_BAD_SHAPE
    if code != STAGE_OK:
        return float(code), nan, nan, nan, nan, nan, nan, nan, nan, nan
    if not baseline_cycle(kind, inp, peak_margin, has_rate, speed, demand, has_speeds,
                          wheel_speed, bparts, bnd, force, slip):
        return float(BASELINE_NOT_FINITE), nan, nan, nan, nan, nan, nan, nan, nan, nan
    q = result_quantities(inp, speed, demand, force, slip, bnd, saturation_fraction, torque,
                          saturated)
    return float(STAGE_OK), q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8]
