"""The whole control cycle in one process: estimate → inverse dynamics → allocate → gate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wheel_power_manager.allocation import AllocatorSettings
from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import AllocationStatus, Demand, SensorFrame
from wheel_power_manager.diagnostics import OK, STALE
from wheel_power_manager.errors import InputError
from wheel_power_manager.pipeline import Pipeline, PipelineSettings

V = load_vehicle("man_10t_8x8")
TERRAIN = uniform_terrain(load_surfaces()["concrete"], V.n_wheels)
DT = 0.01


def frame(t: float, speed: float, slip: float = 0.01, accel: float = 0.0) -> SensorFrame:
    w = speed / (V.rolling_radius_m * (1.0 - slip))
    return SensorFrame(t_s=t, wheel_speed_radps=w, wheel_torque_nm=np.full(V.n_wheels, np.nan),
                       accel_mps2=np.array([accel, 0.0, 9.80665]),
                       gyro_radps=np.zeros(3), ground_speed_mps=speed)


def drive(p: Pipeline, seconds: float, accel: float, speed: float = 5.0, t0: float = 0.0):  # type: ignore[no-untyped-def]
    """A consistent world: the vehicle really accelerates as demanded (level road)."""
    out = None
    for k in range(round(seconds / DT)):
        t = t0 + k * DT
        out = p.step(t, frame(t, speed + accel * (t - t0), accel=accel),
                     Demand(t_s=t, accel_x_mps2=accel))
    return out


def test_commands_follow_the_inverse_dynamics() -> None:
    p = Pipeline(V, TERRAIN, PipelineSettings(strategy="optimal"))
    out = drive(p, 2.0, accel=1.0)
    assert out is not None
    assert out.allocation.status in (AllocationStatus.OPTIMAL, AllocationStatus.SATURATED)
    # After the ramp the wheels push what eq. 20 asks: m a δ_r + Σ f R_z + D_a
    force = float(np.sum(out.command.torque_nm / out.estimate.rolling_radius_m))
    assert force == pytest.approx(out.traction.total_force_n, rel=0.02)
    e = out.estimate
    # eq. 20 with the estimator's view of the world (speed, grade, loads), by hand:
    expected = (V.mass_kg * 1.0 * V.rotating_mass_factor + V.weight_n * np.sin(e.grade_rad)
                + 0.010 * float(np.sum(e.normal_load_n)) + 0.5 * 1.225 * 6.4 * e.speed_mps**2)
    assert out.traction.total_force_n == pytest.approx(expected, rel=1e-9)
    assert abs(e.grade_rad) < 0.01  # the world is level
    assert e.speed_mps == pytest.approx(7.0, abs=0.05)
    assert not out.command.safe_state
    assert all(np.isfinite(out.command.torque_nm))
    assert np.all(out.command.torque_nm <= V.max_torque_nm)
    assert 0.0 < out.balance.slip_efficiency <= 1.0
    assert out.consumption_per_km > 0.0 and np.isfinite(out.consumption_per_km)
    assert out.mobility.can_move
    assert {d.name for d in out.diagnostics} >= {"estimator", "allocator", "safety_gate"}


def test_stale_wheel_states_ramp_to_zero_within_the_stated_time() -> None:
    p = Pipeline(V, TERRAIN)
    out = drive(p, 1.0, accel=1.0)
    assert out is not None and np.all(out.command.torque_nm > 0)
    t = 1.0
    # No more wheel states: stale after 5 periods (50 ms), then down at full scale / 50 ms.
    times = []
    for k in range(30):
        out = p.step(t + k * DT, None, Demand(t_s=t + k * DT, accel_x_mps2=1.0))
        times.append((out.t_s, bool(np.all(out.command.torque_nm == 0.0)), out.command.safe_state))
    first_safe = next(tt for tt, _, safe in times if safe)
    first_zero = next(tt for tt, zero, _ in times if zero)
    assert first_safe - t <= 5 * DT + 1e-9 + DT
    assert first_zero - first_safe <= 0.05 + 2 * DT
    assert any(d.name == "safety_gate" and d.level != OK for d in out.diagnostics)


def test_stale_demand_and_estop() -> None:
    p = Pipeline(V, TERRAIN)
    drive(p, 1.0, accel=1.0)
    out = None
    for k in range(80):  # frames keep coming, the demand does not: stale after 0.5 s
        t = 1.0 + k * DT
        out = p.step(t, frame(t, 5.0), None)
    assert out is not None and out.command.safe_state and "demand stale" in out.command.reasons
    assert np.all(out.command.torque_nm == 0.0)
    drive(p, 0.5, accel=1.0, t0=2.0)
    p.set_emergency_stop(True, "test e-stop")
    out = drive(p, 0.3, accel=1.0, t0=2.5)
    assert out is not None and np.all(out.command.torque_nm == 0.0)
    assert "test e-stop" in out.command.reasons


def test_bad_time_and_bad_demand() -> None:
    p = Pipeline(V, TERRAIN)
    with pytest.raises(InputError):
        p.step(float("nan"), None, None)
    drive(p, 0.5, accel=0.5)
    out = p.step(0.6, frame(0.6, 5.0), Demand(t_s=0.6, accel_x_mps2=float("nan")))
    assert any(d.name == "demand" and "rejected" in d.message for d in out.diagnostics)
    out = p.step(0.2, frame(0.2, 5.0), None)  # time went backwards
    assert any("backwards" in d.message for d in out.diagnostics)
    assert np.all(np.isfinite(out.command.torque_nm))


def test_every_strategy_runs() -> None:
    for strategy in ("optimal", "equal_torque", "load_proportional", "locked"):
        p = Pipeline(V, TERRAIN, PipelineSettings(strategy=strategy))
        out = drive(p, 0.5, accel=0.8)
        assert out is not None and np.all(np.isfinite(out.command.torque_nm)), strategy


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.lists(finite_or_not, min_size=8, max_size=8), finite_or_not,
                          finite_or_not, st.booleans()), min_size=1, max_size=25))
def test_garbage_inputs_never_give_bad_torques(seq: list) -> None:  # type: ignore[type-arg]
    p = Pipeline(V, TERRAIN)
    for k, (speeds, accel, ground, send_demand) in enumerate(seq):
        t = k * DT
        f = SensorFrame(t_s=t, wheel_speed_radps=np.array(speeds),
                        wheel_torque_nm=np.full(8, np.nan),
                        accel_mps2=np.array([accel, 0.0, 9.8]), gyro_radps=np.zeros(3),
                        ground_speed_mps=ground)
        d = Demand(t_s=t, accel_x_mps2=accel if np.isfinite(accel) else 0.0) if send_demand else None
        out = p.step(t, f, d)
        c = out.command.torque_nm
        assert np.all(np.isfinite(c))
        assert np.all(c <= V.max_torque_nm) and np.all(c >= V.min_torque_nm)


def test_cycles_before_the_first_sample_do_not_poison_the_estimator() -> None:
    p = Pipeline(V, TERRAIN)
    for k in range(10):  # the watchdog runs before any wheel state has arrived
        out = p.step(k * DT, None, Demand(t_s=k * DT, accel_x_mps2=0.5))
        assert np.all(out.command.torque_nm == 0.0) and out.command.safe_state
    out = drive(p, 0.05, accel=0.5, t0=0.1)
    assert out is not None and bool(np.all(out.estimate.wheel_valid))
    assert out.estimate.speed_mps == pytest.approx(5.0, abs=0.1)


def test_slip_efficiency_never_above_one_with_inconsistent_slip_estimates() -> None:
    """Wheel speeds that read slower than the ground (negative slip) while driving."""
    p = Pipeline(V, TERRAIN)
    out = None
    for k in range(100):
        t = k * DT
        f = frame(t, 5.0, slip=-0.02)
        out = p.step(t, f, Demand(t_s=t, accel_x_mps2=0.5))
    assert out is not None and np.all(out.command.torque_nm > 0)
    assert 0.0 < out.balance.slip_efficiency <= 1.0
    assert out.balance.slip_loss_w >= 0.0


def test_open_loop_replay_does_not_take_commands_as_applied_torques() -> None:
    """In replay the recording never saw our commands: with closed_loop=False the estimator
    must not explain the recorded motion with them (it would invent a grade)."""
    grades = {}
    for closed in (True, False):
        p = Pipeline(V, TERRAIN, PipelineSettings(closed_loop=closed))
        out = None
        for k in range(300):  # constant speed recorded, while we demand 1 m/s²
            t = k * DT
            out = p.step(t, frame(t, 5.0), Demand(t_s=t, accel_x_mps2=1.0))
        assert out is not None
        grades[closed] = out.estimate.grade_rad
    assert abs(grades[False]) < 0.01
    assert abs(grades[True]) > abs(grades[False])


# -- the cycle on an estimate made elsewhere (the split deployment) -----------------------------
def test_step_from_estimate_runs_the_same_cycle_as_step() -> None:
    """Fed the estimates that step() made, with the same wheel speeds, step_from_estimate
    (and supply_estimate + step without a frame) give the same cycle, number for number.
    OSQP's wall-clock limit is lifted: under load it could stop one pipeline's solve and not
    another's, and this compares three pipelines bit for bit."""
    cfg = PipelineSettings(allocator=AllocatorSettings(osqp_time_limit_s=10.0))
    own, split, staged = (Pipeline(V, TERRAIN, settings=cfg) for _ in range(3))
    for k in range(150):
        t = k * DT
        accel = 1.0 if k < 100 else -0.5
        f = frame(t, 5.0 + 0.5 * t, accel=accel)
        d = Demand(t_s=t, accel_x_mps2=accel) if k % 3 == 0 else None
        if k == 60:  # a frame with one sensor out
            f = SensorFrame(t_s=t, wheel_speed_radps=np.r_[np.nan, f.wheel_speed_radps[1:]],
                            wheel_torque_nm=f.wheel_torque_nm, accel_mps2=f.accel_mps2,
                            gyro_radps=f.gyro_radps, ground_speed_mps=f.ground_speed_mps)
        a = own.step(t, f, d)
        b = split.step_from_estimate(t, a.estimate, d, wheel_speed_radps=f.wheel_speed_radps)
        staged.supply_estimate(t, a.estimate, wheel_speed_radps=f.wheel_speed_radps)
        c = staged.step(t, None, d)
        for out in (b, c):
            assert out.estimate is a.estimate
            assert np.array_equal(out.command.torque_nm, a.command.torque_nm)
            assert np.array_equal(out.allocation.torque_nm, a.allocation.torque_nm)
            assert out.balance == a.balance and out.mobility == a.mobility
            assert [(g.name, g.level, g.message) for g in out.diagnostics] == [
                (g.name, g.level, g.message) for g in a.diagnostics]
    assert np.all(a.command.torque_nm != 0.0)


def test_split_cycle_ramps_to_zero_without_estimates_or_wheel_speeds() -> None:
    p = Pipeline(V, TERRAIN)
    # Before any estimate: the prior, the gate holds zero.
    out = p.step(0.0, None, Demand(t_s=0.0, accel_x_mps2=0.5))
    assert out.command.safe_state and np.all(out.command.torque_nm == 0.0)
    src = Pipeline(V, TERRAIN)
    t = 0.0
    for k in range(100):
        t = k * DT
        f = frame(t, 5.0 + 0.5 * t, accel=0.5)
        est = src.step(t, f, Demand(t_s=t, accel_x_mps2=0.5)).estimate
        out = p.step_from_estimate(t, est, Demand(t_s=t, accel_x_mps2=0.5),
                                   wheel_speed_radps=f.wheel_speed_radps)
    assert not out.command.safe_state and np.all(out.command.torque_nm > 0.0)
    # Estimates keep coming but without wheel speeds (the wheel sensors fell silent).
    for k in range(1, 20):
        out = p.step_from_estimate(t + k * DT, est, Demand(t_s=t, accel_x_mps2=0.5))
    assert out.command.safe_state and "wheel states stale" in out.command.reasons
    assert np.all(out.command.torque_nm == 0.0)
    assert any(d.name == "safety_gate" and d.level == STALE for d in out.diagnostics)


def test_step_from_estimate_refuses_malformed_input() -> None:
    p = Pipeline(V, TERRAIN)
    est = drive(p, 0.1, accel=0.5).estimate
    q = Pipeline(V, TERRAIN)
    with pytest.raises(InputError):
        q.step_from_estimate(float("nan"), est, None)
    with pytest.raises(InputError):
        q.step_from_estimate(0.0, dataclasses.replace(est, slip=np.zeros(7)), None)
    with pytest.raises(InputError):
        q.step_from_estimate(0.0, est, None, wheel_speed_radps=np.ones(3))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.lists(finite_or_not, min_size=5, max_size=5),
                          st.lists(finite_or_not, min_size=8, max_size=8), st.booleans()),
                min_size=1, max_size=15))
def test_garbage_estimates_never_give_bad_torques(seq: list) -> None:  # type: ignore[type-arg]
    """An estimate from the wire can hold anything: the cycle either refuses it (InputError)
    or commands finite torques inside the limits."""
    p = Pipeline(V, TERRAIN)
    base = p.step(0.0, None, None).estimate
    for k, (scalars, row, send_speeds) in enumerate(seq):
        t = (k + 1) * DT
        speed, grade, load, radius, mu = scalars
        est = dataclasses.replace(
            base, speed_mps=speed, grade_rad=grade, slip=np.array(row),
            normal_load_n=base.normal_load_n * (1.0 if not np.isfinite(load) else 0.0) + load,
            rolling_radius_m=np.full(8, radius), friction_peak=np.full(8, mu),
            wheel_valid=np.ones(8, dtype=bool))
        try:
            out = p.step_from_estimate(t, est, Demand(t_s=t, accel_x_mps2=0.5),
                                       wheel_speed_radps=np.array(row) if send_speeds else None)
        except InputError:
            continue
        c = out.command.torque_nm
        assert np.all(np.isfinite(c))
        assert np.all(c <= V.max_torque_nm) and np.all(c >= V.min_torque_nm)


def test_step_from_estimate_converts_other_dtypes() -> None:
    src = Pipeline(V, TERRAIN)
    est = drive(src, 0.3, accel=0.5).estimate
    odd = dataclasses.replace(est, slip=est.slip.astype(np.float32),
                              normal_load_n=est.normal_load_n.tolist(),
                              wheel_valid=est.wheel_valid.astype(int))
    speeds = frame(0.3, 5.0).wheel_speed_radps
    a = Pipeline(V, TERRAIN).step_from_estimate(0.3, est, Demand(t_s=0.3, accel_x_mps2=0.5),
                                                wheel_speed_radps=speeds)
    b = Pipeline(V, TERRAIN).step_from_estimate(0.3, odd, Demand(t_s=0.3, accel_x_mps2=0.5),
                                                wheel_speed_radps=speeds)
    np.testing.assert_allclose(b.command.torque_nm, a.command.torque_nm, rtol=1e-6)
    assert np.any(a.command.torque_nm > 0.0)
