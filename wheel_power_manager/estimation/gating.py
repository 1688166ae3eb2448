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
The state machine runs as one compiled kernel over the rows of :attr:`WheelGate.m`
(:func:`gate_judge`); Python only builds the warning text when a wheel changes state.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.jit import kernel
from ..core.types import SensorFrame
from ..core.vehicle import BoolArray, FloatArray
from ..errors import InputError
from .settings import EstimatorSettings
from .wheels import Mat, rows


def finite_in_range(value: float | None, limit: float) -> bool:
    """True for a finite number with ``|value| ≤ limit``."""
    return value is not None and math.isfinite(value) and bool(abs(value) <= limit)


# WheelGate.m rows (flags as 0/1, times in s, NaN = not set)
VALID, LAST_FRESH, REJECTS, SLOW_SINCE, FROZEN_VALUE, FROZEN_SPEED, AGREE_SINCE, EVER_SEEN, \
    WHY = range(9)
N_GATE = 9
#: WheelGate.m[WHY] after gate_judge(): why a wheel was excluded this cycle, or READMITTED
WHY_NONE, WHY_STALE, WHY_REJECTS, WHY_SLOW, WHY_FROZEN, WHY_OTHER, WHY_READMITTED = range(7)
WHY_TEXT = ("", "stale (no fresh sample)", "implausible samples (absurd or jumping)",
            "reads far below the vehicle speed while not braking",
            "value frozen while the vehicle speed changed", "implausible")
# GateConfig vector (settings the kernel reads)
G_STALE, G_FAIL_COUNT, G_SLOW_FRAC, G_SLOW_S, G_FROZEN_DV, G_RECOVER_S = range(6)
N_GATE_CFG = 6


@kernel("int64(float64[:,:], float64[:], float64, float64[:], float64[:], float64[:], "
        "float64[:], float64, float64, float64)")
def gate_judge(g: Mat, cfg: Mat, t: float, raw: Mat, usable: Mat, jump: Mat, wsm: Mat,
               speed_mps: float, speed_std: float, accel: float) -> int:
    """Update validity with this cycle's evidence (module docstring); returns how many
    wheels were excluded or re-admitted (``g[WHY]`` says which and why).

    ``usable``: fresh, finite, in range (1/0).  ``jump``: usable but rejected by the wheel's
    own filter (1/0).  ``wsm``: ``ω r`` of the raw sample on the vehicle x axis, m/s (NaN if
    none).  ``speed_mps``/``speed_std``: the fused vehicle speed predicted for this cycle."""
    n = g.shape[1]
    speed = abs(speed_mps)
    slow_ok = speed > 3.0 and speed_std < 0.2 * speed and accel > -3.0
    changes = 0
    all_valid = True
    candidate = np.zeros(n, dtype=np.bool_)  # for re-admission
    for i in range(n):
        g[WHY, i] = WHY_NONE
        use = usable[i] != 0.0
        if use and g[EVER_SEEN, i] == 0.0:
            # A sensor heard from for the first time is trusted until proven otherwise.
            g[VALID, i] = 1.0
        accepted = use and jump[i] == 0.0
        if accepted:
            g[LAST_FRESH, i] = t
            g[EVER_SEEN, i] = 1.0
            g[REJECTS, i] = 0.0
        elif not math.isnan(raw[i]):
            # A sample that came but was not accepted counts against the sensor.
            g[REJECTS, i] += 1.0
        valid = g[VALID, i] != 0.0
        stale = t - g[LAST_FRESH, i] > cfg[G_STALE]
        rejected = g[REJECTS, i] >= cfg[G_FAIL_COUNT]
        slow = slow_ok and use and abs(wsm[i]) < cfg[G_SLOW_FRAC] * speed
        slow_fail = False
        if not slow:
            g[SLOW_SINCE, i] = np.nan
        else:
            if math.isnan(g[SLOW_SINCE, i]):
                g[SLOW_SINCE, i] = t
            slow_fail = t - g[SLOW_SINCE, i] >= cfg[G_SLOW_S]
        changed = use and raw[i] != g[FROZEN_VALUE, i]
        if changed:
            g[FROZEN_VALUE, i] = raw[i]
            g[FROZEN_SPEED, i] = speed_mps
        frozen = (use and not changed
                  and abs(speed_mps - g[FROZEN_SPEED, i]) > cfg[G_FROZEN_DV])
        if valid and (stale or rejected or slow_fail or frozen):
            if stale:
                why = WHY_STALE
            elif rejected:
                why = WHY_REJECTS
            elif slow:
                why = WHY_SLOW
            elif frozen:
                why = WHY_FROZEN
            else:
                why = WHY_OTHER
            g[WHY, i] = why
            g[VALID, i] = 0.0
            g[AGREE_SINCE, i] = np.nan
            changes += 1
        all_valid = all_valid and g[VALID, i] != 0.0
        candidate[i] = accepted and not frozen and not slow
    if all_valid:
        return changes
    tol = 3.0 * speed_std + 0.1 * abs(speed_mps) + 0.3
    for i in range(n):
        agree = (candidate[i] and g[VALID, i] == 0.0
                 and abs(wsm[i] - speed_mps) <= tol)
        if not agree:
            g[AGREE_SINCE, i] = np.nan
            continue
        if math.isnan(g[AGREE_SINCE, i]):
            g[AGREE_SINCE, i] = t
        if t - g[AGREE_SINCE, i] >= cfg[G_RECOVER_S]:
            g[VALID, i] = 1.0
            g[REJECTS, i] = 0.0
            g[WHY, i] = WHY_READMITTED
            changes += 1
    return changes


class WheelGate:
    """Validity of every wheel-speed sensor (see module docstring)."""

    def __init__(self, names: tuple[str, ...], settings: EstimatorSettings,
                 storage: Mat | None = None) -> None:
        self.names = names
        self._s = settings
        n = len(names)
        self.m = rows(storage, N_GATE, n)
        self.m[LAST_FRESH] = -np.inf
        self.m[[SLOW_SINCE, FROZEN_VALUE, FROZEN_SPEED, AGREE_SINCE]] = np.nan
        self.reason = [""] * n
        self.cfg = np.array([settings.wheel_stale_s, settings.wheel_fail_count,
                             settings.implausible_slow_fraction, settings.implausible_slow_s,
                             settings.frozen_speed_change_mps, settings.wheel_recover_s],
                            dtype=float)

    @property
    def valid(self) -> BoolArray:
        return np.asarray(self.m[VALID] != 0.0)

    def changes(self) -> list[str]:
        """Reasons and warnings for the wheels :func:`gate_judge` excluded or re-admitted."""
        warnings: list[str] = []
        for i, why in enumerate(self.m[WHY].tolist()):
            if why == WHY_READMITTED:
                self.reason[i] = ""
            elif why != WHY_NONE:
                self.reason[i] = WHY_TEXT[int(why)]
                warnings.append(f"wheel {self.names[i]} excluded: {self.reason[i]}")
        return warnings

    def first_contact(self, t_s: float, usable: BoolArray) -> None:
        """At start-up every wheel with a usable sample is trusted until proven otherwise."""
        m = self.m
        m[VALID] = np.where(usable & (m[EVER_SEEN] == 0.0), 1.0, m[VALID])
        m[EVER_SEEN] = np.where(usable, 1.0, m[EVER_SEEN])
        m[LAST_FRESH] = np.where(usable, t_s, m[LAST_FRESH])
        m[FROZEN_VALUE] = np.where(usable, np.nan, m[FROZEN_VALUE])

    def excluded_warnings(self) -> list[str]:
        """One line per wheel currently excluded (repeated every cycle it stays excluded)."""
        return [f"wheel {self.names[i]} invalid: {self.reason[i] or 'no sample yet'}"
                for i in np.flatnonzero(~self.valid)]


# --------------------------------------------------------------------------- frame inputs
#: |yaw rate| above this is absurd for a ground vehicle, rad/s
MAX_YAW_RATE_RADPS = 5.0
IMU_REJECTED = "IMU acceleration rejected (non-finite, absurd or malformed)"
YAW_REJECTED = "IMU yaw rate rejected (non-finite, absurd or malformed)"


def per_wheel(arr: FloatArray | None, n: int, name: str,
              absent: FloatArray | None = None) -> FloatArray:
    """A per-wheel array of length n (``absent``, or all NaN, when there is none); a wrong
    shape is malformed input (:class:`InputError`), not bad data: the caller wired the wrong
    vehicle."""
    if arr is None:
        return np.full(n, np.nan) if absent is None else absent
    a = np.asarray(arr, dtype=float)
    if a.shape != (n,):
        raise InputError(f"SensorFrame.{name}: shape {a.shape}, expected ({n},)")
    return a


def torque_inputs(frame: SensorFrame, applied: FloatArray | None, n: int,
                  absent: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(measured, applied) torques, N·m, shape-checked; ``absent`` (all NaN) for either
    when not given.  ``cycle.screen_inputs`` merges them (measured, else applied) and
    treats a torque far beyond the actuator as unknown."""
    tq = per_wheel(frame.wheel_torque_nm, n, "wheel_torque_nm", absent)
    if applied is None:
        return tq, absent
    ap = np.asarray(applied, dtype=float)
    if ap.shape != (n,):
        raise InputError(f"applied_torque_nm: shape {ap.shape}, expected ({n},)")
    return tq, ap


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
            warnings.append(IMU_REJECTED)
    if frame.gyro_radps is not None:
        gyr = np.asarray(frame.gyro_radps, dtype=float).reshape(-1)
        if gyr.shape[0] == 3 and finite_in_range(float(gyr[2]), MAX_YAW_RATE_RADPS):
            yaw = float(gyr[2])
        else:
            warnings.append(YAW_REJECTED)
    if frame.ground_speed_mps is not None:
        if finite_in_range(float(frame.ground_speed_mps), s.max_ground_speed_mps):
            ground = float(frame.ground_speed_mps)
        else:
            warnings.append(f"ground speed {frame.ground_speed_mps!r} rejected (absurd)")
    return ax, ay, yaw, ground
