"""The safety gate: limits, rate limits (up slow, down fast), staleness ramp, e-stop latch."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core.types import TorqueCommand
from wheel_power_manager.errors import InputError
from wheel_power_manager.safety import GateSettings, SafetyGate

V = load_vehicle("hmmwv_4x4")  # ±4000 N m per wheel, 35 kW
GS = GateSettings(ramp_up_time_s=0.25, ramp_down_time_s=0.05, max_dt_s=0.05)
DT = 0.01


def gate() -> SafetyGate:
    return SafetyGate(V, GS)


def run(g: SafetyGate, target: np.ndarray, steps: int, t0: float = 0.0,
        **kw: bool) -> list[TorqueCommand]:
    fresh = {"wheel_fresh": True, "demand_fresh": True} | kw
    return [g.apply(t0 + DT * (k + 1), target, wheel_fresh=fresh["wheel_fresh"],
                    demand_fresh=fresh["demand_fresh"]) for k in range(steps)]


def test_ramp_up_is_slow_and_exact() -> None:
    g = gate()
    g.apply(0.0, np.zeros(4), wheel_fresh=True, demand_fresh=True)
    out = run(g, np.full(4, 4000.0), 10)
    # full scale 4000 N m in 0.25 s → 160 N m per 10 ms cycle
    np.testing.assert_allclose([c.torque_nm[0] for c in out], 160.0 * np.arange(1, 11))
    assert not any(c.safe_state for c in out)


def test_stale_wheels_ramp_to_zero_fast_and_say_why() -> None:
    g = gate()
    g.apply(0.0, np.zeros(4), wheel_fresh=True, demand_fresh=True)
    run(g, np.full(4, 4000.0), 40)  # reach full torque
    assert g.last_torque_nm[0] == pytest.approx(4000.0)
    out = run(g, np.full(4, 4000.0), 5, t0=0.4, wheel_fresh=False)
    # down rate 4000 N m / 0.05 s → 800 N m per cycle: zero after 5 cycles
    np.testing.assert_allclose([c.torque_nm[0] for c in out], [3200, 2400, 1600, 800, 0])
    assert all(c.safe_state and "wheel states stale" in c.reasons for c in out)


def test_estop_latches_until_cleared() -> None:
    g = gate()
    g.apply(0.0, np.zeros(4), wheel_fresh=True, demand_fresh=True)
    run(g, np.full(4, 1000.0), 20)
    g.set_emergency_stop(True, "operator pressed e-stop")
    out = run(g, np.full(4, 1000.0), 20, t0=0.2)
    assert out[-1].torque_nm.tolist() == [0.0] * 4
    assert "operator pressed e-stop" in out[-1].reasons
    g.set_emergency_stop(False)
    out = run(g, np.full(4, 1000.0), 2, t0=0.4)
    assert out[-1].torque_nm[0] == pytest.approx(320.0) and not out[-1].safe_state


def test_sign_change_goes_through_zero_at_down_rate() -> None:
    g = gate()
    g.apply(0.0, np.zeros(4), wheel_fresh=True, demand_fresh=True)
    run(g, np.full(4, 1000.0), 10)
    out = run(g, np.full(4, -1000.0), 3, t0=0.1)
    # 1000 → 200 (down 800) → 0 (down, stops at zero) → −160 (up rate in the new direction)
    np.testing.assert_allclose([c.torque_nm[0] for c in out], [200.0, 0.0, -160.0])


def test_non_finite_and_wrong_shape_are_zeroed() -> None:
    g = gate()
    c = g.apply(0.0, np.array([np.nan, np.inf, 100.0, 100.0]), wheel_fresh=True, demand_fresh=True)
    assert np.all(np.isfinite(c.torque_nm)) and c.safe_state
    assert any("non-finite" in r for r in c.reasons)
    c = g.apply(0.01, np.ones(3), wheel_fresh=True, demand_fresh=True)
    assert c.torque_nm.shape == (4,) and any("3" in r or "(3,)" in r for r in c.reasons)


def test_power_limit_and_runtime_limits() -> None:
    g = gate()
    g.apply(0.0, np.zeros(4), wheel_fresh=True, demand_fresh=True)
    w = np.full(4, 20.0)  # rad/s → 35 kW / 20 = 1750 N m
    for k in range(60):
        c = g.apply(DT * (k + 1), np.full(4, 4000.0), wheel_fresh=True, demand_fresh=True,
                    wheel_speed_radps=w)
    np.testing.assert_allclose(c.torque_nm, 1750.0)
    g.set_limits(np.full(4, -500.0), np.full(4, 500.0))
    c = g.apply(1.0, np.full(4, 4000.0), wheel_fresh=True, demand_fresh=True)
    np.testing.assert_allclose(c.torque_nm, 500.0)  # lowered limits apply at once
    with pytest.raises(InputError):
        g.set_limits(np.full(4, 10.0), np.full(4, 500.0))
    with pytest.raises(InputError):
        g.set_limits(np.full(4, -1.0), np.full(4, np.nan))


def test_time_backwards_cannot_open_the_rate_limit() -> None:
    g = gate()
    g.apply(1.0, np.zeros(4), wheel_fresh=True, demand_fresh=True)
    c = g.apply(0.5, np.full(4, 4000.0), wheel_fresh=True, demand_fresh=True)
    assert c.torque_nm[0] == 0.0
    c = g.apply(100.0, np.full(4, 4000.0), wheel_fresh=True, demand_fresh=True)
    assert c.torque_nm[0] == pytest.approx(4000.0 * GS.max_dt_s / GS.ramp_up_time_s)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64),
                                   min_size=4, max_size=4),
                          st.floats(-0.1, 0.2), st.booleans(), st.booleans()),
                min_size=1, max_size=40))
def test_commands_always_finite_and_in_limits(seq: list) -> None:  # type: ignore[type-arg]
    g = gate()
    t = 0.0
    for torques, dt, wf, df in seq:
        t += dt
        c = g.apply(t, np.array(torques), wheel_fresh=wf, demand_fresh=df)
        assert np.all(np.isfinite(c.torque_nm))
        assert np.all(c.torque_nm <= V.max_torque_nm) and np.all(c.torque_nm >= V.min_torque_nm)
