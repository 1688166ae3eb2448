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
import numpy.typing as npt

from .core.jit import kernel
from .core.types import TorqueCommand, new_record
from .core.vehicle import FloatArray, VehicleParams
from .errors import InputError

#: stands in for the wheel speeds when none are known (the kernel does not read it then)
_NO_SPEEDS = np.zeros(0)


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
        self._step_up_key: tuple[float, float] | None = None
        self._step_up = np.zeros(self._n)
        self.set_limits(np.array(vehicle.min_torque_nm, dtype=float),
                        np.array(vehicle.max_torque_nm, dtype=float))
        self._last = np.zeros(self._n)
        self._last_t_s: float | None = None
        self._estop = False
        self._estop_reason = ""

    # -- configuration ---------------------------------------------------------------------
    def set_limits(self, min_torque_nm: FloatArray, max_torque_nm: FloatArray) -> None:
        """Change the absolute limits at run time (validated: finite, min ≤ 0 ≤ max)."""
        # Copies: the kernel reads these every cycle, so a caller's later edit of its own
        # array must not reach them unvalidated.
        lo = np.array(min_torque_nm, dtype=float)
        hi = np.array(max_torque_nm, dtype=float)
        if lo.shape != (self._n,) or hi.shape != (self._n,):
            raise InputError(f"torque limits need {self._n} values each")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InputError("torque limits must be finite")
        if np.any(lo > 0.0) or np.any(hi < 0.0):
            raise InputError("torque limits must satisfy min <= 0 <= max")
        hi.setflags(write=False)  # handed out by max_torque_view
        self._min = lo
        self._max = hi
        # Full scale for the rate limits: the larger of the two directions per wheel.
        self._full_scale = np.maximum(np.maximum(hi, -lo), 1e-9)
        self._step_up_key = None
        self._pack_limits()

    def _pack_limits(self) -> None:
        # The per-wheel limits as one block (rows: min, max, full scale, max power) for the
        # control cycle's fused gate call (pipeline_kernels.tail_kernel: one array argument
        # instead of four); remade whenever one of them changes, never edited.
        block = np.stack([self._min, self._max, self._full_scale, self._max_power_w])
        block.setflags(write=False)
        self._limits = block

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
        self._pack_limits()

    @property
    def max_power_w(self) -> FloatArray:
        return self._max_power_w.copy()

    @property
    def min_torque_nm(self) -> FloatArray:
        return self._min.copy()

    @property
    def max_torque_nm(self) -> FloatArray:
        return self._max.copy()

    @property
    def max_torque_view(self) -> FloatArray:
        """The upper torque limits themselves, read-only (no copy: the control cycle's monitor
        reads them every cycle; :meth:`set_limits` replaces the array, never edits it)."""
        return self._max

    def max_step_up_nm(self, dt_s: float) -> FloatArray:
        """How much a torque may grow in magnitude in ``dt_s`` (the allocator's rate limit)."""
        dt = min(max(dt_s, 0.0), self.settings.max_dt_s)
        # The pipeline asks every cycle with the same period: keep the array until the
        # period, the rate or the limits change.
        key = (dt, self.settings.ramp_up_time_s)
        if key != self._step_up_key:
            self._step_up = self._full_scale * dt / self.settings.ramp_up_time_s
            self._step_up_key = key
        return self._step_up.copy()

    def step_up_view(self, dt_s: float) -> FloatArray:
        """:meth:`max_step_up_nm` without the copy, for the control cycle's allocation
        problem: the array is replaced, never written into, when the period, the rate or the
        limits change (the allocators write into no problem array)."""
        dt = min(max(dt_s, 0.0), self.settings.max_dt_s)
        key = (dt, self.settings.ramp_up_time_s)
        if key != self._step_up_key:
            self._step_up = self._full_scale * dt / self.settings.ramp_up_time_s
            self._step_up_key = key
        return self._step_up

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
        n = self._n
        target = np.asarray(torque_nm, dtype=float)
        wrong_shape = target.shape != (n,)
        if wrong_shape:
            target = np.zeros(n)
        if wheel_speed_radps is None:
            speeds = _NO_SPEEDS
        else:
            speeds = np.asarray(wheel_speed_radps, dtype=float)
            # The kernel indexes without bounds checks: the length is checked here.
            if speeds.shape != (n,):
                raise InputError(f"SafetyGate.apply: {speeds.shape} wheel speeds for {n} "
                                 "wheels")
        stale_or_stop = (not wheel_fresh) or (not demand_fresh) or self._estop
        if self._last_t_s is None or not math.isfinite(t_s):
            dt = self.settings.max_dt_s
        else:
            # Time going backwards or repeating: no time has passed, nothing may change
            # except towards zero at most one cycle's worth.
            dt = min(max(t_s - self._last_t_s, 0.0), self.settings.max_dt_s)
        if math.isfinite(t_s):
            self._last_t_s = t_s if self._last_t_s is None else max(self._last_t_s, t_s)
        # Limits, power cap and rate limit in one compiled pass; the new command is written
        # over the last one in place.
        n_bad = gate_kernel(target, stale_or_stop, speeds, wheel_speed_radps is not None,
                            self._max_power_w, self._min, self._max, self._full_scale,
                            self._last, dt, self.settings.ramp_up_time_s,
                            self.settings.ramp_down_time_s)
        safe_state = stale_or_stop or n_bad > 0
        reasons: tuple[str, ...] = ()
        if safe_state or wrong_shape:
            reasons = self._reasons(torque_nm, target, wrong_shape, n_bad, wheel_fresh,
                                    demand_fresh)
        return new_record(TorqueCommand, {"t_s": float(t_s), "torque_nm": self._last.copy(),
                                           "safe_state": safe_state, "reasons": reasons})

    def _reasons(self, torque_nm: FloatArray, target: FloatArray, wrong_shape: bool,
                 n_bad: int, wheel_fresh: bool, demand_fresh: bool) -> tuple[str, ...]:
        reasons: list[str] = []
        if wrong_shape:
            reasons.append(f"allocator gave {np.shape(torque_nm)} torques for {self._n} wheels")
        if n_bad:
            reasons.append(f"non-finite torque requested on wheels "
                           f"{np.flatnonzero(~np.isfinite(target)).tolist()}")
        if not wheel_fresh:
            reasons.append("wheel states stale")
        if not demand_fresh:
            reasons.append("demand stale")
        if self._estop:
            reasons.append(self._estop_reason or "emergency stop")
        return tuple(reasons)


# Inputs are typed read-only so read-only arrays (the vehicle's) are taken as they are.
_IN = "Array(float64, 1, 'A', readonly=True)"


@kernel(f"int64({_IN}, boolean, {_IN}, boolean, {_IN}, {_IN}, {_IN}, {_IN}, float64[:], "
        "float64, float64, float64)")
def gate_kernel(target: npt.NDArray[np.float64], stale_or_stop: bool,
                wheel_speed_radps: npt.NDArray[np.float64], has_speeds: bool,
                max_power_w: npt.NDArray[np.float64], min_torque_nm: npt.NDArray[np.float64],
                max_torque_nm: npt.NDArray[np.float64], full_scale_nm: npt.NDArray[np.float64],
                last_nm: npt.NDArray[np.float64], dt_s: float, ramp_up_time_s: float,
                ramp_down_time_s: float) -> int:
    """Absolute and power limits on ``target``, then the rate limit from ``last_nm``, which
    is overwritten with the result.  The target is zero for every wheel when
    ``stale_or_stop`` or when any target is non-finite; returns how many were non-finite.
    All arrays have one entry per wheel (``wheel_speed_radps`` only when ``has_speeds``)."""
    n = last_nm.shape[0]
    # No bounds checks in compiled code: every per-wheel array must have n entries.
    if (target.shape[0] != n or max_power_w.shape[0] != n or min_torque_nm.shape[0] != n
            or max_torque_nm.shape[0] != n or full_scale_nm.shape[0] != n
            or (has_speeds and wheel_speed_radps.shape[0] != n)):
        raise InputError("gate_kernel: every per-wheel array needs one entry per wheel")
    n_bad = 0
    for i in range(n):
        if not np.isfinite(target[i]):
            n_bad += 1
    to_zero = stale_or_stop or n_bad > 0
    # Within a hair of the step (clock round-off in dt), land exactly on the target: a
    # ramp to zero must end at 0.0, not at 1e-13.
    tol = 1.0 + 1e-6
    for i in range(n):
        lo = min_torque_nm[i]
        hi = max_torque_nm[i]
        t = 0.0 if to_zero else target[i]
        t = min(max(t, lo), hi)
        if has_speeds:
            w = abs(wheel_speed_radps[i])
            # |T ω| ≤ P_max; no cap at (near) standstill or on a speed that is not a number.
            if np.isfinite(w) and w > 1e-6:
                cap = max_power_w[i] / w
                t = min(max(t, -cap), cap)
        last = last_nm[i]
        full = full_scale_nm[i]
        # Moving away from zero (same sign, larger magnitude) is limited by the up rate;
        # anything towards zero by the down rate.  A sign change goes through zero first.
        same_side = np.sign(t) * np.sign(last) >= 0.0
        if same_side and abs(t) > abs(last):
            up = full * dt_s / ramp_up_time_s
            step = t - last
            val = t if abs(step) <= up * tol else last + min(max(step, -up), up)
        else:
            down = full * dt_s / ramp_down_time_s
            shrink_to = t if same_side else 0.0
            step = shrink_to - last
            val = (shrink_to if abs(step) <= down * tol
                   else last + min(max(step, -down), down))
        # Never beyond the absolute limits, whatever the previous command was (the limits
        # may have been lowered at run time).
        last_nm[i] = min(max(val, lo), hi)
    return n_bad
