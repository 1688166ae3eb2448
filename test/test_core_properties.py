"""Property tests of the core model (hypothesis): balances hold, efficiencies stay in (0, 1],
mobility indices agree with feasibility, the inverse tyre undoes the tyre."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from wheel_power_manager.core import efficiency, loads, tire
from wheel_power_manager.core.vehicle import Axle, EnergySource, VehicleParams

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True)


@st.composite
def vehicles(draw: st.DrawFn) -> VehicleParams:
    n_axles = draw(st.integers(2, 8))
    xs = sorted(draw(st.lists(st.floats(-12.0, 3.0), min_size=n_axles, max_size=n_axles,
                              unique=True)), reverse=True)
    if xs[0] - xs[-1] < 0.5:
        xs = [xs[0] - 0.8 * i for i in range(n_axles)]
    track = draw(st.floats(0.5, 3.0))
    axles = tuple(Axle(x, track, True, False, draw(st.floats(2e4, 5e5)), 0.0) for x in xs)
    n = 2 * n_axles
    one = np.ones(n)
    return VehicleParams(
        name="h", mass_kg=draw(st.floats(20.0, 60000.0)),
        cg_x_m=draw(st.floats(min(xs) + 0.1 * (max(xs) - min(xs)), max(xs) - 0.1 * (max(xs) - min(xs)))),
        cg_y_m=draw(st.floats(-0.1 * track, 0.1 * track)), cg_height_m=draw(st.floats(0.1, 2.0)),
        yaw_inertia_kgm2=1e4, drag_area_m2=5.0, rotating_mass_factor=1.05, axles=axles,
        wheel_names=tuple(f"w{i}" for i in range(n)), joint_names=tuple(f"j{i}" for i in range(n)),
        rolling_radius_m=0.5 * one, wheel_inertia_kgm2=one, efficiency_positive=0.95 * one,
        efficiency_negative=0.9 * one, max_torque_nm=1e3 * one, min_torque_nm=-1e3 * one,
        max_power_w=1e5 * one, energy=EnergySource("electric", drive_efficiency=0.9))


@SETTINGS
@given(vehicles(), st.floats(-3.0, 3.0), st.floats(-2.0, 2.0), st.floats(-0.2, 0.2))
def test_loads_balance_weight_and_moments(v: VehicleParams, ax: float, ay: float,
                                          grade: float) -> None:
    try:
        rz = loads.normal_loads_n(v, accel_x_mps2=ax, accel_y_mps2=ay, grade_rad=grade)
    except Exception as exc:  # only a genuine tip-over may refuse
        assert "tips over" in str(exc)
        return
    w = v.weight_n
    fz = w * np.cos(grade)
    assert np.all(rz >= 0.0) and np.all(np.isfinite(rz))
    np.testing.assert_allclose(rz.sum(), fz, rtol=1e-9)
    my = fz * v.cg_x_m - (v.mass_kg * ax + w * np.sin(grade)) * v.cg_height_m
    mx = fz * v.cg_y_m - v.mass_kg * ay * v.cg_height_m
    np.testing.assert_allclose(np.sum(rz * v.wheel_x_m), my, atol=1e-6 * w * 10)
    np.testing.assert_allclose(np.sum(rz * v.wheel_y_m), mx, atol=1e-6 * w * 10)


surface_params = st.tuples(st.floats(2.0, 20.0), st.floats(1.2, 2.4), st.floats(-2.0, 0.99),
                           st.floats(0.05, 1.2))


@SETTINGS
@given(surface_params, st.floats(100.0, 60000.0), st.floats(-0.999, 0.999))
def test_inverse_tyre_is_identity_on_stable_branch(p: tuple[float, float, float, float],
                                                   rz: float, frac: float) -> None:
    b, c, e, mu = p
    s = frac * float(tire.peak_slip(b, c, e))
    f = tire.force_n(s, rz, mu, b, c, e)
    back = float(tire.slip_from_force(f, rz, mu, b, c, e))
    assert abs(back - s) <= 1e-7 * max(1.0, abs(s)) + 1e-9
    assert abs(float(f)) <= mu * rz * (1 + 1e-12)


@SETTINGS
@given(st.lists(st.tuples(st.floats(0.0, 2e4), st.floats(0.0, 0.5)), min_size=1, max_size=32),
       st.floats(0.5, 1.0), st.floats(0.5, 1.0))
def test_efficiencies_in_unit_interval(wheels: list[tuple[float, float]], ep: float,
                                       en: float) -> None:
    f = np.array([w[0] for w in wheels])
    s = np.array([w[1] for w in wheels])
    eta_d = efficiency.slip_efficiency(f, s)
    assert 0.0 < eta_d <= 1.0 + 1e-12
    p = efficiency.wheel_input_power_w(f, s, 5.0)
    eta_m = efficiency.driveline_efficiency(p, np.full(len(f), ep), np.full(len(f), en))
    assert 0.0 < eta_m <= 1.0 + 1e-12


@SETTINGS
@given(st.lists(st.floats(-5e3, 2e4), min_size=2, max_size=16), st.floats(0.5, 1.0),
       st.floats(0.5, 1.0))
def test_circulating_power_never_helps(p: list[float], ep: float, en: float) -> None:
    """Eq. 9: a negative flow can only make the driveline less efficient than η⁺ alone."""
    arr = np.array(p)
    if arr.sum() <= 1.0:
        return
    eta = efficiency.driveline_efficiency(arr, np.full(len(p), ep), np.full(len(p), en))
    assert 0.0 < eta <= ep + 1e-12


@SETTINGS
@given(st.floats(0.0, 1e5), st.lists(st.tuples(st.floats(0.0, 5e4), st.floats(0.0, 1.2)),
                                      min_size=2, max_size=16))
def test_mobility_consistent_with_feasibility(resistance: float,
                                              wheels: list[tuple[float, float]]) -> None:
    rz = np.array([w[0] for w in wheels])
    mu = np.array([w[1] for w in wheels])
    m = efficiency.mobility_indices(resistance, rz, mu, np.full(len(rz), 1e9), np.ones(len(rz)))
    grip = float(np.sum(mu * rz))
    assert (m.p_mu >= 0.0) == (resistance <= grip) or abs(resistance - grip) < 1e-6 * max(grip, 1)
    assert m.p_x <= 1.0 and m.p_mu <= 1.0
    assert m.p_x == m.p_mu  # unlimited torque: the driveline capacity is the grip
