"""Drivelines: locked axles make circulating power, open differentials are limited by the
low-μ wheel, the LSD bias, the mechatronic actuator lag and limits."""

from __future__ import annotations

import numpy as np
import pytest

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import TerrainSpec, uniform_terrain
from wheel_power_manager.errors import InputError
from wheel_power_manager.sim.driveline import (
    MechanicalConfig,
    MechanicalDriveline,
    MechatronicDriveline,
)
from wheel_power_manager.sim.plant import PlantOptions
from wheel_power_manager.sim.simulation import Simulation, make_path_terrain
from wheel_power_manager.sim.terrain import TerrainSegment

VEH = load_vehicle("man_10t_8x8")
SURF = load_surfaces()


def _sim(cfg: MechanicalConfig | str, spec: TerrainSpec, **opts: object) -> Simulation:
    path = make_path_terrain((TerrainSegment(0.0, spec),), VEH.n_wheels, 1)
    return Simulation(VEH, path, driveline=cfg, seed=1,
                      plant_options=PlantOptions(**opts))  # type: ignore[arg-type]


def _cruise(sim: Simulation, engine_nm: float, seconds: float) -> None:
    for _ in range(int(seconds / 0.01)):
        sim.advance_engine(engine_nm, 0.01)


def test_locked_axle_with_2pct_radius_mismatch_has_negative_power_flow() -> None:
    """Axle 1 tyres 2 % larger, all axles locked together: the small-radius wheels are
    dragged, their torque is negative and power flows back into the driveline."""
    spec = uniform_terrain(SURF["concrete"], VEH.n_wheels)
    sim = _sim(MechanicalConfig("locked", "open"), spec, initial_speed_mps=5.0,
               radius_scale=np.array([1.02, 1.02, 1, 1, 1, 1, 1, 1]))
    _cruise(sim, 1500.0, 3.0)  # about what cruising at 5 m/s needs
    tr = sim.truth()
    power = tr.wheel_torque_nm * tr.wheel_speed_radps
    assert np.any(power < -1000.0), power  # at least one wheel returns > 1 kW
    assert np.all(power[:2] > 0.0)  # the large tyres drive
    # the axle speeds are held equal by the constraint (kinematic discrepancy → slip)
    axle_w = tr.wheel_speed_radps.reshape(4, 2).mean(axis=1)
    assert np.ptp(axle_w) < 1e-3 * axle_w.mean()
    e = sim.energy()
    assert np.sum(e.wheel_negative_j) < -1000.0
    assert abs(e.residual_j) / e.source_j < 0.005
    # the same vehicle with open differentials has no circulating power
    sim_open = _sim(MechanicalConfig("open", "open"), spec, initial_speed_mps=5.0,
                    radius_scale=np.array([1.02, 1.02, 1, 1, 1, 1, 1, 1]))
    _cruise(sim_open, 1500.0, 3.0)
    tro = sim_open.truth()
    assert np.all(tro.wheel_torque_nm * tro.wheel_speed_radps > 0.0)
    eo = sim_open.energy()
    # circulating power costs: branch losses (η⁺ out, η⁻ back) and slip, for the same
    # engine torque over the same time
    assert e.driveline_branch_loss_j + e.slip_loss_j > \
        5.0 * (eo.driveline_branch_loss_j + eo.slip_loss_j)


def test_open_differential_on_split_mu_is_limited_by_the_low_mu_wheel() -> None:
    s = SURF
    spec = TerrainSpec((s["dry_asphalt"], s["ice"]) * 4,
                       uniform_terrain(s["ice"], 8).friction_variation,
                       uniform_terrain(s["ice"], 8).rolling_resistance_variation, 0.0, None)
    sim = _sim(MechanicalConfig("open", "open"), spec)
    _cruise(sim, 40000.0, 1.0)  # far more than the ice can take
    before = sim.truth()
    sim.advance_engine(40000.0, 0.01)
    tr = sim.truth()
    f = tr.force_long_n
    cap = tr.friction * tr.normal_load_n
    # each axle: the dry wheel gets the same torque as the spinning ice wheel
    np.testing.assert_allclose(tr.wheel_torque_nm[0::2], tr.wheel_torque_nm[1::2], rtol=1e-9)
    assert np.any(tr.slip[1::2] > 0.5)  # the weakest ice wheels spin (governor-limited)
    # ... so the dry wheel's force is what the ice wheel takes: its tyre force plus the
    # torque spent spinning it up (J ω̇ / r), and the dry wheel uses little of its grip
    spin_up = VEH.wheel_inertia_kgm2[1::2] * (tr.wheel_speed_radps[1::2]
                                              - before.wheel_speed_radps[1::2]) / 0.01
    ice_side = f[1::2] + spin_up / tr.rolling_radius_m[1::2]
    np.testing.assert_allclose(f[0::2], ice_side * 0.95 * 0.95 / 0.95 ** 2, rtol=0.08)
    assert np.all(f[0::2] < 0.5 * cap[0::2])
    total = float(np.sum(f))
    assert total <= 2.0 * float(np.sum(cap[1::2])) * 1.1
    # an LSD with bias 2 gets about twice as much onto the dry side
    sim_lsd = _sim(MechanicalConfig("open", "lsd", 2.0), spec)
    _cruise(sim_lsd, 40000.0, 1.0)
    tl = sim_lsd.truth()
    ratio = tl.wheel_torque_nm[0::2] / tl.wheel_torque_nm[1::2]
    dw = np.abs(tl.wheel_speed_radps[0::2] - tl.wheel_speed_radps[1::2])
    # full bias (η⁺ on both sides) where the pair slips by ≥ 0.5 rad/s, none below 0.25
    np.testing.assert_allclose(ratio[dw >= 0.5], 2.0, rtol=0.02)
    np.testing.assert_allclose(ratio[dw <= 0.25], 1.0, rtol=0.02)
    assert np.any(dw >= 0.5)
    assert float(np.sum(tl.force_long_n)) > total  # the bias puts more on the dry side


def test_lsd_bias_ramp_and_locked_coupling_torques_sum_to_input() -> None:
    dl = MechanicalDriveline(VEH, MechanicalConfig("lsd", "lsd", 2.0))
    dl.set_input_torque(8000.0, vehicle_speed_mps=6.0)
    omega = np.full(8, 10.0)
    t_equal = dl.torque(omega, 1e-3)
    np.testing.assert_allclose(dl.branch_nm, 1000.0)
    assert np.all(t_equal == pytest.approx(950.0))
    omega[1] += 1.0  # a1_right spins 1 rad/s faster: full bias, left (slower) gets 2/3
    dl.torque(omega, 1e-3)
    assert dl.branch_nm[0] / dl.branch_nm[1] == pytest.approx(2.0)
    assert float(np.sum(dl.branch_nm)) == pytest.approx(8000.0)
    with pytest.raises(InputError):
        MechanicalConfig("open", "welded")  # type: ignore[arg-type]


def test_mechatronic_lag_and_limits() -> None:
    dl = MechatronicDriveline(VEH, tau_s=0.02)
    dl.set_command(np.full(8, 1e6))
    assert np.all(dl.command_nm == VEH.max_torque_nm)
    omega = np.full(8, 1.0)
    t = np.zeros(8)
    for _ in range(20):
        t = dl.torque(omega, 1e-3)
    # after one time constant: 1 − e^−1 of the command
    np.testing.assert_allclose(t, VEH.max_torque_nm * (1 - np.exp(-1.0)), rtol=1e-6)
    fast = np.full(8, 30.0)  # 10 kN·m at 30 rad/s is 300 kW > 60 kW rating
    for _ in range(200):
        t = dl.torque(fast, 1e-3)
    assert np.all(np.abs(t * fast) <= VEH.max_power_w + 1e-6)
    with pytest.raises(InputError):
        MechatronicDriveline(VEH, tau_s=0.0)
