"""A primal-dual starting point for OSQP from the structure of the allocation QP.

Without a yaw demand the QP (qp_layout.py) is separable except for one equality: each wheel
minimises ``½ h_p p² + q_p p + ½ h_m m² + q_m m`` over its box, and ``Σ (p − m) + e_F = D``.
For a multiplier λ on the equality every wheel's best force is explicit,

    F(λ) = clip((λ − q_p) / h_p if λ ≥ q_p, (λ + q_m) / h_m if λ ≤ −q_m, else 0; lo, hi),

and Σ F(λ) is non-decreasing and piecewise linear, so a safeguarded Newton iteration on λ
finds the optimum in a few steps.  The duals of the bound rows follow from stationarity.

OSQP is then warm-started at that point and solves the QP as before: its own termination
test (residuals within eps) and the allocator's checks decide, so a starting point that is
not optimal (a wheel where q_p + q_m < 0 would use both parts, or a mobility-mode price)
only costs ADMM iterations.  From the optimum OSQP stops at its first termination check
instead of iterating ~40 times from the previous cycle's point.  With a yaw demand there are
two coupled multipliers; the allocator then uses OSQP's own warm start (the last iterate).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel

F64 = npt.NDArray[np.float64]

_INF = 1e30
_NEWTON_MAX = 100


def _wheel_force(lam: float, hp: float, hm: float, qp: float, qm: float, lo: float,
                 hi: float) -> float:
    if lam >= qp:
        f = (lam - qp) / hp
    elif lam <= -qm:
        f = (lam + qm) / hm
    else:
        f = 0.0
    f = lo if f < lo else f
    return hi if f > hi else f


_wheel_force_k = kernel("float64(float64, float64, float64, float64, float64, float64, "
                        "float64)")(_wheel_force)


def _marginal(f: float, hp: float, hm: float, qp: float, qm: float) -> float:
    """Slope of a wheel's cost at force ``f`` (scaled), from the side of larger forces."""
    return qp + hp * f if f >= 0.0 else hm * f - qm


_marginal_k = kernel("float64(float64, float64, float64, float64, float64)")(_marginal)


@kernel("boolean(float64[:], float64[:], float64[:], float64[:], float64[:], float64[:])")
def dual_start(px: F64, q: F64, lower: F64, upper: F64, x: F64, y: F64) -> bool:
    """Write the start (x, y) for the QP given by OSQP's vectors; False (nothing written)
    when the yaw row is active or the data are not finite."""
    nv = px.shape[0]
    n = (nv - 2) // 2
    if lower[1] > -_INF or upper[1] < _INF:
        return False
    lo_sum = 0.0
    hi_sum = 0.0
    lam_lo = np.inf
    lam_hi = -np.inf
    for i in range(n):
        lo = lower[2 + i]
        hi = upper[2 + i]
        lo_sum += lo
        hi_sum += hi
        a = _marginal_k(lo, px[i], px[n + i], q[i], q[n + i])
        b = _marginal_k(hi, px[i], px[n + i], q[i], q[n + i])
        lam_lo = a if a < lam_lo else lam_lo
        lam_hi = b if b > lam_hi else lam_hi
    demand = lower[0]
    target = demand if demand > lo_sum else lo_sum
    target = hi_sum if target > hi_sum else target
    e_f = demand - target
    if not (np.isfinite(lam_lo) and np.isfinite(lam_hi) and np.isfinite(target)):
        return False
    if e_f != 0.0:
        # Mobility mode: the slack takes the excess at the price the QP puts on it, which
        # lies beyond every wheel's marginal loss at its bound.
        lam = e_f + q[2 * n]
    else:
        lam_lo -= 1.0
        lam_hi += 1.0
        lam = 0.5 * (lam_lo + lam_hi)
        tol = 1e-13 * (1.0 + abs(target))
        for _ in range(_NEWTON_MAX):
            total = 0.0
            slope = 0.0
            for i in range(n):
                f = _wheel_force_k(lam, px[i], px[n + i], q[i], q[n + i], lower[2 + i],
                                   upper[2 + i])
                total += f
                if lower[2 + i] < f < upper[2 + i] and f != 0.0:
                    slope += 1.0 / (px[i] if f > 0.0 else px[n + i])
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
    y[0] = -lam
    y[1] = 0.0
    for i in range(n):
        hp = px[i]
        hm = px[n + i]
        f = _wheel_force_k(lam, hp, hm, q[i], q[n + i], lower[2 + i], upper[2 + i])
        p = f if f > 0.0 else 0.0
        m = -f if f < 0.0 else 0.0
        x[i] = p
        x[n + i] = m
        # Dual of the force row where the force sits on a bound, from stationarity in p
        # (driving) or m (braking); the part rows take what is left.
        mu = 0.0
        if f >= upper[2 + i] or f <= lower[2 + i]:
            mu = lam - (hp * p + q[i]) if f > 0.0 else hm * m + q[n + i] + lam
            if f == 0.0:
                mu = 0.0
        y[2 + i] = mu
        y[2 + n + i] = -(hp * p + q[i] - lam + mu)
        y[2 + 2 * n + i] = -(hm * m + q[n + i] + lam - mu)
    x[2 * n] = e_f
    x[2 * n + 1] = 0.0
    y[3 * n + 2] = -(e_f + q[2 * n] - lam)
    y[3 * n + 3] = 0.0
    return True
