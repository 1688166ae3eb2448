"""Tyre: Magic Formula for pure longitudinal slip (design.md §1, eq. 21–22).

``F_x = μ R_z sin(C atan(B s − E (B s − atan(B s))))`` with slip ``s = 1 − V_x / (ω r_d)``.
The formula is odd in ``s``, so the same functions serve braking (negative s, negative F).
All functions are vectorised over wheels: every argument may be a scalar or an array.

Valid shape parameters: ``B > 0``, ``1 < C < 2.5`` (a peak exists), ``E ≤ 1``
(the formula stays monotone up to the peak); the config loader enforces them.
"""

from __future__ import annotations

from typing import Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Num = Union[float, FloatArray]

# Below the peak by this fraction: the inverse never returns the exact peak slip, where the
# slope is zero and a linearisation around it would be singular.
_PEAK_MARGIN = 1e-9
_NEWTON_ITERATIONS = 40


def _phi(x: FloatArray, e: ArrayLike) -> FloatArray:
    return x - np.asarray(e) * (x - np.arctan(x))


def force_n(slip: ArrayLike, normal_load_n: ArrayLike, friction: ArrayLike,
            b: ArrayLike, c: ArrayLike, e: ArrayLike) -> FloatArray:
    """Longitudinal force F_x(s) in N."""
    x = np.asarray(b, dtype=float) * np.asarray(slip, dtype=float)
    d = np.asarray(friction, dtype=float) * np.asarray(normal_load_n, dtype=float)
    return np.asarray(d * np.sin(np.asarray(c) * np.arctan(_phi(x, e))), dtype=float)


def dforce_dslip(slip: ArrayLike, normal_load_n: ArrayLike, friction: ArrayLike,
                 b: ArrayLike, c: ArrayLike, e: ArrayLike) -> FloatArray:
    """dF_x/ds in N per unit slip (analytic derivative of the Magic Formula)."""
    bb = np.asarray(b, dtype=float)
    cc = np.asarray(c, dtype=float)
    ee = np.asarray(e, dtype=float)
    x = bb * np.asarray(slip, dtype=float)
    phi = _phi(x, ee)
    dphi_dx = 1.0 - ee + ee / (1.0 + x * x)
    d = np.asarray(friction, dtype=float) * np.asarray(normal_load_n, dtype=float)
    return np.asarray(d * np.cos(cc * np.arctan(phi)) * cc / (1.0 + phi * phi) * dphi_dx * bb,
                      dtype=float)


def slip_stiffness_n(normal_load_n: ArrayLike, friction: ArrayLike,
                     b: ArrayLike, c: ArrayLike) -> FloatArray:
    """Slope at zero slip, dF/ds(0) = B C D, in N per unit slip."""
    return np.asarray(np.asarray(b, dtype=float) * np.asarray(c, dtype=float)
                      * np.asarray(friction, dtype=float)
                      * np.asarray(normal_load_n, dtype=float), dtype=float)


def _solve_phi(target: FloatArray, e: FloatArray) -> FloatArray:
    """Solve x − E (x − atan x) = target for x ≥ 0.

    The left side is increasing and concave for x > 0 and E in [0, 1], and x0 = target lies
    left of the root (atan x ≤ x), so Newton's iterates rise monotonically to the root.
    """
    x = target.copy()
    for _ in range(_NEWTON_ITERATIONS):
        g = _phi(x, e) - target
        dg = 1.0 - e + e / (1.0 + x * x)
        step = g / dg
        x = x - step
        if np.all(np.abs(step) <= 1e-13 * (1.0 + np.abs(x))):
            break
    return x


def peak_slip(b: ArrayLike, c: ArrayLike, e: ArrayLike) -> FloatArray:
    """Slip at which |F_x| peaks (where C atan(φ) = π/2)."""
    bb = np.atleast_1d(np.asarray(b, dtype=float))
    cc = np.atleast_1d(np.asarray(c, dtype=float))
    ee = np.broadcast_to(np.asarray(e, dtype=float), bb.shape).astype(float)
    target = np.tan(np.pi / (2.0 * cc)) * np.ones_like(bb)
    # With E = 1 the left side saturates at π/2: no finite peak beyond it.
    x = _solve_phi(target, ee)
    out: FloatArray = x / bb
    return out if np.ndim(b) else out.reshape(())


def peak_force_n(normal_load_n: ArrayLike, friction: ArrayLike) -> FloatArray:
    """Peak longitudinal force μ R_z (eq. 22), N."""
    return np.asarray(np.asarray(friction, dtype=float) * np.asarray(normal_load_n, dtype=float),
                      dtype=float)


def slip_from_force(force: ArrayLike, normal_load_n: ArrayLike, friction: ArrayLike,
                    b: ArrayLike, c: ArrayLike, e: ArrayLike) -> FloatArray:
    """Inverse of :func:`force_n` on the stable branch |s| ≤ s_peak.

    ``|force|`` above the peak is clipped to just below it; the sign of the force is kept.
    Zero load or zero friction gives zero slip for zero force (and the peak slip otherwise).
    """
    f = np.asarray(force, dtype=float)
    d = np.asarray(friction, dtype=float) * np.asarray(normal_load_n, dtype=float)
    shape = np.broadcast_shapes(f.shape, d.shape, np.shape(b), np.shape(c), np.shape(e))
    f = np.broadcast_to(f, shape)
    d = np.broadcast_to(d, shape)
    bb = np.broadcast_to(np.asarray(b, dtype=float), shape)
    cc = np.broadcast_to(np.asarray(c, dtype=float), shape)
    ee = np.broadcast_to(np.asarray(e, dtype=float), shape).astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(d > 0.0, np.abs(f) / np.where(d > 0.0, d, 1.0), np.where(f == 0, 0.0, 1.0))
    ratio = np.clip(ratio, 0.0, 1.0 - _PEAK_MARGIN)
    target = np.tan(np.arcsin(ratio) / cc)
    x = _solve_phi(np.atleast_1d(np.asarray(target, dtype=float)),
                   np.atleast_1d(ee))
    s = np.sign(f) * x.reshape(shape) / bb
    return np.asarray(s, dtype=float)
