"""The gate's compiled kernel against the same rules written on whole arrays (the form the
gate had before it became a per-wheel loop, then a kernel), on random command sequences with
limits, power limits and rates changed at run time.  Every operation is the same IEEE
operation in the same order, so the two must agree exactly."""

from __future__ import annotations

import numpy as np
import pytest

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.errors import InputError
from wheel_power_manager.safety import SafetyGate

V = load_vehicle("man_10t_8x8")


class ArrayGate:
    """Limits, power cap and rate limit on numpy arrays: the reference."""

    def __init__(self, gate: SafetyGate) -> None:
        self.set_limits(gate.min_torque_nm, gate.max_torque_nm)
        self.p = gate.max_power_w
        self.up_s = gate.settings.ramp_up_time_s
        self.down_s = gate.settings.ramp_down_time_s
        self.max_dt = gate.settings.max_dt_s
        self.last = np.zeros(V.n_wheels)
        self.last_t: float | None = None

    def set_limits(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.lo = lo.copy()
        self.hi = hi.copy()
        self.full = np.maximum(np.maximum(self.hi, -self.lo), 1e-9)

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


def test_gate_kernel_equals_the_array_rules() -> None:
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
            if rng.random() < 0.05:  # limits lowered or raised at run time
                scale = rng.uniform(0.1, 1.0, V.n_wheels)
                lo, hi = V.min_torque_nm * scale, V.max_torque_nm * scale
                gate.set_limits(lo, hi)
                ref.set_limits(lo, hi)
            if rng.random() < 0.05:
                p = V.max_power_w * rng.uniform(0.2, 1.5, V.n_wheels)
                gate.set_power_limit(p)
                ref.p = p.copy()
            if rng.random() < 0.05:
                up_s, down_s = float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.01, 0.2))
                gate.set_rates(up_s, down_s)
                ref.up_s, ref.down_s = up_s, down_s
            fresh = bool(rng.random() < 0.9)
            out = gate.apply(t, tq, wheel_fresh=fresh, demand_fresh=True, wheel_speed_radps=w)
            expected = ref.apply(t, tq, not fresh, w)
            assert np.array_equal(out.torque_nm, expected)
            assert np.array_equal(gate.last_torque_nm, expected)


def test_limits_are_the_gates_own_copies() -> None:
    gate = SafetyGate(V)
    lo, hi = V.min_torque_nm * 1.0, V.max_torque_nm * 1.0
    gate.set_limits(lo, hi)
    hi *= 10.0  # the caller's array changes later: the gate's limit must not
    for k in range(200):
        c = gate.apply(0.01 * k, np.full(V.n_wheels, 1e6), wheel_fresh=True, demand_fresh=True)
    assert np.all(c.torque_nm <= V.max_torque_nm)


def test_read_only_inputs_and_wrong_speed_count() -> None:
    gate = SafetyGate(V)
    tq = np.full(V.n_wheels, 100.0)
    w = np.full(V.n_wheels, 10.0)
    tq.setflags(write=False)
    w.setflags(write=False)
    c = gate.apply(0.0, tq, wheel_fresh=True, demand_fresh=True, wheel_speed_radps=w)
    assert np.all(np.isfinite(c.torque_nm)) and not c.safe_state
    # A command handed out is a copy: editing it cannot change the next rate limit.
    c.torque_nm[:] = 1e9
    assert np.all(gate.last_torque_nm < 1e9)
    with pytest.raises(InputError):
        gate.apply(0.01, tq, wheel_fresh=True, demand_fresh=True, wheel_speed_radps=w[:3])
