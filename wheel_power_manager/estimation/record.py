"""The Estimate of a fused cycle, built without the dataclass constructor's per-field cost."""

from __future__ import annotations

from dataclasses import fields

from ..core.types import Estimate
from ..core.vehicle import BoolArray, FloatArray

#: Estimate's generated __init__ sets each of its 17 fields through object.__setattr__
#: (frozen), 4-5 µs a cycle; an instance given the same __dict__ is the same record.  Only
#: while Estimate stays a plain frozen dataclass with these fields (checked here, and
#: against the constructor in test_estim_fused); otherwise the constructor is used.
_FIELDS = ("t_s", "speed_mps", "speed_var", "accel_mps2", "accel_var", "yaw_rate_radps",
           "grade_rad", "slip", "slip_var", "normal_load_n", "normal_load_var",
           "rolling_radius_m", "friction_utilisation", "friction_peak", "friction_peak_var",
           "wheel_valid", "warnings")
_DIRECT = (tuple(f.name for f in fields(Estimate)) == _FIELDS
           and not hasattr(Estimate, "__post_init__") and "__slots__" not in vars(Estimate)
           and "__setstate__" not in vars(Estimate))
_new = object.__new__


def estimate(t: float, v: float, p00: float, a: float, p11: float, yaw: float, grade: float,
             out: FloatArray, valid: BoolArray, warnings: tuple[str, ...]) -> Estimate:
    """The Estimate of a fused cycle; its arrays are the rows of ``out`` (fresh each cycle,
    so no estimate shares memory with the filters or with another estimate)."""
    if not _DIRECT:
        return Estimate(t, v, p00, a, p11, yaw, grade, out[0], out[1], out[2], out[3], out[4],
                        out[5], out[6], out[7], valid, warnings)
    est: Estimate = _new(Estimate)
    est.__dict__.update({
        "t_s": t, "speed_mps": v, "speed_var": p00, "accel_mps2": a, "accel_var": p11,
        "yaw_rate_radps": yaw, "grade_rad": grade, "slip": out[0], "slip_var": out[1],
        "normal_load_n": out[2], "normal_load_var": out[3], "rolling_radius_m": out[4],
        "friction_utilisation": out[5], "friction_peak": out[6], "friction_peak_var": out[7],
        "wheel_valid": valid, "warnings": warnings})
    return est
