"""The paper's equations (design.md §1), each checked against numbers worked by hand here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core import dynamics, efficiency, loads, tire
from wheel_power_manager.core.vehicle import GRAVITY_MPS2, Axle, EnergySource, VehicleParams


def two_axle(cg_x: float = 0.5, h: float = 0.6, mass: float = 1000.0,
             k_front: float = 1e5, k_rear: float = 1e5) -> VehicleParams:
    n = 4
    return VehicleParams(
        name="t", mass_kg=mass, cg_x_m=cg_x, cg_y_m=0.0, cg_height_m=h, yaw_inertia_kgm2=1500.0,
        drag_area_m2=2.0, rotating_mass_factor=1.05,
        axles=(Axle(1.5, 1.6, True, True, k_front, 0.0), Axle(-1.5, 1.6, True, False, k_rear, 0.0)),
        wheel_names=("fl", "fr", "rl", "rr"), joint_names=("a", "b", "c", "d"),
        rolling_radius_m=np.full(n, 0.3), wheel_inertia_kgm2=np.full(n, 1.0),
        efficiency_positive=np.full(n, 0.95), efficiency_negative=np.full(n, 0.9),
        max_torque_nm=np.full(n, 1000.0), min_torque_nm=np.full(n, -1000.0),
        max_power_w=np.full(n, 5e4), energy=EnergySource("fuel", 215.0, 0.92))


# --- tyre (eq. 21–22) ------------------------------------------------------------------------
def test_magic_formula_by_hand() -> None:
    # B=10, C=1.9, E=0.97, μ=0.9, R_z=10 kN, s=0.05:
    # B s = 0.5; atan(0.5) = 0.4636476; φ = 0.5 − 0.97 (0.5 − 0.4636476) = 0.4647382
    # atan(φ) = 0.4350424; C atan(φ) = 0.8265805; sin(0.8265805) = 0.7356193;
    # F = 9000 × 0.7356193 = 6620.57 N
    phi = 0.5 - 0.97 * (0.5 - math.atan(0.5))
    assert phi == pytest.approx(0.4647382, abs=1e-7)
    expected = 9000.0 * math.sin(1.9 * math.atan(phi))
    assert expected == pytest.approx(6620.57, abs=0.01)
    assert float(tire.force_n(0.05, 10000.0, 0.9, 10.0, 1.9, 0.97)) == pytest.approx(expected)
    # odd symmetry: braking gives the opposite force
    assert float(tire.force_n(-0.05, 10000.0, 0.9, 10.0, 1.9, 0.97)) == pytest.approx(-expected)


def test_peak_and_slip_stiffness() -> None:
    # The peak is where C atan(φ) = π/2: F = μ R_z exactly, and dF/ds = 0 there.
    sp = float(tire.peak_slip(10.0, 1.9, 0.97))
    assert float(tire.force_n(sp, 10000.0, 0.9, 10.0, 1.9, 0.97)) == pytest.approx(9000.0)
    assert float(tire.dforce_dslip(sp, 10000.0, 0.9, 10.0, 1.9, 0.97)) == pytest.approx(0, abs=1e-3)
    # slip stiffness B C D = 10 × 1.9 × 9000 = 171 000 N per unit slip
    assert float(tire.slip_stiffness_n(10000.0, 0.9, 10.0, 1.9)) == pytest.approx(171000.0)
    assert float(tire.dforce_dslip(0.0, 10000.0, 0.9, 10.0, 1.9, 0.97)) == pytest.approx(171000.0)


def test_inverse_tyre_roundtrip_every_surface() -> None:
    for s in load_surfaces().values():
        sp = float(tire.peak_slip(s.b, s.c, s.e))
        slips = np.linspace(-0.999 * sp, 0.999 * sp, 41)
        f = tire.force_n(slips, 5000.0, s.friction, s.b, s.c, s.e)
        back = tire.slip_from_force(f, 5000.0, s.friction, s.b, s.c, s.e)
        np.testing.assert_allclose(back, slips, atol=1e-9, err_msg=s.name)


def test_inverse_tyre_clips_above_peak() -> None:
    s = tire.slip_from_force(20000.0, 10000.0, 0.9, 10.0, 1.9, 0.97)
    assert float(s) == pytest.approx(float(tire.peak_slip(10.0, 1.9, 0.97)), rel=1e-3)
    assert float(tire.slip_from_force(0.0, 0.0, 0.9, 10.0, 1.9, 0.97)) == 0.0


# --- normal loads -----------------------------------------------------------------------------
def test_two_axle_loads_by_hand() -> None:
    v = two_axle()
    w = 1000.0 * GRAVITY_MPS2
    # CG 1.0 m behind the front axle, 2.0 m ahead of the rear: front share 2/3.
    rz = loads.normal_loads_n(v)
    assert rz[0] == pytest.approx(w * 2 / 3 / 2) and rz[1] == pytest.approx(rz[0])
    assert rz[2] == pytest.approx(w / 3 / 2)
    # a_x = 2 m/s²: m a h / L = 1000 × 2 × 0.6 / 3 = 400 N moves from front to rear axle.
    rz = loads.normal_loads_n(v, accel_x_mps2=2.0)
    assert rz[0] + rz[1] == pytest.approx(w * 2 / 3 - 400.0)
    assert rz[2] + rz[3] == pytest.approx(w / 3 + 400.0)
    # a_y = 3 m/s² (left turn): roll moment m a_y h = 1800 N m over a 1.6 m track → 1125 N
    # onto the right side, shared equally by two equally stiff axles (562.5 N each side).
    rz = loads.normal_loads_n(v, accel_y_mps2=3.0)
    assert rz[1] - rz[0] == pytest.approx(2 * 562.5)
    assert rz[3] - rz[2] == pytest.approx(2 * 562.5)


def test_grade_loads_rear() -> None:
    v = two_axle()
    theta = math.atan(0.2)
    w = 1000.0 * GRAVITY_MPS2
    # Uphill: the normal force is W cos θ, and W sin θ h / L moves to the rear axle.
    rz = loads.normal_loads_n(v, grade_rad=theta)
    assert rz.sum() == pytest.approx(w * math.cos(theta))
    front = w * math.cos(theta) * 2 / 3 - w * math.sin(theta) * 0.6 / 3
    assert rz[0] + rz[1] == pytest.approx(front)


def test_eight_by_eight_is_balanced_and_near_reference() -> None:
    v = load_vehicle("man_10t_8x8")
    rz = loads.normal_loads_n(v)
    assert rz.sum() == pytest.approx(v.weight_n)
    assert float(np.sum(rz * v.wheel_x_m)) == pytest.approx(v.weight_n * v.cg_x_m)
    # PARAMETERS.md derives 55.7/45.1/32.0/20.0 kN with the same spring slopes; our CG and
    # mass are the same estimates, so each axle must be within 2 kN of that.
    axle_kn = (rz[0::2] + rz[1::2]) / 1000.0
    np.testing.assert_allclose(axle_kn, [55.7, 45.1, 32.0, 20.0], atol=2.0)


def test_wheel_lift_and_tipping() -> None:
    v = two_axle(h=1.5)
    # Hard left turn: the left wheels unload to zero but the loads still balance.
    rz = loads.normal_loads_n(v, accel_y_mps2=5.0)
    assert np.all(rz >= 0.0) and rz.sum() == pytest.approx(v.weight_n)
    from wheel_power_manager.errors import InputError
    with pytest.raises(InputError, match="tips over"):
        loads.normal_loads_n(v, accel_y_mps2=9.0)  # a_y h > g t/2 → rollover


# --- inverse dynamics (eq. 20) ----------------------------------------------------------------
def test_required_traction_by_hand() -> None:
    v = load_vehicle("man_10t_8x8")
    rz = loads.normal_loads_n(v)
    theta = 0.05
    td = dynamics.required_traction(v, 5.0, 2.6, rz, 0.01, grade_rad=theta, yaw_accel_radps2=0.1)
    # m a δ_r = 15660 × 2.6 × 1.04 = 42 344.64 N
    assert td.inertia_force_n == pytest.approx(42344.64)
    # W sin θ = 15660 × 9.80665 × sin 0.05
    assert td.grade_force_n == pytest.approx(15660 * 9.80665 * math.sin(0.05))
    # Σ f R_z = 0.01 × Σ R_z (the static loads sum to W)
    assert td.rolling_resistance_n == pytest.approx(0.01 * v.weight_n)
    # D_a = ½ × 1.225 × 6.4 × 5² = 98.0 N
    assert td.air_drag_n == pytest.approx(98.0)
    assert td.total_force_n == pytest.approx(42344.64 + td.grade_force_n + 0.01 * v.weight_n + 98)
    assert td.yaw_moment_nm == pytest.approx(6000.0)  # I_z ψ̈ = 60 000 × 0.1


# --- efficiencies (eq. 6, 9, 15–18) -----------------------------------------------------------
def test_slip_power_by_hand() -> None:
    # F = 1000 N, V = 10 m/s, s = 0.1: V_t = 10/0.9; P_in = 11 111.1 W; P_δ = 1 111.1 W
    assert float(efficiency.wheel_input_power_w(1000.0, 0.1, 10.0)) == pytest.approx(11111.111)
    assert float(efficiency.slip_power_loss_w(1000.0, 0.1, 10.0)) == pytest.approx(1111.111)
    # Two wheels F = (1000, 2000), s = (0.1, 0.2): Σ F s/(1−s) = 111.11 + 500 = 611.11;
    # Σ F/(1−s) = 1111.11 + 2500 = 3611.11; η_δ = 1 − 611.11/3611.11 = 0.830769
    assert efficiency.slip_efficiency([1000.0, 2000.0], [0.1, 0.2]) == pytest.approx(0.830769, abs=1e-6)
    assert efficiency.slip_efficiency([0.0, 0.0], [0.0, 0.0]) == 1.0


def test_driveline_efficiency_by_hand() -> None:
    # Eq. 15, all positive: P = (300, 100), η = (0.95, 0.85): q = (0.75, 0.25),
    # 1/η_M = 0.75/0.95 + 0.25/0.85 = 1.083591 → η_M = 0.922857
    assert efficiency.driveline_efficiency([300, 100], [0.95, 0.85], [0.9, 0.9]) == pytest.approx(
        0.922857, abs=1e-6)
    # Eq. 16: equal branch efficiencies → η_M = η whatever the split
    for split in ([1, 1], [10, 1], [1, 0]):
        assert efficiency.driveline_efficiency(split, [0.9, 0.9], [0.9, 0.9]) == pytest.approx(0.9)
    # Eq. 9 with circulating power: P = (200, −100), η⁺ = η⁻ = 0.9: the source gives
    # 200/0.9 − 100 × 0.9 = 132.22 W for 100 W at the wheels → η_M = 0.756303
    assert efficiency.driveline_efficiency([200, -100], [0.9, 0.9], [0.9, 0.9]) == pytest.approx(
        0.756303, abs=1e-6)
    assert efficiency.power_fractions([300, 100]).tolist() == [0.75, 0.25]


def test_power_balance_and_fuel_by_hand() -> None:
    e = EnergySource("fuel", 215.0, 0.92)
    # One wheel: F = 1000 N at s = 0.1 and V = 10 m/s, rolling resistance 100 N, η⁺ = 0.9
    pb = efficiency.power_balance([1000.0], [0.1], 10.0, [100.0], [0.9], [0.9], e)
    assert pb.wheel_input_w == pytest.approx(11111.111)
    assert pb.slip_loss_w == pytest.approx(1111.111)
    assert pb.rolling_loss_w == pytest.approx(1000.0)
    assert pb.output_w == pytest.approx(9000.0)  # (F − R_x) V
    assert pb.driveline_loss_w == pytest.approx(11111.111 / 0.9 - 11111.111)
    assert pb.engine_w == pytest.approx(11111.111 / 0.9 / 0.92)
    total = (pb.transmission_loss_w + pb.driveline_loss_w + pb.slip_loss_w + pb.rolling_loss_w
             + pb.output_w)
    assert total == pytest.approx(pb.engine_w)  # eq. 3/7
    assert pb.running_gear_efficiency == pytest.approx(9000.0 / 11111.111)
    # Eq. 1/8: 215 g/kWh × 100 kW / 36 km/h = 597.22 g/km
    assert efficiency.consumption_per_km(100e3, 10.0, e) == pytest.approx(597.222, abs=1e-3)
    # Electric: 10 kW at 10 m/s = 1000 J/m = 277.78 Wh/km
    assert efficiency.consumption_per_km(10e3, 10.0, EnergySource("electric", drive_efficiency=0.9)
                                         ) == pytest.approx(277.778, abs=1e-3)
    assert math.isnan(efficiency.consumption_per_km(10e3, 0.0, e))


def test_mobility_by_hand() -> None:
    # F_ψ = 1000 N; grip Σ μ R_z = 0.5 × 4 × 2500 = 5000 N → p_μ = 0.8;
    # drive Σ min(T/r, μ R_z) = 4 × min(300/0.3, 1250) = 4000 N → p_x = 0.75
    m = efficiency.mobility_indices(1000.0, [2500.0] * 4, [0.5] * 4, [300.0] * 4, [0.3] * 4)
    assert m.p_mu == pytest.approx(0.8) and m.p_x == pytest.approx(0.75) and m.can_move
    m = efficiency.mobility_indices(6000.0, [2500.0] * 4, [0.5] * 4, [300.0] * 4, [0.3] * 4)
    assert m.p_mu < 0 and not m.can_move
