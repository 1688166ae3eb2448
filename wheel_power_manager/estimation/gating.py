"""Sensor validation before anything reaches a filter.

Per wheel a small state machine decides whether the sensor is trusted (``valid``):

- a NaN sample is "no fresh sample"; none for ``wheel_stale_s`` → stale (excluded);
- a non-finite-but-not-NaN or absurd value (|ω| > limit) is rejected;
- a jump the wheel cannot physically make (innovation beyond ``max ω̇ · dt`` and the gate) is
  rejected; ``wheel_fail_count`` consecutive rejections → failed;
- a wheel reading far below the vehicle speed while the vehicle is not braking hard, for
  ``implausible_slow_s`` → failed (a driving wheel cannot turn slower than the ground);
- a raw value frozen while the vehicle speed changed by ``frozen_speed_change_mps`` → failed;
- a failed or stale wheel is re-admitted after agreeing with the fused speed for
  ``wheel_recover_s``.

Frame inputs are checked first: per-wheel shapes (:func:`per_wheel`), torques
(:func:`torque_inputs`) and the scalars — IMU, ground speed — (:func:`scalar_inputs`).
The common case (every wheel fine) costs a handful of vector operations: each rule is first
tested for all wheels at once and only walked wheel by wheel when it fires.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.types import SensorFrame
from ..core.vehicle import BoolArray, FloatArray
from ..errors import InputError
from .settings import EstimatorSettings


def all_true(mask: BoolArray) -> bool:
    """``mask.all()`` at a third of the cost (small arrays, called every cycle)."""
    return bool(int(np.count_nonzero(mask)) == int(mask.shape[0]))


def finite_in_range(value: float | None, limit: float) -> bool:
    """True for a finite number with ``|value| ≤ limit``."""
    return value is not None and math.isfinite(value) and bool(abs(value) <= limit)


class WheelGate:
    """Validity of every wheel-speed sensor (see module docstring)."""

    def __init__(self, names: tuple[str, ...], settings: EstimatorSettings) -> None:
        self.names = names
        self._s = settings
        n = len(names)
        self.valid = np.zeros(n, dtype=bool)
        self.reason = [""] * n
        self.last_fresh_t = np.full(n, -np.inf)
        self.rejects = np.zeros(n, dtype=np.int64)
        self.slow_since = np.full(n, np.nan)
        self.frozen_value = np.full(n, np.nan)
        self.frozen_speed = np.full(n, np.nan)
        self.agree_since = np.full(n, np.nan)
        self.ever_seen = np.zeros(n, dtype=bool)

    def screen(self, omega_radps: FloatArray) -> tuple[BoolArray, BoolArray]:
        """Split raw samples into (usable, absurd); NaN (no sample) is neither."""
        with np.errstate(invalid="ignore"):
            usable = np.abs(omega_radps) <= self._s.max_wheel_speed_radps
        absurd = ~usable & ~np.isnan(omega_radps)
        return usable, absurd

    def judge(self, t_s: float, raw_radps: FloatArray, usable: BoolArray, jump: BoolArray,
              wheel_speed_mps: FloatArray, speed_mps: float, speed_std_mps: float,
              accel_mps2: float) -> list[str]:
        """Update validity with this cycle's evidence; returns newly raised warnings.

        ``usable``: fresh, finite, in range.  ``jump``: usable but rejected by the wheel's own
        filter.  ``wheel_speed_mps``: ``ω r`` of the raw sample on the vehicle x axis (NaN if
        none).  ``speed_mps``: the fused vehicle speed predicted for this cycle.
        """
        s = self._s
        never = usable & ~self.ever_seen
        if np.count_nonzero(never):
            # A sensor heard from for the first time is trusted until proven otherwise.
            self.valid |= never
        accepted = usable & ~jump
        n = accepted.shape[0]
        every = all_true(accepted)
        # (All accepted is the usual cycle: np.where is the dearest call on short arrays.)
        self.last_fresh_t = (np.full(n, t_s) if every
                             else np.where(accepted, t_s, self.last_fresh_t))
        self.ever_seen |= accepted
        # A sample that came but was not accepted counts against the sensor; none resets.
        self.rejects = (np.zeros(n, dtype=np.int64) if every
                        else np.where(accepted, 0, self.rejects + ~np.isnan(raw_radps)))
        valid = self.valid
        fail = valid & (((t_s - self.last_fresh_t) > s.wheel_stale_s)
                        | (self.rejects >= s.wheel_fail_count))

        speed = abs(speed_mps)
        with np.errstate(invalid="ignore"):
            if speed > 3.0 and speed_std_mps < 0.2 * speed and accel_mps2 > -3.0:
                slow = usable & (np.abs(wheel_speed_mps) < s.implausible_slow_fraction * speed)
            else:
                slow = np.zeros_like(usable)
            changed = usable & (raw_radps != self.frozen_value)
        if np.count_nonzero(slow) or np.count_nonzero(~np.isnan(self.slow_since)):
            self.slow_since[~slow] = np.nan
            newly = slow & np.isnan(self.slow_since)
            self.slow_since[newly] = t_s
            fail |= valid & slow & ((t_s - self.slow_since) >= s.implausible_slow_s)
        if all_true(changed):
            self.frozen_value = np.array(raw_radps, dtype=float)
            self.frozen_speed = np.full(n, speed_mps)
        else:
            self.frozen_value = np.where(changed, raw_radps, self.frozen_value)
            self.frozen_speed = np.where(changed, speed_mps, self.frozen_speed)
        frozen = usable & ~changed
        if np.count_nonzero(frozen):
            frozen &= np.abs(speed_mps - self.frozen_speed) > s.frozen_speed_change_mps
            fail |= valid & frozen

        warnings: list[str] = []
        if np.count_nonzero(fail):
            for i in np.flatnonzero(fail):
                why = self._why(int(i), t_s, slow, frozen)
                valid[i] = False
                self.reason[i] = why
                self.agree_since[i] = np.nan
                warnings.append(f"wheel {self.names[i]} excluded: {why}")

        if not all_true(valid):
            self._readmit(t_s, accepted & ~frozen & ~slow, wheel_speed_mps, speed_mps,
                          speed_std_mps)
        return warnings

    def _why(self, i: int, t_s: float, slow: BoolArray, frozen: BoolArray) -> str:
        s = self._s
        if t_s - self.last_fresh_t[i] > s.wheel_stale_s:
            return "stale (no fresh sample)"
        if self.rejects[i] >= s.wheel_fail_count:
            return "implausible samples (absurd or jumping)"
        if slow[i]:
            return "reads far below the vehicle speed while not braking"
        if frozen[i]:
            return "value frozen while the vehicle speed changed"
        return "implausible"

    def _readmit(self, t_s: float, candidate: BoolArray, wheel_speed_mps: FloatArray,
                 speed_mps: float, speed_std_mps: float) -> None:
        tol = 3.0 * speed_std_mps + 0.1 * abs(speed_mps) + 0.3
        with np.errstate(invalid="ignore"):
            agree = candidate & ~self.valid & (np.abs(wheel_speed_mps - speed_mps) <= tol)
        self.agree_since[~agree] = np.nan
        start = agree & np.isnan(self.agree_since)
        self.agree_since[start] = t_s
        readmit = agree & (t_s - self.agree_since >= self._s.wheel_recover_s)
        if np.count_nonzero(readmit):
            self.valid[readmit] = True
            self.rejects[readmit] = 0
            for i in np.flatnonzero(readmit):
                self.reason[i] = ""

    def first_contact(self, t_s: float, usable: BoolArray) -> None:
        """At start-up every wheel with a usable sample is trusted until proven otherwise."""
        self.valid |= usable & ~self.ever_seen
        self.ever_seen |= usable
        self.last_fresh_t[usable] = t_s
        self.frozen_value[usable] = np.nan

    def excluded_warnings(self) -> list[str]:
        """One line per wheel currently excluded (repeated every cycle it stays excluded)."""
        if all_true(self.valid):
            return []
        return [f"wheel {self.names[i]} invalid: {self.reason[i] or 'no sample yet'}"
                for i in np.flatnonzero(~self.valid)]


# --------------------------------------------------------------------------- frame inputs
#: |yaw rate| above this is absurd for a ground vehicle, rad/s
MAX_YAW_RATE_RADPS = 5.0


def per_wheel(arr: FloatArray | None, n: int, name: str) -> FloatArray:
    """A per-wheel array of length n (all NaN when absent); a wrong shape is malformed
    input (:class:`InputError`), not bad data: the caller wired the wrong vehicle."""
    if arr is None:
        return np.full(n, np.nan)
    a = np.asarray(arr, dtype=float)
    if a.shape != (n,):
        raise InputError(f"SensorFrame.{name}: shape {a.shape}, expected ({n},)")
    return a


def torque_inputs(frame: SensorFrame, applied: FloatArray | None, n: int,
                  limit_nm: FloatArray) -> FloatArray:
    """Measured torque, else the applied one, N·m; NaN where unknown.  A torque far beyond
    the actuator (``limit_nm``) is a corrupt sample and is treated as unknown."""
    tq = per_wheel(frame.wheel_torque_nm, n, "wheel_torque_nm")
    if applied is not None:
        ap = np.asarray(applied, dtype=float)
        if ap.shape != (n,):
            raise InputError(f"applied_torque_nm: shape {ap.shape}, expected ({n},)")
        missing = np.isnan(tq)
        tq = np.array(ap, dtype=float) if all_true(missing) else np.where(missing, ap, tq)
    ok = np.abs(tq) <= limit_nm
    return tq if all_true(ok) else np.where(ok, tq, np.nan)


def scalar_inputs(frame: SensorFrame, s: EstimatorSettings, warnings: list[str]
                  ) -> tuple[float | None, float | None, float | None, float | None]:
    """(a_x, a_y, yaw rate, ground speed) that pass their checks, None otherwise (with a
    warning for a value that was there but unusable)."""
    ax = ay = yaw = ground = None
    if frame.accel_mps2 is not None:
        acc = np.asarray(frame.accel_mps2, dtype=float).reshape(-1)
        if acc.shape[0] >= 2 and finite_in_range(float(acc[0]), s.max_accel_mps2):
            ax = float(acc[0])
            if finite_in_range(float(acc[1]), s.max_accel_mps2):
                ay = float(acc[1])
        else:
            warnings.append("IMU acceleration rejected (non-finite, absurd or malformed)")
    if frame.gyro_radps is not None:
        gyr = np.asarray(frame.gyro_radps, dtype=float).reshape(-1)
        if gyr.shape[0] == 3 and finite_in_range(float(gyr[2]), MAX_YAW_RATE_RADPS):
            yaw = float(gyr[2])
        else:
            warnings.append("IMU yaw rate rejected (non-finite, absurd or malformed)")
    if frame.ground_speed_mps is not None:
        if finite_in_range(float(frame.ground_speed_mps), s.max_ground_speed_mps):
            ground = float(frame.ground_speed_mps)
        else:
            warnings.append(f"ground speed {frame.ground_speed_mps!r} rejected (absurd)")
    return ax, ay, yaw, ground
