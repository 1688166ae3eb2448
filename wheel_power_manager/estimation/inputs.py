"""Small helpers of the estimator's step for the frame's inputs (no kernels here)."""

from __future__ import annotations

import math

import numpy as np

from ..core.types import SensorFrame
from ..core.vehicle import FloatArray
from . import fused as fu
from .gating import IMU_REJECTED, YAW_REJECTED

F64 = np.dtype(np.float64)
ND = np.ndarray


def plain(a: object) -> bool:
    """None or a 1-D float64 ndarray: what the fused cycle takes as it is (the estimator's
    step checks the common case inline first; a 2-D array of them fails at the call)."""
    return a is None or (type(a) is ND and a.ndim == 1 and (a.dtype is F64 or a.dtype == F64))


def flat_vector(v: FloatArray | None) -> FloatArray | None:
    """An IMU vector as a flat float array (None when absent)."""
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return a if a.ndim == 1 else a.reshape(-1)


def given(value: float) -> float | None:
    """A scalar input the fused cycle kept (NaN: absent or rejected)."""
    return None if math.isnan(value) else float(value)


def input_warnings(code: int, frame: SensorFrame, dt: float, warnings: list[str]) -> None:
    """The warnings for the input bits of a fused cycle's ``code`` (IMU, yaw rate, ground
    speed, dropout), in the order the Python path words them."""
    if code & fu.WARN_IMU:
        warnings.append(IMU_REJECTED)
    if code & fu.WARN_YAW:
        warnings.append(YAW_REJECTED)
    if code & fu.WARN_GROUND:
        warnings.append(f"ground speed {frame.ground_speed_mps!r} rejected (absurd)")
    if code & fu.WARN_DROPOUT:
        warnings.append(f"dropout: {dt:.3f} s since the last frame")
