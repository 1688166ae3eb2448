"""The plant's compiled step against independent references: one step against the equations
in numpy (the core's Magic Formula, the implicit wheel/chassis system solved as a linear
system), the kernel's terrain lookup against ``PathTerrain.fields``, one control period in
one call against the same period stepped piece by piece, NaN safety, and the sensors'
compiled readings against the channel equations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core import tire
from wheel_power_manager.core.terrain import RandomField, TerrainSpec, uniform_terrain
from wheel_power_manager.sim import plant_kernel as pk
from wheel_power_manager.sim.driveline import MechanicalConfig
from wheel_power_manager.sim.plant import Plant, PlantOptions
from wheel_power_manager.sim.sensors import SensorModel, SensorSettings
from wheel_power_manager.sim.simulation import Simulation, make_path_terrain
from wheel_power_manager.sim.terrain import GradePoint, PathTerrain, TerrainSegment

VEH = load_vehicle("man_10t_8x8")
SURF = load_surfaces()


def _rough(surface: str = "concrete") -> TerrainSpec:
    base = uniform_terrain(SURF[surface], VEH.n_wheels)
    return TerrainSpec(base.surfaces, RandomField(1.0, 0.05, 10.0), RandomField(1.0, 0.1, 10.0),
                       0.02, "C")


def _reference_step(p: Plant, torque: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """One plant step from ``p``'s state, written from the equations in numpy (no terrain
    lookup in this step: μ, f, B, C, E and the road ramp are the held ones)."""
    cs, ws, pp = p._cs, p._ws, p._pp
    vx, vy, r = cs[pk.C_VX], cs[pk.C_VY], cs[pk.C_R]
    q, qd = cs[pk.C_Q0:pk.C_Q2 + 1], cs[pk.C_QD0:pk.C_QD2 + 1]
    a, b, k, c, jw = p.a, p.b, p.k, p.c, p.j
    mu, froll = ws[pk.S_MU], ws[pk.S_FROLL]
    bb, cc, ee = ws[pk.S_TB], ws[pk.S_TC], ws[pk.S_TE]
    om = ws[pk.S_OM]
    road = ws[pk.S_ROAD] + ws[pk.S_DROAD]  # spring + damper force of the road input
    rz = np.maximum(road - k * (q[0] + q[1] * a + q[2] * b) - c * (qd[0] + qd[1] * a + qd[2] * b),
                    0.0)
    rad = p.r0 - pp[pk.P_SENS] * (rz - pp[pk.P_MEAN_STATIC])
    cs_, sn = np.cos(p.steer_rad), np.sin(p.steer_rad)

    def contact(vx_: float, vy_: float, r_: float) -> tuple[np.ndarray, np.ndarray]:
        vcx, vcy = vx_ - b * r_, vy_ + a * r_  # contact-point velocity, body frame
        return cs_ * vcx + sn * vcy, -sn * vcx + cs_ * vcy  # wheel frame

    u, w = contact(vx, vy, r)
    den = np.maximum(np.maximum(np.abs(om * rad), np.abs(u)), pk.V_EPS_MPS)
    slip = (om * rad - u) / den
    f0 = tire.force_n(slip, rz, mu, bb, cc, ee)
    # the plant's Jacobian leaves out dφ/dx = 1 − E + E/(1 + x²) (over-damped side)
    x = bb * slip
    dfds = tire.dforce_dslip(slip, rz, mu, bb, cc, ee) / (1.0 - ee + ee / (1.0 + x * x))
    kw = np.maximum(dfds, 0.0) * rad / den  # ∂F/∂(ω r) · r
    roll = froll * rz * (1.0 if cs[pk.C_ROLL_FULL] else np.tanh(u / pk.V_ROLL_MPS))
    m, weight = pp[pk.P_M], pp[pk.P_WEIGHT]
    sin_g = cs[pk.C_SIN_G]
    drag = pp[pk.P_DRAG_K] * vx * abs(vx)
    # unknowns [Δω_1..n, Δu]: J Δω = dt (T − r F), F = f0 + kw (Δω − Δu / r),
    # m Δu = dt (Σ (F − R) − drag − W sin θ + m vy r)
    n = p.n
    mat = np.zeros((n + 1, n + 1))
    rhs = np.zeros(n + 1)
    mat[:n, :n] = np.diag(jw + dt * rad * kw)
    mat[:n, n] = -dt * kw
    rhs[:n] = dt * (torque - rad * f0)
    mat[n, :n] = -dt * kw
    mat[n, n] = m + dt * np.sum(kw / rad)
    rhs[n] = dt * (np.sum(f0 - roll) - drag - weight * sin_g + m * vy * r)
    sol = np.linalg.solve(mat, rhs)
    d_om, du = sol[:n], sol[n]
    fl = f0 + kw * (d_om - du / rad)
    d = mu * rz
    side = -np.sqrt(np.maximum(d * d - fl * fl, 0.0)) * np.tanh(
        bb * cc * w / np.maximum(np.abs(u), pk.V_LAT_FLOOR_MPS))
    fx_i = cs_ * (fl - roll) - sn * side
    fy_i = sn * (fl - roll) + cs_ * side
    fx, fy, mz = fx_i.sum(), fy_i.sum(), np.sum(a * fy_i - b * fx_i)
    vx_n = vx + dt * ((fx - drag - weight * sin_g) / m + vy * r)
    vy_n = vy + dt * (fy / m - vx * r)
    r_n = r + dt * mz / p.iz
    qd_n = qd + dt * np.array([(rz.sum() - cs[pk.C_W_COS]) / p.m,
                               (np.sum(rz * a) + p.h * fx) / p.ip,
                               (np.sum(rz * b) + p.h * fy) / p.ir])
    u_m, _ = contact(0.5 * (vx + vx_n), 0.5 * (vy + vy_n), 0.5 * (r + r_n))
    e_slip = cs[pk.C_E_SLIP] + dt * np.sum(fl * (rad * (om + 0.5 * d_om) - u_m))
    return {"vx": np.array([vx_n]), "vy": np.array([vy_n]), "r": np.array([r_n]),
            "omega": om + d_om, "q": q + dt * qd_n, "qd": qd_n, "slip": slip, "fl": fl,
            "rz": rz, "e_slip": np.array([e_slip])}


@pytest.mark.parametrize("steer_deg", [0.0, 6.0])
def test_plant_step_matches_the_equations(steer_deg: float) -> None:
    path = make_path_terrain((TerrainSegment(0.0, _rough()),), VEH.n_wheels, 2)
    p = Plant(VEH, path, PlantOptions(initial_speed_mps=4.0, radius_load_sensitivity_mpn=3e-7,
                                      radius_scale=np.linspace(0.98, 1.02, 8)))
    steer = np.where(np.arange(8) < 4, np.radians(steer_deg), 0.0)
    p.set_steer(steer)
    # drive, brake and spin wheels: slips of both signs, some past the force peak
    torque = np.array([9000.0, 1000.0, -4000.0, 200.0, 20000.0, 3000.0, 0.0, -800.0])
    for _ in range(33):  # mid-period: the next step has no terrain lookup
        p.step(torque, 1e-3)
    assert p._cnt[pk.K_SLOW] < pk.TERRAIN_EVERY
    ref = _reference_step(p, torque, 1e-3)
    p.step(torque, 1e-3)
    got = {"vx": np.array([p.vx]), "vy": np.array([p.vy]), "r": np.array([p.r]),
           "omega": p.omega, "q": p.q, "qd": p.qd, "slip": p.forces.slip,
           "fl": p.forces.force_long_n, "rz": p.forces.normal_load_n,
           "e_slip": np.array([p.books.slip_j])}
    assert np.any(np.abs(ref["slip"]) > 0.2) and np.any(ref["slip"] < 0.0)
    for key, val in ref.items():
        np.testing.assert_allclose(got[key], val, rtol=1e-9, atol=1e-12, err_msg=key)


def test_kernel_terrain_lookup_matches_path_terrain_fields() -> None:
    """Segments per wheel contact point and a grade profile: what the kernel holds for a
    terrain period is ``PathTerrain.fields`` / ``grade_rad`` at the period's start."""
    segs = (TerrainSegment(0.0, _rough()), TerrainSegment(0.5, uniform_terrain(
        SURF["gravel"], 8)), TerrainSegment(3.0, uniform_terrain(SURF["wet_asphalt"], 8)))
    grade = (GradePoint(0.0, 0.0), GradePoint(1.0, 0.05), GradePoint(4.0, 0.12))
    terrain = PathTerrain(segs, 8, seed=3, grade=grade, length_m=200.0)
    p = Plant(VEH, terrain, PlantOptions(initial_speed_mps=8.0))
    for period in range(50):
        s0 = p.s_m
        rows, shape = terrain.fields(s0 + p.a)
        for _ in range(pk.TERRAIN_EVERY):
            p.step(np.full(8, 3000.0), 1e-3)
        held = p._ws
        np.testing.assert_allclose(held[pk.S_MU], rows[:, 0], rtol=1e-15, err_msg=str(period))
        np.testing.assert_allclose(held[pk.S_FROLL], rows[:, 1], rtol=1e-15)
        np.testing.assert_array_equal(held[[pk.S_TB, pk.S_TC, pk.S_TE]], shape.T)
        assert p._cs[pk.C_GRADE] == pytest.approx(terrain.grade_rad(s0), rel=1e-14)
    assert p.s_m > 3.2  # crossed both segment starts and the grade break points
    np.testing.assert_array_equal(p.forces.friction, terrain.fields(s0 + p.a)[0][:, 0])


@pytest.mark.parametrize("cfg", [MechanicalConfig("locked", "locked"),
                                 MechanicalConfig("lsd", "lsd"), "mechatronic"])
def test_one_call_per_period_equals_stepping_piece_by_piece(
        cfg: MechanicalConfig | str) -> None:
    """``Simulation.advance*`` (driveline and plant in one kernel call) against the same
    steps through the driveline's and the plant's own calls: bit for bit."""
    path = make_path_terrain((TerrainSegment(0.0, _rough()),), VEH.n_wheels, 5)
    opts = PlantOptions(radius_scale=np.array([1.02, 1.02, 1, 1, 1, 1, 1, 0.99]))
    one = Simulation(VEH, path, driveline=cfg, plant_options=opts)
    two = Simulation(VEH, path, driveline=cfg, plant_options=opts)
    dl = two.mechanical if two.mechanical is not None else two.mechatronic
    assert dl is not None
    for k in range(60):
        if one.mechanical is not None and two.mechanical is not None:
            one.advance_engine(12000.0, 0.01)
            two.mechanical.set_input_torque(12000.0, two.plant.vx)
        else:
            cmd = np.full(8, 1500.0 + 30.0 * k)
            one.advance(cmd, 0.01)
            assert two.mechatronic is not None
            two.mechatronic.set_command(cmd)
        for _ in range(10):
            two.plant.step(dl.torque(two.plant.omega, 1e-3), 1e-3)
            dl.book(two.plant.omega_mid, 1e-3)
    for name in ("omega", "q", "qd", "wheel_pos_j", "wheel_neg_j", "wheel_torque_nm"):
        np.testing.assert_array_equal(getattr(one.plant, name), getattr(two.plant, name), name)
    assert one.energy().source_j == two.energy().source_j
    assert abs(one.energy().residual_j) < 1e-6 * one.energy().source_j


def test_nan_state_propagates_without_leaving_the_tables() -> None:
    """A NaN state must reach the caller's finiteness checks, never index outside the
    terrain table or crash."""
    p = Plant(VEH, make_path_terrain((TerrainSegment(0.0, _rough()),), 8, 1))
    p.step(np.full(8, 500.0), 1e-3)
    p._cs[pk.C_S] = np.nan
    p._cnt[pk.K_SLOW] = pk.TERRAIN_EVERY  # force a terrain lookup at the NaN position
    p.step(np.full(8, 500.0), 1e-3)
    assert np.all(np.isnan(p.forces.friction)) and not np.isfinite(p.vx)
    q = Plant(VEH, make_path_terrain((TerrainSegment(0.0, _rough()),), 8, 1))
    q.step(np.array([np.nan] + [500.0] * 7), 1e-3)
    assert np.isnan(q.omega[0]) and not np.isfinite(q.vx)
    # a position whose remainder rounds up to the grid period wraps to the grid's start
    length = q.terrain.length_m
    n_grid = round(length / q.terrain.grid_m)
    u = pk._grid_u(length - 1e-13, length, 1.0 / q.terrain.grid_m, n_grid)
    assert 0.0 <= u < n_grid
    assert pk._grid_u(-1e-300, length, 1.0 / q.terrain.grid_m, n_grid) < n_grid


def test_sensor_readings_match_the_channel_equations_and_take_read_only_arrays() -> None:
    """Each channel = truth (+ bias) + std · its own normal of the frame's draw, in the
    documented order (wheel speeds, torques, accel, gyro, ground speed, deflections)."""
    sim = Simulation(VEH, make_path_terrain((TerrainSegment(0.0, _rough()),), 8, 4))
    for _ in range(30):
        sim.advance(np.full(8, 2500.0), 0.01)
    tr = sim.truth()
    arrays: dict[str, object] = {}
    for f in dataclasses.fields(tr):
        val = getattr(tr, f.name)
        if isinstance(val, np.ndarray):
            arrays[f.name] = val = val.copy()
            val.setflags(write=False)
    frozen = dataclasses.replace(tr, **arrays)  # type: ignore[arg-type]
    st = SensorSettings(wheel_speed_bias_radps=0.1, accel_bias_mps2=0.02, gyro_bias_radps=1e-3)
    frame = SensorModel(8, st, seed=9).measure(frozen)
    z = np.random.default_rng(9).standard_normal(3 * 8 + 7)
    n = 8
    np.testing.assert_allclose(frame.wheel_speed_radps, tr.wheel_speed_radps + 0.1
                               + st.wheel_speed_noise_radps * z[:n], rtol=1e-15)
    np.testing.assert_allclose(frame.wheel_torque_nm, tr.wheel_torque_nm
                               + st.wheel_torque_noise_nm * z[n:2 * n], rtol=1e-15)
    assert frame.suspension_deflection_m is not None
    np.testing.assert_allclose(frame.suspension_deflection_m, tr.suspension_deflection_m
                               + st.suspension_noise_m * z[2 * n + 7:], rtol=1e-13)
    tilt = tr.grade_rad - tr.pitch_rad
    g = 9.80665
    accel = np.array([tr.accel_x_mps2 + g * np.sin(tilt), tr.accel_y_mps2
                      + g * np.sin(tr.roll_rad), g * np.cos(tilt)])
    assert frame.accel_mps2 is not None and frame.gyro_radps is not None
    np.testing.assert_allclose(frame.accel_mps2, accel + 0.02 + st.accel_noise_mps2
                               * z[2 * n:2 * n + 3], rtol=1e-14)
    gyro = np.array([tr.roll_rate_radps, tr.pitch_rate_radps, tr.yaw_rate_radps])
    np.testing.assert_allclose(frame.gyro_radps, gyro + 1e-3 + st.gyro_noise_radps
                               * z[2 * n + 3:2 * n + 6], rtol=1e-14, atol=1e-15)
    assert frame.ground_speed_mps == pytest.approx(tr.speed_mps + st.ground_speed_noise_mps
                                                   * z[2 * n + 6], rel=1e-15)
