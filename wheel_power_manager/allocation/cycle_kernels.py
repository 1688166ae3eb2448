"""The per-wheel steps of one SQP cycle (qp.py) as compiled kernels (core/jit.py): input
checks, force bounds, the QP vectors, projection and Σ F repair, the loss-gap estimate.

They work on fixed-layout work arrays that the allocator allocates once:

- ``inp`` (``N_INPUT`` × n): the problem's per-wheel arrays, copied in by :func:`stage_problem`
  (rows ``I_*``);
- ``bparts`` (``N_BPART`` × n): the bound parts that do not depend on the power linearisation
  (rows ``B_*``), and ``bnd`` (2 × n): one linearisation's bounds, row 0 lower, row 1 upper;
- the model blocks of model_kernels.py (rows ``M_*``).

The formulas and their order per wheel are those of the numpy forms in problem.py
(``BoundParts``, ``find_bad_numbers``) and of the reference functions the tests keep
(test_alloc_fastpath_qp.py).  Sums run left to right (numpy's are pairwise): round-off.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel
from .model_kernels import (
    M_NEG_CURV,
    M_NEG_DPOWER,
    M_NEG_GRAD,
    M_NEG_POWER,
    M_NEG_VALUE,
    M_POS_CURV,
    M_POS_DPOWER,
    M_POS_GRAD,
    M_POS_POWER,
    M_POS_VALUE,
)

F64 = npt.NDArray[np.float64]

(I_LOAD, I_MU, I_B, I_C, I_E, I_R, I_EP, I_EN, I_TMAX, I_TMIN, I_PMAX, I_Y, I_PREV,
 I_STEP) = range(14)
N_INPUT = 14
B_HI, B_LO, B_RATE_LO, B_RATE_HI, B_PEAK, B_P_OVER_V = range(6)
N_BPART = 6
#: below this speed no power limit applies (P / V would overflow); problem.py's value
SPEED_EPS_MPS = 1e-6

_ABSURD = 1e9
_TINY = 5e-324  # the smallest positive double: "> 0" as an inclusive range
_C_LO = 1.0000000000000002  # nextafter(1, 2): C > 1
_C_HI = 2.4999999999999996  # nextafter(2.5, 0): C < 2.5
#: with E = 1 the Magic Formula has a peak only for C ≥ π / (2 atan(π/2)) (problem.py)
C_MIN_AT_E1 = float(np.pi / (2.0 * np.arctan(np.pi / 2.0)))
#: stage_problem's return codes
STAGE_OK, STAGE_BAD_NUMBER, STAGE_BAD_SHAPE = 0, 1, 2
_INF = 1e30  # OSQP_INFTY


def _nmin(a: float, b: float) -> float:
    """np.minimum on floats: NaN wins."""
    return a if (a <= b or a != a) else b


def _nmax(a: float, b: float) -> float:
    """np.maximum on floats: NaN wins."""
    return a if (a >= b or a != a) else b


_nmin_k = kernel("float64(float64, float64)")(_nmin)
_nmax_k = kernel("float64(float64, float64)")(_nmax)


def _in(x: float, lo: float, hi: float) -> bool:
    return x >= lo and x <= hi  # NaN fails


_in_k = kernel("boolean(float64, float64, float64)")(_in)


@kernel("int64(float64, float64, float64, boolean, float64[:], float64[:], float64[:], "
        "float64[:], float64[:], float64[:], float64[:], float64[:], float64[:], float64[:], "
        "float64[:], float64[:], boolean, float64[:], float64[:], float64[:, :])")
def stage_problem(speed: float, demand: float, yaw_moment: float, has_yaw: bool, load: F64,
                  friction: F64, b: F64, c: F64, e: F64, radius: F64, eta_pos: F64,
                  eta_neg: F64, max_torque: F64, min_torque: F64, max_power: F64, y: F64,
                  has_rate: bool, prev: F64, step: F64, inp: F64) -> int:
    """Copy the problem into ``inp`` and check every number against the ranges of
    ``find_bad_numbers`` (STAGE_OK), or report a bad number (its detailed search then names
    it) or a wrong length (check_structure then raises)."""
    n = inp.shape[1]
    arrays = (load, friction, b, c, e, radius, eta_pos, eta_neg, max_torque, min_torque,
              max_power, y)
    for arr in arrays:
        if arr.shape[0] != n:
            return STAGE_BAD_SHAPE
    if has_rate and (prev.shape[0] != n or step.shape[0] != n):
        return STAGE_BAD_SHAPE
    ok = (_in_k(speed, 0.0, 1e3) and abs(demand) <= _ABSURD
          and (not has_yaw or abs(yaw_moment) <= _ABSURD))
    for i in range(n):
        inp[I_LOAD, i] = load[i]
        inp[I_MU, i] = friction[i]
        inp[I_B, i] = b[i]
        inp[I_C, i] = c[i]
        inp[I_E, i] = e[i]
        inp[I_R, i] = radius[i]
        inp[I_EP, i] = eta_pos[i]
        inp[I_EN, i] = eta_neg[i]
        inp[I_TMAX, i] = max_torque[i]
        inp[I_TMIN, i] = min_torque[i]
        inp[I_PMAX, i] = max_power[i]
        inp[I_Y, i] = y[i]
        ok = (ok and _in_k(load[i], 0.0, _ABSURD) and _in_k(friction[i], 0.0, _ABSURD)
              and _in_k(b[i], _TINY, _ABSURD) and _in_k(c[i], _C_LO, _C_HI)
              and _in_k(e[i], -_ABSURD, 1.0) and _in_k(radius[i], _TINY, _ABSURD)
              and _in_k(eta_pos[i], _TINY, 1.0) and _in_k(eta_neg[i], _TINY, 1.0)
              and _in_k(max_torque[i], 0.0, _ABSURD) and _in_k(min_torque[i], -_ABSURD, 0.0)
              and _in_k(max_power[i], 0.0, _ABSURD) and _in_k(y[i], -_ABSURD, _ABSURD)
              and not (e[i] >= 1.0 and c[i] < C_MIN_AT_E1))
        if has_rate:
            inp[I_PREV, i] = prev[i]
            inp[I_STEP, i] = step[i]
            ok = ok and abs(prev[i]) <= _ABSURD and _in_k(step[i], 0.0, _ABSURD)
    return STAGE_OK if ok else STAGE_BAD_NUMBER


@kernel("void(float64[:, :], float64, boolean, float64, float64[:, :])")
def bound_parts(inp: F64, peak_margin: float, has_rate: bool, speed: float,
                bparts: F64) -> None:
    """``BoundParts``: friction, torque and rate limits, and P / V (the power limit is
    linearised per QP by :func:`power_bounds`)."""
    for i in range(inp.shape[1]):
        r = inp[I_R, i]
        if speed > SPEED_EPS_MPS:
            bparts[B_P_OVER_V, i] = inp[I_PMAX, i] / speed
        peak = inp[I_MU, i] * inp[I_LOAD, i] * (1.0 - peak_margin)
        bparts[B_PEAK, i] = peak
        bparts[B_HI, i] = _nmin_k(peak, inp[I_TMAX, i] / r)
        bparts[B_LO, i] = _nmax_k(-peak, inp[I_TMIN, i] / r)
        if has_rate:
            bparts[B_RATE_LO, i] = (inp[I_PREV, i] - inp[I_STEP, i]) / r
            bparts[B_RATE_HI, i] = (inp[I_PREV, i] + inp[I_STEP, i]) / r


@kernel("void(float64[:, :], boolean, boolean, boolean, float64[:], float64[:, :], "
        "float64[:, :])")
def power_bounds(bparts: F64, has_power: bool, has_rate: bool, linearised: bool, force: F64,
                 model: F64, bnd: F64) -> None:
    """``BoundParts.bounds``: the power limit tangent-linearised at ``force`` (its model
    block ``model``), or at zero force when not ``linearised``; into ``bnd``.
    ``has_power``: the speed is above SPEED_EPS_MPS."""
    for i in range(bparts.shape[1]):
        hi = bparts[B_HI, i]
        lo = bparts[B_LO, i]
        if has_power:
            p_over_v = bparts[B_P_OVER_V, i]
            if linearised:
                f = force[i]
                a_pos = f if f > 0.0 else 0.0
                a_neg = -f if -f > 0.0 else 0.0
                hi = _nmin_k(hi, a_pos + (p_over_v - model[M_POS_POWER, i])
                             / model[M_POS_DPOWER, i])
                lo = _nmax_k(lo, -(a_neg + (p_over_v - model[M_NEG_POWER, i])
                                   / model[M_NEG_DPOWER, i]))
            else:
                hi = _nmin_k(hi, p_over_v)
                lo = _nmax_k(lo, -p_over_v)
        hi = _nmax_k(hi, 0.0)
        lo = _nmin_k(lo, 0.0)
        if has_rate:
            # Clipping the window onto [lo, hi]: the intersection when they meet, the
            # nearest physical limit when they do not.
            rate_lo = _nmin_k(_nmax_k(bparts[B_RATE_LO, i], lo), hi)
            hi = _nmin_k(_nmax_k(bparts[B_RATE_HI, i], lo), hi)
            lo = rate_lo
        bnd[0, i] = lo
        bnd[1, i] = hi


@kernel("boolean(float64[:], float64[:, :])")
def within(force: F64, bnd: F64) -> bool:
    """Every force inside its bounds up to a 1e-9 relative tolerance (NaN: not within)."""
    for i in range(force.shape[0]):
        lo = bnd[0, i]
        hi = bnd[1, i]
        tol = 1e-9 * (1.0 + abs(hi) + abs(lo))
        if not (force[i] <= hi + tol and force[i] >= lo - tol):
            return False
    return True


@kernel("float64(float64, float64[:, :])")
def clip_to_sum(value: float, bnd: F64) -> float:
    """clip(value, Σ lower, Σ upper), the upper end winning when they cross (np.clip)."""
    lo = 0.0
    hi = 0.0
    for i in range(bnd.shape[1]):
        lo += bnd[0, i]
        hi += bnd[1, i]
    v = value if not lo > value else lo
    return v if not v > hi else hi


@kernel("void(float64[:], float64[:, :], float64, float64[:])")
def repair_sum(force: F64, bnd: F64, target: float, weight: F64) -> None:
    """Close the small Σ F residual an ADMM iterate leaves, in place, spreading it over the
    wheels with room in proportion to ``weight`` (1/curvature: a Newton step on the
    equality; a non-finite or non-positive weight counts as 0).  Each pass either closes the
    residual or fills at least one wheel to its bound.  ``weight`` is overwritten."""
    n = force.shape[0]
    for i in range(n):
        v = weight[i]
        weight[i] = v if (math.isfinite(v) and v > 0.0) else 0.0
    for _ in range(n + 2):
        total_f = 0.0
        for i in range(n):
            total_f += force[i]
        r = target - total_f
        if abs(r) <= 1e-9 * (1.0 + abs(target)):
            break
        up = r > 0.0
        total = 0.0
        for i in range(n):
            room = bnd[1, i] - force[i] if up else force[i] - bnd[0, i]
            total += weight[i] if room > 0.0 else 0.0
        uniform = total <= 0.0
        if uniform:
            for i in range(n):
                room = bnd[1, i] - force[i] if up else force[i] - bnd[0, i]
                total += 1.0 if room > 0.0 else 0.0
            if total <= 0.0:
                break
        a = abs(r)
        sgn = 1.0 if up else -1.0
        for i in range(n):
            room = bnd[1, i] - force[i] if up else force[i] - bnd[0, i]
            w = (1.0 if uniform else weight[i]) if room > 0.0 else 0.0
            share = a * w / total
            cap = room if room > 0.0 else 0.0
            force[i] += sgn * (cap if cap < share else share)


@kernel("int64(float64[:], float64[:, :], float64, float64, float64, float64[:], float64[:], "
        "float64[:])")
def project_iterate(x: F64, bnd: F64, target: float, f_ref: float, tol: float, px: F64,
                    force: F64, scratch: F64) -> int:
    """The QP iterate ``x`` as wheel forces (N), projected onto ``bnd`` and Σ-repaired into
    ``force``.  Returns the wheel furthest outside its box by more than ``tol`` (−1: none;
    far outside means the solve went wrong), or −2 when ``x`` is not finite."""
    n = force.shape[0]
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return -2
    worst_i = -1
    worst = 0.0
    for i in range(n):
        f = (x[i] - x[n + i]) * f_ref
        lo = bnd[0, i]
        hi = bnd[1, i]
        over = f - hi
        under = lo - f
        w = (over if over >= under else under) - tol
        if w > 0.0 and (worst_i < 0 or w > worst):
            worst_i = i
            worst = w
        g = lo if lo > f else f
        g = hi if hi < g else g
        force[i] = g
        scratch[i] = 1.0 / (px[i] if g >= 0.0 else px[n + i])
    repair_sum(force, bnd, target, scratch)
    return worst_i


@kernel("float64(float64[:, :], float64[:, :], float64[:], float64[:], float64[:, :], "
        "float64, float64[:])")
def gap_estimate(m0: F64, m1: F64, f0: F64, f1: F64, bnd: F64, f_ref: float,
                 px: F64) -> float:
    """Loss gap (scaled) of ``f1`` estimated from the mismatch between the true gradient
    (model ``m1``) and the QP model's gradient at ``f1`` (built at ``f0`` from ``m0`` with
    the curvatures in ``px``): Σ Δg² / (2 h) over the wheels off their bounds; a wheel held
    on a bound counts when the true slope would pull it off."""
    n = f0.shape[0]
    total = 0.0
    for i in range(n):
        f0_i = f0[i]
        f1_i = f1[i]
        lo = bnd[0, i]
        hi = bnd[1, i]
        pos = f1_i >= 0.0
        a1 = abs(f1_i) / f_ref
        if pos:
            a0 = (f0_i if f0_i > 0.0 else 0.0) / f_ref
            g_model = m0[M_POS_GRAD, i] + px[i] * (a1 - a0)
            g_true = m1[M_POS_GRAD, i]
            h_true = m1[M_POS_CURV, i] * f_ref
        else:
            a0 = (-f0_i if -f0_i > 0.0 else 0.0) / f_ref
            g_model = m0[M_NEG_GRAD, i] + px[n + i] * (a1 - a0)
            g_true = m1[M_NEG_GRAD, i]
            h_true = m1[M_NEG_CURV, i] * f_ref
        h_true = h_true if h_true > 1e-6 else 1e-6
        span = hi - lo
        span = span if span > 1e-9 else 1e-9
        at_lo = (f1_i - lo) <= 1e-6 * span
        at_hi = (hi - f1_i) <= 1e-6 * span
        dg = g_true - g_model  # in the direction of |F|
        pulls_up = (1.0 if pos else -1.0) * dg < 0.0
        counts = (not (at_lo or at_hi)) or (at_hi and not pulls_up) or (at_lo and pulls_up)
        if counts and span > 1e-9 * f_ref:
            total += dg * dg / (2.0 * h_true)
    return total


@kernel("float64(float64[:, :], float64)")
def scaled_loss(model: F64, f_ref: float) -> float:
    """Σ loss/V of the model block, divided by ``f_ref`` (the QP's cost scale)."""
    total = 0.0
    for i in range(model.shape[1]):
        total += model[M_POS_VALUE, i] + model[M_NEG_VALUE, i]
    return total / f_ref


@kernel("float64(float64[:, :], float64[:], float64[:, :], float64, float64, float64, "
        "boolean, float64, float64, float64[:], float64[:], float64[:], float64[:])")
def qp_vectors(model: F64, f0: F64, bnd: F64, f_ref: float, y_ref: float, demand: float,
               has_yaw: bool, yaw_moment: float, yaw_weight: float, px: F64, q: F64,
               lower: F64, upper: F64) -> float:
    """The QP at ``f0`` (qp_layout.py's table): curvatures kept in [1e-6, 1e12] (NaN to the
    floor) into ``px``, the linear term ``q``, the row bounds, and, when the demand lies
    outside [Σ lower, Σ upper], the exact penalty on the unallocated force.  Returns the
    target clip(demand, Σ lower, Σ upper)."""
    n = f0.shape[0]
    target = clip_to_sum(demand, bnd)
    sum_hp = 0.0
    sum_hm = 0.0
    for i in range(n):
        hp = model[M_POS_CURV, i] * f_ref
        hp = hp if hp > 1e-6 else 1e-6
        hp = hp if hp < 1e12 else 1e12
        hm = model[M_NEG_CURV, i] * f_ref
        hm = hm if hm > 1e-6 else 1e-6
        hm = hm if hm < 1e12 else 1e12
        f = f0[i]
        p0 = (f if f > 0.0 else 0.0) / f_ref
        m0 = (-f if -f > 0.0 else 0.0) / f_ref
        px[i] = hp
        px[n + i] = hm
        q[i] = model[M_POS_GRAD, i] - hp * p0
        q[n + i] = model[M_NEG_GRAD, i] - hm * m0
        sum_hp += hp
        sum_hm += hm
        lo_f = bnd[0, i] / f_ref
        hi_f = bnd[1, i] / f_ref
        lower[2 + i] = lo_f
        upper[2 + i] = hi_f
        lower[2 + n + i] = 0.0
        upper[2 + n + i] = hi_f if not hi_f < 0.0 else 0.0
        lower[2 + 2 * n + i] = 0.0
        upper[2 + 2 * n + i] = -lo_f if not -lo_f < 0.0 else 0.0
    px[2 * n] = 1.0
    px[2 * n + 1] = yaw_weight * 0.5 * (sum_hp / n + sum_hm / n)
    q[2 * n] = 0.0
    q[2 * n + 1] = 0.0
    demand_s = demand / f_ref
    excess_s = demand_s - target / f_ref
    lower[0] = demand_s
    upper[0] = demand_s
    if has_yaw:
        lower[1] = yaw_moment / (f_ref * y_ref)
        upper[1] = lower[1]
        lower[3 * n + 3] = -_INF
        upper[3 * n + 3] = _INF
    else:
        lower[1] = -_INF
        upper[1] = _INF
        lower[3 * n + 3] = 0.0
        upper[3 * n + 3] = 0.0
    # e_F: pinned to 0 when the demand is feasible, else free on the side of the excess.
    lower[3 * n + 2] = 0.0 if excess_s >= 0.0 else -_INF
    upper[3 * n + 2] = _INF if excess_s > 0.0 else 0.0
    excess = demand - target
    if excess != 0.0:
        # Exact penalty on the unallocated force: a price above every wheel's marginal loss
        # at its bound makes the QP deliver all it can.
        g_max = -math.inf
        for i in range(n):
            f = f0[i]
            p0 = (f if f > 0.0 else 0.0) / f_ref
            m0 = (-f if -f > 0.0 else 0.0) / f_ref
            a_hi = _nmax_k(bnd[1, i], 0.0) / f_ref
            a_lo = _nmax_k(-bnd[0, i], 0.0) / f_ref
            g_max = _nmax_k(g_max, model[M_POS_GRAD, i] + px[i] * abs(a_hi - p0))
            g_max = _nmax_k(g_max, model[M_NEG_GRAD, i] + px[n + i] * abs(a_lo - m0))
        q[2 * n] = (1.0 if excess > 0.0 else -1.0) * (10.0 * _nmax_k(g_max, 0.0) + 1.0)
    return target

