"""Robustness: dropouts, stale and out-of-order frames, NaN and absurd values, a failing
wheel sensor, no ground speed, no IMU, garbage of every kind — never a non-finite output."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest
from estim_plant import PlantConfig, Truth, drive_cycle_torque, run_plant
from hypothesis import given, settings
from hypothesis import strategies as st

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import Estimate, SensorFrame
from wheel_power_manager.errors import InputError
from wheel_power_manager.estimation import WheelStateEstimator

VEH = load_vehicle("hmmwv_4x4")
TER = uniform_terrain(load_surfaces()["dry_asphalt"], VEH.n_wheels)


@pytest.fixture(scope="module")
def data() -> list[tuple[SensorFrame, np.ndarray, Truth]]:
    return run_plant(PlantConfig(VEH, TER, drive_cycle_torque(VEH), seed=11), 8.0)


def assert_finite(e: Estimate) -> None:
    for f in fields(e):
        val = getattr(e, f.name)
        if isinstance(val, float):
            assert math.isfinite(val), f.name
        elif isinstance(val, np.ndarray) and val.dtype.kind == "f":
            assert np.all(np.isfinite(val)), f.name
    assert e.speed_var >= 0 and np.all(e.slip_var >= 0) and np.all(e.friction_peak_var >= 0)


def rms_after(errs: list[float], start: int) -> float:
    return float(np.sqrt(np.mean(np.square(errs[start:]))))


def test_dropouts_of_frames_and_samples(data) -> None:
    """30 % of frames lost, 20 % of the remaining wheel samples NaN, ground speed 50 % lost."""
    rng = np.random.default_rng(0)
    est = WheelStateEstimator(VEH, TER)
    errs = []
    for frame, applied, truth in data:
        if rng.random() < 0.3:
            continue
        w = frame.wheel_speed_radps.copy()
        w[rng.random(4) < 0.2] = np.nan
        g = frame.ground_speed_mps if rng.random() < 0.5 else None
        e = est.step(replace(frame, wheel_speed_radps=w, ground_speed_mps=g), applied)
        assert_finite(e)
        errs.append(e.speed_mps - truth.speed_mps)
    assert rms_after(errs, 70) < 0.05


def test_long_gap_is_a_warned_dropout_and_recovers(data) -> None:
    est = WheelStateEstimator(VEH, TER)
    errs = []
    seen_warning = False
    for k, (frame, applied, truth) in enumerate(data):
        if 300 <= k < 400:  # one second of nothing
            continue
        e = est.step(frame, applied)
        seen_warning |= any("dropout" in w for w in e.warnings)
        errs.append(e.speed_mps - truth.speed_mps)
    assert seen_warning
    assert rms_after(errs, 400) < 0.05


def test_out_of_order_and_repeated_frames_are_rejected_state_held(data) -> None:
    est = WheelStateEstimator(VEH, TER)
    for frame, applied, _ in data[:50]:
        last = est.step(frame, applied)
    old_frame = data[20][0]
    e = est.step(old_frame)
    assert e.t_s == last.t_s and e.speed_mps == last.speed_mps
    assert any("out of order" in w for w in e.warnings)
    e = est.step(data[49][0])  # same t_s again
    assert e.speed_mps == last.speed_mps and any("repeated" in w for w in e.warnings)
    e = est.step(replace(data[50][0], t_s=float("nan")))
    assert e.speed_mps == last.speed_mps and any("non-finite t_s" in w for w in e.warnings)
    e = est.step(*data[50][:2])  # the next good frame carries on normally
    assert e.t_s == data[50][0].t_s and not e.warnings


def test_stale_wheel_excluded_reported_and_readmitted(data) -> None:
    est = WheelStateEstimator(VEH, TER)
    errs = []
    for k, (frame, applied, truth) in enumerate(data):
        w = frame.wheel_speed_radps.copy()
        if 200 <= k < 500:
            w[2] = np.nan  # rear-left sensor silent for 3 s
        e = est.step(replace(frame, wheel_speed_radps=w), applied)
        assert_finite(e)
        errs.append(e.speed_mps - truth.speed_mps)
        if k == 215:
            assert not e.wheel_valid[2] and e.wheel_valid[[0, 1, 3]].all()
            assert any(VEH.wheel_names[2] in m and "stale" in m for m in e.warnings)
            assert not e.healthy
    assert e.wheel_valid.all() and not e.warnings  # back after agreeing for 0.5 s
    assert rms_after(errs, 100) < 0.05


@pytest.mark.parametrize("failure", ["zero", "frozen", "noise", "spikes"])
def test_failing_wheel_sensor_is_excluded(data, failure: str) -> None:
    """From 3 s the front-right sensor fails; it is excluded, the speed stays right."""
    rng = np.random.default_rng(1)
    est = WheelStateEstimator(VEH, TER)
    errs, excluded_at = [], None
    frozen = None
    for k, (frame, applied, truth) in enumerate(data):
        w = frame.wheel_speed_radps.copy()
        if k >= 300:
            if failure == "zero":
                w[1] = 0.0
            elif failure == "frozen":
                frozen = w[1] if frozen is None else frozen
                w[1] = frozen
            elif failure == "noise":
                w[1] += rng.normal(0.0, 20.0)
            else:
                w[1] = 1e6 if k % 3 == 0 else w[1] * 3.0
        e = est.step(replace(frame, wheel_speed_radps=w), applied)
        assert_finite(e)
        errs.append(e.speed_mps - truth.speed_mps)
        if excluded_at is None and not e.wheel_valid[1]:
            excluded_at = k
            assert any(VEH.wheel_names[1] in m for m in e.warnings)
    assert excluded_at is not None and excluded_at >= 300
    limit = 340
    if failure == "frozen":
        # A frozen value is only suspicious once the vehicle speed has moved on by
        # frozen_speed_change_mps (1 m/s) from where it froze.
        v = np.array([t.speed_mps for _, _, t in data])
        moved = np.flatnonzero(np.abs(v[300:] - v[300]) > est.settings.frozen_speed_change_mps
                               + 0.1)
        limit = 300 + int(moved[0]) + 10
    assert excluded_at <= limit, (excluded_at, limit)
    assert not e.wheel_valid[1] and e.wheel_valid[[0, 2, 3]].all()
    assert rms_after(errs, 100) < 0.05


def test_no_ground_speed_no_imu_no_torque(data) -> None:
    """Wheels alone: still finite, still close (the slip model falls back to a load split)."""
    est = WheelStateEstimator(VEH, TER)
    errs = []
    for frame, _, truth in data:
        f = replace(frame, ground_speed_mps=None, accel_mps2=None, gyro_radps=None,
                    wheel_torque_nm=np.full(4, np.nan))
        e = est.step(f, None)
        assert_finite(e)
        errs.append(e.speed_mps - truth.speed_mps)
    assert rms_after(errs, 100) < 0.1


def test_absurd_scalars_rejected_with_warnings(data) -> None:
    est = WheelStateEstimator(VEH, TER)
    errs = []
    for k, (frame, applied, truth) in enumerate(data):
        f = frame
        if k % 7 == 3:
            f = replace(f, accel_mps2=np.array([np.inf, 0.0, 9.8]))
        if k % 11 == 5:
            f = replace(f, ground_speed_mps=1e6)
        if k % 13 == 4:
            f = replace(f, wheel_torque_nm=np.array([1e12, -np.inf, np.nan, 0.0]))
        if k == 400:
            f = replace(f, ground_speed_mps=truth.speed_mps + 5.0)  # a GNSS outlier
        e = est.step(f, applied)
        assert_finite(e)
        if k % 7 == 3:
            assert any("IMU acceleration rejected" in w for w in e.warnings)
        if k % 11 == 5:
            assert any("ground speed" in w for w in e.warnings)
        if k == 400:
            assert any("rejected" in w for w in e.warnings)
        errs.append(e.speed_mps - truth.speed_mps)
    assert rms_after(errs, 100) < 0.05


def test_first_frame_garbage_gives_the_prior_not_nan() -> None:
    est = WheelStateEstimator(VEH, TER)
    e = est.step(SensorFrame(t_s=float("nan"), wheel_speed_radps=np.full(4, np.nan),
                             wheel_torque_nm=np.full(4, np.nan)))
    assert_finite(e)
    assert not e.wheel_valid.any() and e.warnings
    e = est.step(SensorFrame(t_s=0.0, wheel_speed_radps=np.full(4, np.nan),
                             wheel_torque_nm=np.full(4, np.nan)))
    assert_finite(e)
    assert not e.wheel_valid.any()


def test_malformed_frame_raises_input_error() -> None:
    est = WheelStateEstimator(VEH, TER)
    with pytest.raises(InputError):
        est.step(SensorFrame(t_s=0.0, wheel_speed_radps=np.zeros(3),
                             wheel_torque_nm=np.zeros(4)))
    with pytest.raises(InputError):
        est.step(SensorFrame(t_s=0.0, wheel_speed_radps=np.zeros(4),
                             wheel_torque_nm=np.zeros(4)), np.zeros(5))
    with pytest.raises(InputError):
        WheelStateEstimator(load_vehicle("man_10t_8x8"), TER)


_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.sampled_from([0.0, 1e308, -1e308, 5e-324]))


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.05), st.lists(_floats, min_size=4, max_size=4),
                          st.lists(_floats, min_size=4, max_size=4),
                          st.lists(_floats, min_size=3, max_size=3), st.one_of(st.none(), _floats)),
                min_size=1, max_size=25))
def test_garbage_never_gives_non_finite_output(frames) -> None:
    est = WheelStateEstimator(VEH, TER)
    t = 0.0
    for dt, w, tq, acc, g in frames:
        t += dt
        e = est.step(SensorFrame(t_s=t, wheel_speed_radps=np.array(w), wheel_torque_nm=np.array(tq),
                                 accel_mps2=np.array(acc), gyro_radps=np.array(acc),
                                 ground_speed_mps=g))
        assert_finite(e)


def test_reset_forgets_everything(data) -> None:
    est = WheelStateEstimator(VEH, TER)
    first = [est.step(f, a) for f, a, _ in data[:100]]
    est.reset()
    again = [est.step(f, a) for f, a, _ in data[:100]]
    assert all(x.speed_mps == y.speed_mps and np.array_equal(x.slip, y.slip)
               for x, y in zip(first, again, strict=True))


def test_standstill_stays_at_rest() -> None:
    """Parked: zero wheel speeds, zero torque, gravity only on the IMU.  The speed stays at
    zero, slips at zero, nothing is flagged."""
    est = WheelStateEstimator(VEH, TER)
    rng = np.random.default_rng(5)
    for k in range(300):
        e = est.step(SensorFrame(
            t_s=0.01 * (k + 1), wheel_speed_radps=rng.normal(0.0, 0.005, 4),
            wheel_torque_nm=np.zeros(4), accel_mps2=np.array([rng.normal(0, 0.05), 0.0, 9.8]),
            gyro_radps=np.zeros(3), ground_speed_mps=0.0 if k % 10 == 0 else None))
        assert_finite(e)
    assert abs(e.speed_mps) < 0.02 and abs(e.accel_mps2) < 0.1
    assert np.all(np.abs(e.slip) < 0.02)
    assert e.wheel_valid.all() and not e.warnings
