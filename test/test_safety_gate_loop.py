"""The gate's per-wheel loop against the same rules written on whole arrays (the form the
gate had before it was rewritten for speed), on random command sequences."""

from __future__ import annotations

import numpy as np

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.safety import SafetyGate

V = load_vehicle("man_10t_8x8")


class ArrayGate:
    """Limits, power cap and rate limit on numpy arrays: the reference."""

    def __init__(self, gate: SafetyGate) -> None:
        self.lo = gate.min_torque_nm
        self.hi = gate.max_torque_nm
        self.p = gate.max_power_w
        self.full = np.maximum(np.maximum(self.hi, -self.lo), 1e-9)
        self.up_s = gate.settings.ramp_up_time_s
        self.down_s = gate.settings.ramp_down_time_s
        self.max_dt = gate.settings.max_dt_s
        self.last = np.zeros(V.n_wheels)
        self.last_t: float | None = None

    def apply(self, t: float, torque: np.ndarray, safe: bool, w: np.ndarray | None) -> np.ndarray:
        target = np.where(np.isfinite(torque), torque, 0.0)
        if safe or not np.all(np.isfinite(torque)):
            target = np.zeros(V.n_wheels)
        target = np.clip(target, self.lo, self.hi)
        if w is not None:
            wa = np.abs(w)
            ok = np.isfinite(wa) & (wa > 1e-6)
            cap = np.where(ok, self.p / np.where(ok, wa, 1.0), np.inf)
            target = np.clip(target, -cap, cap)
        dt = self.max_dt if self.last_t is None else min(max(t - self.last_t, 0.0), self.max_dt)
        self.last_t = t if self.last_t is None else max(self.last_t, t)
        up = self.full * dt / self.up_s
        down = self.full * dt / self.down_s
        last = self.last
        same = np.sign(target) * np.sign(last) >= 0.0
        growing = same & (np.abs(target) > np.abs(last))
        shrink_to = np.where(same, target, 0.0)
        tol = 1.0 + 1e-6
        sd = shrink_to - last
        shrunk = np.where(np.abs(sd) <= down * tol, shrink_to, last + np.clip(sd, -down, down))
        su = target - last
        grown = np.where(np.abs(su) <= up * tol, target, last + np.clip(su, -up, up))
        self.last = np.clip(np.where(growing, grown, shrunk), self.lo, self.hi)
        return self.last


def test_loop_gate_equals_the_array_rules() -> None:
    rng = np.random.default_rng(0)
    for _ in range(100):
        gate = SafetyGate(V)
        ref = ArrayGate(gate)
        t = 0.0
        for _ in range(40):
            t += float(rng.choice([0.01, 0.0, -0.01, 0.1]))
            tq = rng.uniform(-1, 1, V.n_wheels) * V.max_torque_nm * rng.choice([0.1, 1.0, 2.0])
            if rng.random() < 0.1:
                tq[rng.integers(V.n_wheels)] = np.nan
            w = rng.uniform(-50, 50, V.n_wheels) if rng.random() < 0.7 else None
            if w is not None and rng.random() < 0.3:
                w[0] = float(rng.choice([0.0, np.inf, np.nan]))
            fresh = bool(rng.random() < 0.9)
            out = gate.apply(t, tq, wheel_fresh=fresh, demand_fresh=True, wheel_speed_radps=w)
            expected = ref.apply(t, tq, not fresh, w)
            assert np.array_equal(out.torque_nm, expected)
