"""Scalar helpers for the estimator's kernels, with numpy's NaN rules.

Python's ``min``/``max`` return the first argument when a comparison with NaN is false, so
``max(nan, 1.0)`` and ``max(1.0, nan)`` differ; ``np.minimum``/``np.maximum``/``np.clip``
return NaN whenever either side is NaN.  The estimator relies on NaN reaching its finiteness
checks, so every kernel uses these instead of the builtins.
"""

from __future__ import annotations

from ..core.jit import kernel


@kernel("float64(float64, float64)")
def fmin(a: float, b: float) -> float:
    """``np.minimum`` on two floats."""
    if a != a or b != b:
        return a + b  # NaN
    return a if a < b else b


@kernel("float64(float64, float64)")
def fmax(a: float, b: float) -> float:
    """``np.maximum`` on two floats."""
    if a != a or b != b:
        return a + b
    return a if a > b else b


@kernel("float64(float64, float64, float64)")
def fclip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` on a float (NaN stays NaN)."""
    return fmin(fmax(x, lo), hi)
