"""The pipeline's compiled pieces against the numpy forms they replace: the monitor against
core.efficiency's functions (as Pipeline._monitor called them), the rolling-resistance sum
against core.dynamics.required_traction, the wheel-speed intake against np.where."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.dynamics import (
    required_traction,
    rolling_resistance_sum_n,
    traction_from_rolling_sum,
)
from wheel_power_manager.core.efficiency import (
    MobilityIndices,
    PowerBalance,
    consumption_per_km,
    mobility_indices,
    power_balance,
)
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import Estimate
from wheel_power_manager.core.vehicle import EnergySource, VehicleParams
from wheel_power_manager.errors import InputError
from wheel_power_manager.estimation.fallback import prior_estimate
from wheel_power_manager.monitor import CycleMonitor
from wheel_power_manager.pipeline import usable_wheel_speeds

V8 = load_vehicle("man_10t_8x8")
V4 = load_vehicle("hmmwv_4x4")
ELECTRIC = dataclasses.replace(V4, energy=EnergySource(kind="electric", drive_efficiency=0.9))
F = 0.012


Monitored = tuple[PowerBalance, MobilityIndices, float]


def reference_monitor(v: VehicleParams, est: Estimate, torque: np.ndarray, resistance: float,
                      max_torque: np.ndarray) -> Monitored:
    """Pipeline._monitor as it was: numpy arrays, then core.efficiency."""
    with np.errstate(invalid="ignore"):  # inf × 0 loads: NaN on purpose
        return _reference_monitor(v, est, torque, resistance, max_torque)


def _reference_monitor(v: VehicleParams, est: Estimate, torque: np.ndarray, resistance: float,
                       max_torque: np.ndarray) -> Monitored:
    r = np.where(np.isfinite(est.rolling_radius_m), est.rolling_radius_m, v.rolling_radius_m)
    force = torque / r
    slip = np.nan_to_num(est.slip, nan=0.0)
    slip = np.minimum(np.maximum(slip, -0.99), 0.99)
    slip = np.where(slip * force >= 0.0, slip, 0.0)
    loads = np.where(np.isfinite(est.normal_load_n), est.normal_load_n, 0.0)
    balance = power_balance(force, slip, est.speed_mps, F * loads, v.efficiency_positive,
                            v.efficiency_negative, v.energy)
    mobility = mobility_indices(resistance, loads, est.friction_peak, max_torque, r)
    return balance, mobility, consumption_per_km(balance.engine_w, est.speed_mps, v.energy)


CONCRETE = load_surfaces()["concrete"]


def random_estimate(v: VehicleParams, rng: np.random.Generator) -> Estimate:
    n = v.n_wheels
    base = prior_estimate(v, uniform_terrain(CONCRETE, n), ())

    def spoil(a: np.ndarray, p: float = 0.15) -> np.ndarray:
        a = a.copy()
        bad = rng.random(n) < p
        a[bad] = rng.choice([np.nan, np.inf, -np.inf], size=int(bad.sum()))
        return a

    speed = float(rng.choice([0.0, 5e-4, rng.uniform(-20, 20), rng.uniform(0, 30)]))
    return dataclasses.replace(
        base, speed_mps=speed,
        slip=spoil(rng.uniform(-1.5, 1.5, n) * rng.choice([0.01, 0.1, 1.0])),
        normal_load_n=spoil(base.normal_load_n * rng.uniform(0.0, 2.0, n)),
        rolling_radius_m=spoil(v.rolling_radius_m * rng.uniform(0.95, 1.05, n), 0.1),
        friction_peak=spoil(rng.uniform(0.0, 1.2, n), 0.05))


@pytest.mark.parametrize("vehicle", [V8, V4, ELECTRIC], ids=["8x8 fuel", "4x4", "electric"])
def test_monitor_equals_core_efficiency(vehicle: VehicleParams) -> None:
    rng = np.random.default_rng(3)
    monitor = CycleMonitor(vehicle, np.full(vehicle.n_wheels, F))
    for _ in range(400):
        est = random_estimate(vehicle, rng)
        torque = rng.uniform(-1, 1, vehicle.n_wheels) * vehicle.max_torque_nm * rng.choice(
            [0.0, 0.1, 1.0])
        resistance = float(rng.choice([0.0, -100.0, rng.uniform(-5e3, 5e4)]))
        max_torque = np.asarray(vehicle.max_torque_nm) * rng.choice([0.0, 0.5, 1.0])
        balance, mobility, per_km = monitor.evaluate(est, torque, resistance, max_torque)
        ref_b, ref_m, ref_km = reference_monitor(vehicle, est, torque, resistance, max_torque)
        got = dataclasses.astuple(balance) + dataclasses.astuple(mobility) + (per_km,)
        want = dataclasses.astuple(ref_b) + dataclasses.astuple(ref_m) + (ref_km,)
        # Only the order of the sums differs (left to right against numpy's pairwise), so
        # the error is round-off of the largest power term: |F V / (1 − s)| ≲ 1e7 W here,
        # eps × that ≈ 1e-9 W; differences of such terms (output, losses) are checked to it.
        scale = 1e-9 * max(1.0, max(abs(x) for x in want if np.isfinite(x)))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=scale)
        assert all(np.isfinite(x) == np.isfinite(y) for x, y in zip(got, want, strict=True))


def test_monitor_refuses_a_wrong_wheel_count() -> None:
    monitor = CycleMonitor(V8, np.full(8, F))
    est = random_estimate(V8, np.random.default_rng(0))
    with pytest.raises(InputError):
        monitor.evaluate(est, np.zeros(7), 0.0, np.asarray(V8.max_torque_nm))
    with pytest.raises(InputError):
        monitor.evaluate(dataclasses.replace(est, slip=np.zeros(9)), np.zeros(8), 0.0,
                         np.asarray(V8.max_torque_nm))


def test_rolling_sum_and_traction_equal_required_traction() -> None:
    rng = np.random.default_rng(5)
    for _ in range(300):
        loads = rng.uniform(0, 5e4, 8)
        f = rng.uniform(0.005, 0.05, 8)
        speed = float(rng.choice([0.0, 1e-4, -3.0, rng.uniform(-30, 30)]))
        accel = float(rng.choice([0.0, -1.0, rng.uniform(-3, 3)]))
        grade = float(rng.uniform(-0.3, 0.3))
        yaw = float(rng.uniform(-1, 1))
        want = required_traction(V8, speed, accel, loads, f, grade_rad=grade,
                                 yaw_accel_radps2=yaw)
        got = traction_from_rolling_sum(V8, speed, accel, rolling_resistance_sum_n(f, loads),
                                        grade_rad=grade, yaw_accel_radps2=yaw)
        # Σ f R_z summed left to right against numpy's pairwise sum: round-off.
        np.testing.assert_allclose(dataclasses.astuple(got), dataclasses.astuple(want),
                                   rtol=1e-13, atol=1e-9)
        # A wheel without a finite load carries nothing.
        spoilt = loads.copy()
        spoilt[[1, 4]] = [np.nan, np.inf]
        assert rolling_resistance_sum_n(f, spoilt) == pytest.approx(
            float(np.sum(np.where(np.isfinite(spoilt), f * spoilt, 0.0))), rel=1e-13)


@pytest.mark.parametrize("bad", ["speed", "accel", "grade", "yaw", "sum", "overflow"])
def test_traction_refuses_non_finite_inputs(bad: str) -> None:
    args = {"speed": 5.0, "accel": 0.5, "grade": 0.0, "yaw": 0.0, "sum": 100.0}
    if bad == "overflow":
        args |= {"speed": 1e308, "accel": 1e308}
    else:
        args[bad] = float("nan")
    with pytest.raises(InputError):
        traction_from_rolling_sum(V8, args["speed"], args["accel"], args["sum"],
                                  grade_rad=args["grade"], yaw_accel_radps2=args["yaw"])
    if bad != "overflow":
        args[bad] = float("inf")
        with pytest.raises(InputError):
            traction_from_rolling_sum(V8, args["speed"], args["accel"], args["sum"],
                                      grade_rad=args["grade"], yaw_accel_radps2=args["yaw"])


def test_rolling_sum_refuses_mismatched_lengths() -> None:
    with pytest.raises(InputError):
        rolling_resistance_sum_n(np.ones(3), np.ones(4))
    # A non-finite f is not dropped like a missing load: the sum says so.
    assert not np.isfinite(rolling_resistance_sum_n(np.array([0.01, np.nan]), np.ones(2)))


def test_usable_wheel_speeds_equals_the_array_form() -> None:
    rng = np.random.default_rng(9)
    for _ in range(300):
        w = rng.uniform(-50, 50, 8)
        w[rng.random(8) < 0.3] = np.nan
        w[rng.random(8) < 0.1] = np.inf
        valid = rng.random(8) < 0.6
        out = np.empty(8)
        fresh = usable_wheel_speeds(w, valid, out)
        assert fresh == bool(np.any(np.isfinite(w) & valid))
        assert np.array_equal(out, np.where(np.isfinite(w), w, 0.0))
    with pytest.raises(InputError):
        usable_wheel_speeds(np.ones(7), np.ones(8, dtype=bool), np.empty(8))


def test_kernels_take_read_only_arrays() -> None:
    """The vehicle's arrays are read-only; the kernels' inputs are typed so."""
    ro = np.full(8, 0.01)
    ro.setflags(write=False)
    assert rolling_resistance_sum_n(ro, np.asarray(V8.max_torque_nm)) == pytest.approx(
        0.01 * float(np.sum(V8.max_torque_nm)))
