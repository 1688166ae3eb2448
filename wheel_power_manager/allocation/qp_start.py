"""A primal-dual starting point for OSQP from the structure of the allocation QP.

Without a yaw demand the QP (qp_layout.py) is separable except for one equality: each wheel
minimises ``½ h_p p² + q_p p + ½ h_m m² + q_m m`` over its box, and ``Σ (p − m) + e_F = D``.
For a multiplier λ on the equality every wheel's best parts are explicit,

    p(λ) = clip((λ − q_p) / h_p; 0, max(hi, 0)),  m(λ) = clip((−λ − q_m) / h_m; 0, max(−lo, 0)),

with F = p − m then kept in [lo, hi] (both parts are positive only where q_p + q_m < 0), and
Σ F(λ) is continuous, non-decreasing and piecewise linear, so a safeguarded Newton iteration
on λ finds the optimum in a few steps.  The duals of the bound rows follow from
stationarity.

OSQP is then warm-started at that point and solves the QP as before: its own termination
test (residuals within eps) and the allocator's checks decide, so a starting point that is
not optimal (a mobility-mode price that moves a wheel off its bound) only costs ADMM
iterations.  From the optimum OSQP stops at its first termination check
instead of iterating ~40 times from the previous cycle's point.

With a yaw demand the yaw row ``Σ y (p − m) + e_M = M_z`` is a second equality, and each
wheel's price is ``a_i = λ_F + y_i λ_M``.  The dual function of the QP is concave and
piecewise quadratic in (λ_F, λ_M), with gradient the two row residuals and Hessian
``−Σ (1, y_i)ᵀ(1, y_i) / h_i`` over the wheels off their bounds, plus the slacks: e_M is free
with curvature ``W`` (the yaw weight; ``e_M = λ_M / W``), e_F pinned to 0 or, in mobility
mode, free on one side with its exact-penalty price (``e_F = λ_F − q_F``).  Eliminating
λ_F (solved by the same bracketed Newton iteration for every λ_M), the yaw-row residual is
strictly decreasing and piecewise linear in λ_M, so a bracketed Newton iteration on λ_M,
with the Schur complement ``h_MM − h_FM² / h_FF`` of that Hessian as its slope, lands on the
active set in a few steps and then solves it exactly.  If it does not converge no start is
written and OSQP starts from its last iterate as before.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel

F64 = npt.NDArray[np.float64]

_INF = 1e30
_NEWTON_MAX = 100


def _wheel_parts(a: float, hp: float, hm: float, qp: float, qm: float, lo: float,
                 hi: float) -> tuple[float, float, float]:
    """A wheel's best driving and braking parts at price ``a``, and the slope of its force
    p − m in ``a`` (0 on a force bound).  Each part minimises its own quadratic in its box
    [0, max(hi, 0)] / [0, max(−lo, 0)]; where q_p + q_m < 0 (a linearisation on the steep
    side of the peak) both can be positive together, as in the QP.  The force is then kept
    in [lo, hi]; beyond a bound of one sign only one part can be nonzero."""
    pmax = hi if hi > 0.0 else 0.0
    mmax = -lo if lo < 0.0 else 0.0
    p = (a - qp) / hp if a >= qp else 0.0
    p = pmax if p > pmax else p
    m = (-a - qm) / hm if a <= -qm else 0.0
    m = mmax if m > mmax else m
    f = p - m
    if f > hi:  # only when hi < 0: p is pinned to 0
        return 0.0, -hi, 0.0
    if f < lo:  # only when lo > 0: m is pinned to 0
        return lo, 0.0, 0.0
    c = 0.0
    if lo < f < hi:
        if 0.0 < p < pmax:
            c += 1.0 / hp
        if 0.0 < m < mmax:
            c += 1.0 / hm
    return p, m, c


_wheel_parts_k = kernel("UniTuple(float64, 3)(float64, float64, float64, float64, float64, "
                        "float64, float64)")(_wheel_parts)


def _price_range(lo: float, hi: float, hp: float, hm: float, qp: float,
                 qm: float) -> tuple[float, float]:
    """Prices at or below / at or above which the wheel's force sits on lo / hi."""
    a = qp + hp * lo if lo >= 0.0 else hm * lo - qm
    b = qp + hp * hi if hi >= 0.0 else hm * hi - qm
    # Where both parts can be used, the other part must be at 0 as well.
    if lo <= 0.0 and qp < a:
        a = qp
    if hi >= 0.0 and -qm > b:
        b = -qm
    return a, b


_price_range_k = kernel("UniTuple(float64, 2)(float64, float64, float64, float64, float64, "
                        "float64)")(_price_range)


_NEWTON2_MAX = 60


@kernel("UniTuple(float64, 3)(float64[:], float64[:], float64[:], float64[:])")
def _one_multiplier(px: F64, q: F64, lower: F64, upper: F64) -> tuple[float, float, float]:
    """λ on the force row alone (the yaw row ignored).  Returns (λ, e_F, 1.0 when the data
    are finite else 0.0)."""
    nv = px.shape[0]
    n = (nv - 2) // 2
    lo_sum = 0.0
    hi_sum = 0.0
    lam_lo = np.inf
    lam_hi = -np.inf
    for i in range(n):
        lo = lower[2 + i]
        hi = upper[2 + i]
        lo_sum += lo
        hi_sum += hi
        a, b = _price_range_k(lo, hi, px[i], px[n + i], q[i], q[n + i])
        lam_lo = a if a < lam_lo else lam_lo
        lam_hi = b if b > lam_hi else lam_hi
    demand = lower[0]
    target = demand if demand > lo_sum else lo_sum
    target = hi_sum if target > hi_sum else target
    e_f = demand - target
    if not (np.isfinite(lam_lo) and np.isfinite(lam_hi) and np.isfinite(target)):
        return np.nan, np.nan, 0.0
    if e_f != 0.0:
        # Mobility mode: the slack takes the excess at the price the QP puts on it, which
        # lies beyond every wheel's marginal loss at its bound.
        return e_f + q[2 * n], e_f, 1.0
    lam_lo -= 1.0
    lam_hi += 1.0
    lam = 0.5 * (lam_lo + lam_hi)
    tol = 1e-13 * (1.0 + abs(target))
    for _ in range(_NEWTON_MAX):
        total = 0.0
        slope = 0.0
        for i in range(n):
            p, m, c = _wheel_parts_k(lam, px[i], px[n + i], q[i], q[n + i], lower[2 + i],
                                     upper[2 + i])
            total += p - m
            slope += c
        r = total - target
        if abs(r) <= tol:
            break
        if r > 0.0:
            lam_hi = lam
        else:
            lam_lo = lam
        step = lam - r / slope if slope > 0.0 else lam_lo - 1.0
        lam = step if lam_lo < step < lam_hi else 0.5 * (lam_lo + lam_hi)
        if lam_hi - lam_lo <= 1e-15 * (1.0 + abs(lam)):
            break
    return lam, e_f, 1.0


@kernel("UniTuple(float64, 8)(float64[:], float64[:], float64[:], float64[:], float64[:], "
        "float64)")
def _force_multiplier(px: F64, q: F64, lower: F64, upper: F64, yhat: F64,
                      lam_m: float) -> tuple[float, float, float, float, float, float, float,
                                             float]:
    """λ_F solving the force row for a given λ_M (wheel prices λ_F + y_i λ_M; e_F free in
    its box at price λ_F − q_F), by the bracketed Newton iteration of
    :func:`_one_multiplier`.  Returns (λ_F, e_F, force-row residual, yaw-row residual
    b_M − Σ y F − e_M, and over the variables off their bounds the sums of 1/h, y/h,
    y²/h (+ 1/W for e_M), and the yaw row's scale Σ|y F| + |e_M| + |b_M|)."""
    n = (px.shape[0] - 2) // 2
    q_e = q[2 * n]
    lo_sum = 0.0
    hi_sum = 0.0
    lam_lo = np.inf
    lam_hi = -np.inf
    for i in range(n):
        lo = lower[2 + i]
        hi = upper[2 + i]
        lo_sum += lo
        hi_sum += hi
        shift = yhat[i] * lam_m
        a, b = _price_range_k(lo, hi, px[i], px[n + i], q[i], q[n + i])
        a -= shift
        b -= shift
        lam_lo = a if a < lam_lo else lam_lo
        lam_hi = b if b > lam_hi else lam_hi
    b_f = lower[0]
    e_lo = lower[3 * n + 2]
    e_hi = upper[3 * n + 2]
    # e_F beyond [b_F − Σ hi, b_F − Σ lo] cannot close the row: those bound the bracket.
    e_a = b_f - hi_sum if b_f - hi_sum > e_lo else e_lo
    e_b = b_f - lo_sum if b_f - lo_sum < e_hi else e_hi
    lam_lo = q_e + e_a if q_e + e_a < lam_lo else lam_lo
    lam_hi = q_e + e_b if q_e + e_b > lam_hi else lam_hi
    lam_lo -= 1.0
    lam_hi += 1.0
    lam = 0.5 * (lam_lo + lam_hi)
    tol = 1e-13 * (1.0 + abs(b_f))
    for _ in range(_NEWTON_MAX):
        e_f = lam - q_e
        e_f = e_lo if e_f < e_lo else e_f
        e_f = e_hi if e_f > e_hi else e_f
        total = e_f
        slope = 1.0 if e_lo < e_f < e_hi else 0.0
        for i in range(n):
            p, m, c = _wheel_parts_k(lam + yhat[i] * lam_m, px[i], px[n + i], q[i], q[n + i],
                                     lower[2 + i], upper[2 + i])
            total += p - m
            slope += c
        r = total - b_f
        if abs(r) <= tol:
            break
        if r > 0.0:
            lam_hi = lam
        else:
            lam_lo = lam
        step = lam - r / slope if slope > 0.0 else lam_lo - 1.0
        lam = step if lam_lo < step < lam_hi else 0.5 * (lam_lo + lam_hi)
        if lam_hi - lam_lo <= 1e-15 * (1.0 + abs(lam)):
            break
    # The point at the final λ_F and its sensitivities.
    w = px[2 * n + 1]
    e_f = lam - q_e
    e_f = e_lo if e_f < e_lo else e_f
    e_f = e_hi if e_f > e_hi else e_f
    e_m = lam_m / w
    r0 = b_f - e_f
    r1 = lower[1] - e_m
    scale = abs(e_m) + abs(lower[1])
    h00 = 1.0 if e_lo < e_f < e_hi else 0.0
    h01 = 0.0
    h11 = 1.0 / w
    for i in range(n):
        yi = yhat[i]
        p, m, c = _wheel_parts_k(lam + yi * lam_m, px[i], px[n + i], q[i], q[n + i],
                                 lower[2 + i], upper[2 + i])
        f = p - m
        r0 -= f
        r1 -= yi * f
        scale += abs(yi * f)
        h00 += c
        h01 += yi * c
        h11 += yi * yi * c
    return lam, e_f, r0, r1, h00, h01, h11, scale


def _rounding(lam_f: float, lam_m: float, y_max: float) -> float:
    """The round-off of a wheel price λ_F + y λ_M.  A yaw demand the wheels cannot meet
    makes both multipliers large and of opposite effect, so the prices are differences of
    large numbers; the residuals are then only this exact times the slopes."""
    return 1e-14 * (abs(lam_f) + abs(lam_m) * y_max)


_rounding_k = kernel("float64(float64, float64, float64)")(_rounding)


@kernel("UniTuple(float64, 4)(float64[:], float64[:], float64[:], float64[:], float64[:])")
def _two_multipliers(px: F64, q: F64, lower: F64, upper: F64,
                     yhat: F64) -> tuple[float, float, float, float]:
    """(λ_F, λ_M) with both rows solved.  Eliminating λ_F (:func:`_force_multiplier`), the
    yaw-row residual is strictly decreasing in λ_M (e_M = λ_M / W) and piecewise linear,
    with slope −(h11 − h01² / h00) on the current active set: a bracketed Newton iteration
    on λ_M.  Returns (λ_F, λ_M, e_F, 1.0 when converged else 0.0)."""
    n = (px.shape[0] - 2) // 2
    w = px[2 * n + 1]
    reach = 0.0
    y_max = 0.0
    for i in range(n):
        big = upper[2 + i] if upper[2 + i] > -lower[2 + i] else -lower[2 + i]
        reach += abs(yhat[i]) * big
        y_max = abs(yhat[i]) if abs(yhat[i]) > y_max else y_max
    b_m = lower[1]
    # |Σ y F| ≤ reach, so the residual b_M − Σ y F − λ_M / W changes sign in this bracket.
    m_lo = w * (b_m - reach) - 1.0
    m_hi = w * (b_m + reach) + 1.0
    if not (np.isfinite(m_lo) and np.isfinite(m_hi)):
        return np.nan, np.nan, np.nan, 0.0
    lam_m = 0.0 if m_lo < 0.0 < m_hi else 0.5 * (m_lo + m_hi)
    lam_f, e_f, r0, r1, h00, h01, h11, scale = _force_multiplier(px, q, lower, upper, yhat,
                                                                 lam_m)
    for _ in range(_NEWTON2_MAX):
        if not (np.isfinite(r0) and np.isfinite(r1)):
            return np.nan, np.nan, np.nan, 0.0
        if abs(r1) <= 1e-12 * (1.0 + scale) + _rounding_k(lam_f, lam_m, y_max) * h11 or \
                m_hi - m_lo <= 1e-15 * (1.0 + abs(lam_m)):
            break
        if r1 > 0.0:
            m_lo = lam_m
        else:
            m_hi = lam_m
        slope = h11 - h01 * h01 / h00 if h00 > 0.0 else h11
        step = lam_m + r1 / slope
        lam_m = step if m_lo < step < m_hi else 0.5 * (m_lo + m_hi)
        lam_f, e_f, r0, r1, h00, h01, h11, scale = _force_multiplier(px, q, lower, upper,
                                                                     yhat, lam_m)
    slack = _rounding_k(lam_f, lam_m, y_max)
    converged = (abs(r0) <= 1e-10 * (1.0 + abs(lower[0])) + slack * h00
                 and abs(r1) <= 1e-10 * (1.0 + scale) + slack * h11)
    return lam_f, lam_m, e_f, 1.0 if converged else 0.0


@kernel("boolean(float64[:], float64[:], float64[:], float64[:], float64[:], float64[:], "
        "float64[:])")
def dual_start(px: F64, q: F64, lower: F64, upper: F64, yhat: F64, x: F64, y: F64) -> bool:
    """Write the start (x, y) for the QP given by OSQP's vectors and the scaled lateral
    positions ``yhat`` (the yaw row's coefficients); False (nothing written) when the
    data are not finite or the two-multiplier Newton did not converge."""
    n = (px.shape[0] - 2) // 2
    has_yaw = not (lower[1] <= -_INF and upper[1] >= _INF)
    if has_yaw:
        lam, lam_m, e_f, ok = _two_multipliers(px, q, lower, upper, yhat)
    else:
        lam, e_f, ok = _one_multiplier(px, q, lower, upper)
        lam_m = 0.0
    if ok == 0.0:
        return False
    y[0] = -lam
    y[1] = -lam_m
    for i in range(n):
        hp = px[i]
        hm = px[n + i]
        a = lam + yhat[i] * lam_m if has_yaw else lam
        p, m, _ = _wheel_parts_k(a, hp, hm, q[i], q[n + i], lower[2 + i], upper[2 + i])
        f = p - m
        x[i] = p
        x[n + i] = m
        # Dual of the force row where the force sits on a bound, from stationarity in p
        # (driving) or m (braking); the part rows take what is left.  Where both parts can
        # be used and the bound is also the part's own bound (hi ≥ 0 or lo ≤ 0), the part
        # row takes it: on the force row the other part's dual would get the wrong sign.
        mu = 0.0
        if f >= upper[2 + i] or f <= lower[2 + i]:
            mu = a - (hp * p + q[i]) if f > 0.0 else hm * m + q[n + i] + a
            if f == 0.0 or (q[i] + q[n + i] < 0.0 and (
                    (f >= upper[2 + i] and f >= 0.0) or (f <= lower[2 + i] and f <= 0.0))):
                mu = 0.0
        y[2 + i] = mu
        y[2 + n + i] = -(hp * p + q[i] - a + mu)
        y[2 + 2 * n + i] = -(hm * m + q[n + i] + a - mu)
    x[2 * n] = e_f
    y[3 * n + 2] = -(e_f + q[2 * n] - lam)
    if has_yaw:
        # e_M is free: W e_M = λ_M, and its (free) bound row has no dual.
        x[2 * n + 1] = lam_m / px[2 * n + 1]
    else:
        x[2 * n + 1] = 0.0
    y[3 * n + 3] = 0.0
    return True
