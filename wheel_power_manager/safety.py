"""The safety gate: the last word on every torque that leaves the suite.

It is independent of the allocator on purpose: it trusts nothing upstream.  Every cycle it
- replaces non-finite torques by zero,
- clips to the absolute torque limits and to the power limit ``|T ω| ≤ P_max``,
- limits the rate: a torque grows in magnitude slowly (``ramp_up_time_s`` from 0 to the
  limit) and shrinks fast (``ramp_down_time_s``), so a fault ramps to zero quickly but a
  recovery does not jerk the driveline,
- ramps to zero (at the down rate) when wheel states or the demand are stale, or while the
  emergency stop is latched; the e-stop stays latched until it is cleared explicitly.
Every reason for a safe state is reported in the command, for /diagnostics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .core.types import TorqueCommand
from .core.vehicle import FloatArray, VehicleParams
from .errors import InputError


@dataclass(frozen=True)
class GateSettings:
    """Rate limits as times for a full-scale change, s."""

    ramp_up_time_s: float = 0.25
    ramp_down_time_s: float = 0.05
    #: a gap between cycles longer than this is treated as this long, so a pause in the
    #: control loop cannot open the rate limit wide
    max_dt_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("ramp_up_time_s", "ramp_down_time_s", "max_dt_s"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0.0):
                raise InputError(f"GateSettings.{name} must be finite and > 0, got {val}")


class SafetyGate:
    """Limits, rate limits, staleness and e-stop handling for one vehicle's wheel torques."""

    def __init__(self, vehicle: VehicleParams, settings: GateSettings | None = None) -> None:
        self.settings = settings or GateSettings()
        self._n = vehicle.n_wheels
        self._max_power_w = np.array(vehicle.max_power_w, dtype=float)
        self._max_power_list: list[float] = self._max_power_w.tolist()
        self.set_limits(np.array(vehicle.min_torque_nm, dtype=float),
                        np.array(vehicle.max_torque_nm, dtype=float))
        self._last = np.zeros(self._n)
        self._last_t_s: float | None = None
        self._estop = False
        self._estop_reason = ""

    # -- configuration ---------------------------------------------------------------------
    def set_limits(self, min_torque_nm: FloatArray, max_torque_nm: FloatArray) -> None:
        """Change the absolute limits at run time (validated: finite, min ≤ 0 ≤ max)."""
        lo = np.asarray(min_torque_nm, dtype=float)
        hi = np.asarray(max_torque_nm, dtype=float)
        if lo.shape != (self._n,) or hi.shape != (self._n,):
            raise InputError(f"torque limits need {self._n} values each")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InputError("torque limits must be finite")
        if np.any(lo > 0.0) or np.any(hi < 0.0):
            raise InputError("torque limits must satisfy min <= 0 <= max")
        self._min = lo
        self._max = hi
        # Full scale for the rate limits: the larger of the two directions per wheel.
        self._full_scale = np.maximum(np.maximum(hi, -lo), 1e-9)
        # The same as Python floats for the per-wheel loop of apply().
        self._min_list: list[float] = lo.tolist()
        self._max_list: list[float] = hi.tolist()
        self._full_scale_list: list[float] = self._full_scale.tolist()

    def set_rates(self, ramp_up_time_s: float, ramp_down_time_s: float) -> None:
        """Change the rate limits at run time (validated like :class:`GateSettings`)."""
        self.settings = GateSettings(ramp_up_time_s=ramp_up_time_s,
                                     ramp_down_time_s=ramp_down_time_s,
                                     max_dt_s=self.settings.max_dt_s)

    def set_power_limit(self, max_power_w: FloatArray) -> None:
        """Change the per-wheel power limit at run time (finite, > 0), W."""
        p = np.asarray(max_power_w, dtype=float)
        if p.shape != (self._n,) or not np.all(np.isfinite(p)) or np.any(p <= 0.0):
            raise InputError(f"power limits need {self._n} finite values > 0")
        self._max_power_w = p.copy()
        self._max_power_list = p.tolist()

    @property
    def max_power_w(self) -> FloatArray:
        return self._max_power_w.copy()

    @property
    def min_torque_nm(self) -> FloatArray:
        return self._min.copy()

    @property
    def max_torque_nm(self) -> FloatArray:
        return self._max.copy()

    def max_step_up_nm(self, dt_s: float) -> FloatArray:
        """How much a torque may grow in magnitude in ``dt_s`` (the allocator's rate limit)."""
        dt = min(max(dt_s, 0.0), self.settings.max_dt_s)
        return np.asarray(self._full_scale * dt / self.settings.ramp_up_time_s, dtype=float)

    # -- e-stop ------------------------------------------------------------------------------
    def set_emergency_stop(self, active: bool, reason: str = "") -> None:
        """Latch (``True``) or clear (``False``) the emergency stop."""
        self._estop = bool(active)
        self._estop_reason = reason or ("emergency stop" if active else "")

    @property
    def emergency_stop(self) -> bool:
        return self._estop

    @property
    def last_torque_nm(self) -> FloatArray:
        return self._last.copy()

    def reset(self) -> None:
        """Forget the last command (it is zero again) — e.g. after a drive reported zero."""
        self._last = np.zeros(self._n)
        self._last_t_s = None

    # -- the gate ----------------------------------------------------------------------------
    def apply(self, t_s: float, torque_nm: FloatArray, *, wheel_fresh: bool, demand_fresh: bool,
              wheel_speed_radps: FloatArray | None = None) -> TorqueCommand:
        """Gate one cycle's requested torques into the command that goes out."""
        reasons: list[str] = []
        target = np.asarray(torque_nm, dtype=float)
        if target.shape != (self._n,):
            reasons.append(f"allocator gave {target.shape} torques for {self._n} wheels")
            target = np.zeros(self._n)
        finite = np.isfinite(target)
        bad_any = not bool(finite.all())
        if bad_any:
            reasons.append(f"non-finite torque requested on wheels "
                           f"{np.flatnonzero(~finite).tolist()}")
        if not wheel_fresh:
            reasons.append("wheel states stale")
        if not demand_fresh:
            reasons.append("demand stale")
        if self._estop:
            reasons.append(self._estop_reason or "emergency stop")
        safe_state = (not wheel_fresh) or (not demand_fresh) or self._estop or bad_any
        if self._last_t_s is None or not math.isfinite(t_s):
            dt = self.settings.max_dt_s
        else:
            # Time going backwards or repeating: no time has passed, nothing may change
            # except towards zero at most one cycle's worth.
            dt = min(max(t_s - self._last_t_s, 0.0), self.settings.max_dt_s)
        if math.isfinite(t_s):
            self._last_t_s = t_s if self._last_t_s is None else max(self._last_t_s, t_s)
        # Per wheel on Python floats: on a handful of wheels that is several times cheaper
        # than the two dozen numpy calls the same logic takes on arrays.
        n = self._n
        want = [0.0] * n if safe_state else target.tolist()
        if wheel_speed_radps is None:
            caps = [math.inf] * n
        else:
            caps = [p / abs(w) if math.isfinite(w) and abs(w) > 1e-6 else math.inf
                    for p, w in zip(self._max_power_list,
                                    np.asarray(wheel_speed_radps, dtype=float).tolist(),
                                    strict=True)]
        out = self._rate_limit(want, caps, dt)
        self._last = out
        return TorqueCommand(t_s=float(t_s), torque_nm=out.copy(), safe_state=safe_state,
                             reasons=tuple(reasons))

    def _rate_limit(self, target: list[float], power_cap: list[float],
                    dt_s: float) -> FloatArray:
        """Absolute and power limits on ``target``, then the rate limit from the last
        command; one wheel at a time on Python floats."""
        ramp_up = self.settings.ramp_up_time_s
        ramp_down = self.settings.ramp_down_time_s
        # Within a hair of the step (clock round-off in dt), land exactly on the target: a
        # ramp to zero must end at 0.0, not at 1e-13.
        tol = 1.0 + 1e-6
        out: list[float] = []
        for t, last, cap, lo, hi, full in zip(target, self._last.tolist(), power_cap,
                                              self._min_list, self._max_list,
                                              self._full_scale_list, strict=True):
            t = min(max(t, lo), hi)
            t = min(max(t, -cap), cap)
            # Moving away from zero (same sign, larger magnitude) is limited by the up rate;
            # anything towards zero by the down rate.  A sign change goes through zero first.
            same_side = _sign(t) * _sign(last) >= 0.0
            if same_side and abs(t) > abs(last):
                up = full * dt_s / ramp_up
                step = t - last
                val = t if abs(step) <= up * tol else last + min(max(step, -up), up)
            else:
                down = full * dt_s / ramp_down
                shrink_to = t if same_side else 0.0
                step = shrink_to - last
                val = (shrink_to if abs(step) <= down * tol
                       else last + min(max(step, -down), down))
            # Never beyond the absolute limits, whatever the previous command was (the
            # limits may have been lowered at run time).
            out.append(min(max(val, lo), hi))
        return np.array(out, dtype=float)


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0
