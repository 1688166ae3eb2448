"""Unit tests of the estimator's parts: the vectorised wheel filters against filterpy, the
warm-started tyre inverse against the core, slip and turn geometry, radius calibration,
the linearised load model against the core, settings validation and layering."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core import tire
from wheel_power_manager.core.loads import normal_loads_n
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.vehicle import GRAVITY_MPS2
from wheel_power_manager.errors import ConfigError
from wheel_power_manager.estimation import EstimatorSettings
from wheel_power_manager.estimation.friction import FrictionEstimator
from wheel_power_manager.estimation.loads import LoadEstimator
from wheel_power_manager.estimation.wheels import (
    ContactGeometry,
    RadiusCalibration,
    WheelRateBank,
)

VEH8 = load_vehicle("man_10t_8x8")


def test_wheel_rate_bank_equals_filterpy_per_wheel() -> None:
    n, r_std, q = 8, 0.02, 2.0e4
    bank = WheelRateBank(n, r_std, q)
    rng = np.random.default_rng(0)
    z0 = rng.uniform(10, 30, n)
    bank.reset_wheels(np.ones(n, dtype=bool), z0)
    kfs = []
    for i in range(n):
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x = np.array([z0[i], 0.0])
        kf.P = np.diag([r_std ** 2, 1e2])
        kf.R = np.array([[r_std ** 2]])
        kf.H = np.array([[1.0, 0.0]])
        kfs.append(kf)
    for _ in range(200):
        dt = rng.uniform(0.005, 0.02)
        f = np.array([[1.0, dt], [0.0, 1.0]])
        qm = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        z = z0 + rng.normal(0, 0.5, n)
        mask = rng.random(n) < 0.8  # some wheels without a sample this cycle
        bank.predict(dt)
        bank.update(z, mask)
        for i, kf in enumerate(kfs):
            kf.predict(F=f, Q=qm)
            if mask[i]:
                kf.update(np.array([z[i]]))
    for i, kf in enumerate(kfs):
        assert bank.omega[i] == pytest.approx(kf.x[0], rel=1e-10)
        assert bank.omega_dot[i] == pytest.approx(kf.x[1], rel=1e-8, abs=1e-9)
        assert bank.p11[i] == pytest.approx(kf.P[0, 0], rel=1e-8)
        assert bank.p12[i] == pytest.approx(kf.P[0, 1], rel=1e-8)
        assert bank.p22[i] == pytest.approx(kf.P[1, 1], rel=1e-8)


@pytest.mark.parametrize("surface", ["dry_asphalt", "wet_asphalt", "snow", "gravel", "sand"])
def test_warm_tyre_inverse_matches_core(surface: str) -> None:
    s = load_surfaces()[surface]
    ter = uniform_terrain(s, 8)
    fe = FrictionEstimator(ter, EstimatorSettings())
    loads = np.linspace(5000, 20000, 8)
    for frac in np.linspace(0.0, 0.98, 30):  # a slowly rising force, as in a real run
        force = frac * s.friction * loads * np.array([1, -1, 1, -1, 1, -1, 1, -1])
        for _ in range(2):
            slip, var = fe.model_slip(force, loads, np.full(8, 100.0), 0.1)
        ref = tire.slip_from_force(force, loads, s.friction, s.b, s.c, s.e)
        assert np.allclose(slip, ref, atol=1e-7), (frac, slip - ref)
        assert np.all(np.isfinite(var)) and np.all(var > 0)


def test_model_slip_variance_grows_towards_the_peak() -> None:
    s = load_surfaces()["dry_asphalt"]
    fe = FrictionEstimator(uniform_terrain(s, 8), EstimatorSettings())
    loads = np.full(8, 10000.0)
    force = np.linspace(0.05, 0.95, 8) * s.friction * loads
    for _ in range(6):
        _, var = fe.model_slip(force, loads, np.full(8, 100.0), 0.1)
    assert np.all(np.diff(var) >= 0) and np.all(np.diff(var[:5]) > 0)
    # Beyond what μ − 2σ could carry: the slip is unknown (variance ≥ peak slip²).
    assert var[-1] >= fe.peak_slip[-1] ** 2


def test_contact_geometry_in_a_turn() -> None:
    g = ContactGeometry(VEH8)
    assert np.array_equal(g.factor(0.0, 10.0), np.ones(8))
    f = g.factor(0.2, 10.0)  # left turn
    left, right = f[0::2], f[1::2]
    assert np.all(left < right)
    steered_front = f[0]
    rear_left = f[6]
    assert steered_front > rear_left  # the steered wheel also sees the ψ̇ x component


def test_radius_relative_update_keeps_the_mean_and_holds() -> None:
    rc = RadiusCalibration(VEH8, EstimatorSettings())
    ratio = np.array([1.01, 0.99, 1.02, 0.98, 1.0, 1.0, 1.01, 0.99]) + 0.05  # common +5 %
    rc.update_relative(ratio, np.full(8, 1e-4), np.ones(8, dtype=bool))
    assert rc.factor.mean() == pytest.approx(1.0, abs=1e-12)  # the common part is not its job
    assert rc.factor[2] > rc.factor[3]
    before = rc.factor.copy()
    rc.predict(10.0)
    rc.update_relative(ratio, np.full(8, 1e-4), np.zeros(8, dtype=bool))
    assert np.array_equal(rc.factor, before)
    rc.apply_common(0.01)
    assert np.allclose(rc.radius_m, VEH8.rolling_radius_m * before * 1.01)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.floats(-4.0, 4.0), st.floats(-3.0, 3.0), st.floats(-0.2, 0.2))
def test_linearised_loads_match_the_core(ax: float, ay: float, grade: float) -> None:
    le = LoadEstimator(VEH8, EstimatorSettings())
    gs = GRAVITY_MPS2 * np.sin(grade)
    le.update(ax, 0.0, ay, gs, 0.0, None)
    ref = normal_loads_n(VEH8, ax, ay, grade)
    # The model is linear in a_x, a_y, g sin θ and cos θ while no wheel lifts: exact.
    assert np.allclose(le.loads_n, ref, rtol=1e-9, atol=1e-6)


def test_loads_fall_back_to_the_core_on_lift_off() -> None:
    veh = load_vehicle("hmmwv_4x4")
    le = LoadEstimator(veh, EstimatorSettings())
    le.update(0.0, 0.0, 9.0, 0.0, 0.0, None)  # 0.9 g to the left: inner wheels lift
    assert np.all(le.loads_n >= 0.0)
    assert np.allclose(le.loads_n, normal_loads_n(veh, 0.0, 9.0, 0.0))


def test_settings_validation() -> None:
    with pytest.raises(ConfigError):
        EstimatorSettings(wheel_speed_noise_radps=-1.0)
    with pytest.raises(ConfigError):
        EstimatorSettings(max_dt_s=0.0)
    with pytest.raises(ConfigError):
        EstimatorSettings(friction_min=2.0)
    with pytest.raises(ConfigError):
        EstimatorSettings(jerk_psd=float("nan"))


def test_estimation_imports_no_io_packages() -> None:
    code = ("import sys, wheel_power_manager.estimation; "
            "bad = [m for m in ('rclpy', 'can', 'cantools', 'rosbags') if m in sys.modules]; "
            "print(','.join(bad)); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=False)
    assert res.returncode == 0, res.stdout + res.stderr
