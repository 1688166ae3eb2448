"""The sensor gate's compiled state machine against the vectorised rules it replaced, on
random sequences (NaN samples, jumps, frozen and slow wheels, recoveries): the validity,
the reasons and every state array must be identical (only comparisons and one subtraction
per rule: no round-off)."""

from __future__ import annotations

import numpy as np

from wheel_power_manager.core.vehicle import BoolArray, FloatArray
from wheel_power_manager.estimation import EstimatorSettings
from wheel_power_manager.estimation import gating as gt


def _all(mask: BoolArray) -> bool:
    return bool(mask.all())


class OracleGate:
    """The vectorised WheelGate.judge the kernel replaced (verbatim but for names)."""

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
        every = _all(accepted)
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
        if _all(changed):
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

        if not _all(valid):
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


def _sequence(rng: np.random.Generator, run: int, k: int, raw: FloatArray
              ) -> tuple[float, FloatArray, BoolArray, BoolArray, FloatArray, float, float,
                         float]:
    """One cycle of a random scenario: wheels that agree with the speed, and in a window
    one fault per run (silent, jumping, slow, frozen), recovering afterwards."""
    t = 0.01 * (k + 1)
    speed = float(10.0 + 5.0 * np.sin(0.02 * k + run))
    raw[:] = speed / 0.5 * (1.0 + rng.normal(0.0, 0.01, 6))
    bad = run % 6
    fault = 50 <= k < 120
    kind = run % 4
    if fault and kind == 3:
        raw[bad] = 20.0  # frozen
    sample = raw.copy()
    sample[rng.random(6) < 0.05] = np.nan
    if fault and kind == 0:
        sample[bad] = np.nan  # silent: stale
    usable = np.isfinite(sample)
    jump = usable & (rng.random(6) < 0.02)
    if fault and kind == 1:
        jump[bad] = usable[bad]
    wsm = np.where(usable, sample * 0.5, np.nan)
    if fault and kind == 2:
        wsm[bad] = 0.2 * speed  # reads far too slow
    return (t, sample, usable, jump, wsm, speed, float(rng.uniform(0.01, 0.3)),
            float(rng.uniform(-2.0, 2.0)))


def test_gate_kernel_equals_the_vectorised_rules() -> None:
    s = EstimatorSettings()
    rng = np.random.default_rng(12)
    names = tuple(f"w{i}" for i in range(6))
    excluded = readmitted = 0
    for run in range(40):
        new, ref = gt.WheelGate(names, s), OracleGate(names, s)
        raw = np.zeros(6)
        for k in range(250):
            t, sample, usable, jump, wsm, speed, std, accel = _sequence(rng, run, k, raw)
            before = ref.valid.copy()
            want = ref.judge(t, sample, usable, jump, wsm, speed, std, accel)
            got = new.changes() if gt.gate_judge(
                new.m, new.cfg, t, sample, usable.astype(float), jump.astype(float), wsm,
                speed, std, accel) else []
            excluded += len(want)
            readmitted += int(np.count_nonzero(~before & ref.valid & (k > 0)))
            assert got == want
            m = new.m
            assert np.array_equal(m[gt.VALID] != 0.0, ref.valid)
            assert new.reason == ref.reason
            assert np.array_equal(m[gt.LAST_FRESH], ref.last_fresh_t)
            assert np.array_equal(m[gt.REJECTS], ref.rejects)
            for row, arr in ((gt.SLOW_SINCE, ref.slow_since), (gt.FROZEN_VALUE,
                             ref.frozen_value), (gt.FROZEN_SPEED, ref.frozen_speed),
                             (gt.AGREE_SINCE, ref.agree_since)):
                assert np.array_equal(m[row], arr, equal_nan=True)
            assert np.array_equal(m[gt.EVER_SEEN] != 0.0, ref.ever_seen)
    print("excluded", excluded, "readmitted", readmitted)
    assert excluded > 20 and readmitted > 20  # both transitions exercised
