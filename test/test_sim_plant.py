"""Plant and simulation: energy balance, determinism, tyre agreement with core, stability."""

from __future__ import annotations

import numpy as np
import pytest

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core import tire
from wheel_power_manager.core.terrain import RandomField, TerrainSpec, uniform_terrain
from wheel_power_manager.core.types import SensorFrame
from wheel_power_manager.errors import InputError
from wheel_power_manager.sim.driveline import MechanicalConfig
from wheel_power_manager.sim.metrics import energy_residual
from wheel_power_manager.sim.plant import PlantOptions
from wheel_power_manager.sim.runner import run
from wheel_power_manager.sim.scenario import load_scenario
from wheel_power_manager.sim.simulation import Simulation, make_path_terrain
from wheel_power_manager.sim.terrain import TerrainSegment

VEH = load_vehicle("man_10t_8x8")
SURF = load_surfaces()


def _rough_spec(surface: str = "concrete", rough: str | None = "C") -> TerrainSpec:
    base = uniform_terrain(SURF[surface], VEH.n_wheels)
    return TerrainSpec(base.surfaces, RandomField(1.0, 0.05, 10.0), RandomField(1.0, 0.1, 10.0),
                       0.02, rough)


def _sim(driveline: str | MechanicalConfig = "mechatronic", spec: TerrainSpec | None = None,
         seed: int = 3, **opts: object) -> Simulation:
    path = make_path_terrain((TerrainSegment(0.0, spec or _rough_spec()),), VEH.n_wheels, seed)
    return Simulation(VEH, path, driveline=driveline, seed=seed,
                      plant_options=PlantOptions(**opts))  # type: ignore[arg-type]


def test_energy_balance_closed_loop_run_within_half_a_percent() -> None:
    """Closed loop with the product pipeline: source energy = ΔKE + ΔPE + every loss."""
    sc = load_scenario("paper_fig4")
    rec = run(sc, "optimal", duration_s=4.0)
    _res, rel = energy_residual(rec.final)
    assert rec.final.source_j > 1e5
    assert abs(rel) < 0.005
    # and the pieces are all there: slips, rolling, drag, driveline, kinetic energy
    f = rec.final
    assert f.slip_loss_j > 0 and f.rolling_loss_j > 0 and f.drag_loss_j > 0
    assert f.driveline_branch_loss_j > 0 and f.kinetic_j > 0


@pytest.mark.parametrize("cfg", [MechanicalConfig("locked", "locked"),
                                 MechanicalConfig("open", "lsd")])
def test_energy_balance_mechanical_on_rough_grade(cfg: MechanicalConfig) -> None:
    sim = _sim(cfg, radius_scale=np.array([1.02, 1, 1, 1, 1, 1, 1, 0.99]))
    for _ in range(300):
        sim.advance_engine(9000.0, 0.01)
    e = sim.energy()
    assert e.potential_j > 0  # 2 % grade climbed
    assert abs(e.residual_j) / e.source_j < 0.005


def test_determinism_bit_for_bit() -> None:
    sc = load_scenario("paper_fig4")
    a = run(sc, "optimal", duration_s=2.0)
    b = run(sc, "optimal", duration_s=2.0)
    for name in ("speed_mps", "wheel_torque_nm", "slip", "normal_load_n", "source_j"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    c = run(sc.with_changes(seed=sc.seed + 1), "optimal", duration_s=2.0)
    assert not np.array_equal(a.normal_load_n, c.normal_load_n)


def test_tyre_force_matches_core_magic_formula_in_steady_state() -> None:
    sim = _sim(spec=uniform_terrain(SURF["concrete"], VEH.n_wheels), seed=0)
    for _ in range(300):
        sim.advance(np.full(8, 800.0), 0.01)
    f = sim.plant.forces
    s = load_surfaces()["concrete"]
    ref = tire.force_n(f.slip, f.normal_load_n, f.friction, s.b, s.c, s.e)
    np.testing.assert_allclose(f.force_long_n, ref, rtol=2e-3, atol=1.0)


def test_standstill_stays_at_rest_and_spin_on_ice_stays_finite() -> None:
    sim = _sim(spec=uniform_terrain(SURF["concrete"], VEH.n_wheels), seed=0)
    for _ in range(100):
        sim.advance(np.zeros(8), 0.01)
    assert abs(sim.truth().speed_mps) < 1e-6
    assert np.all(np.abs(sim.truth().wheel_speed_radps) < 1e-5)
    ice = _sim(spec=uniform_terrain(SURF["ice"], VEH.n_wheels), seed=0)
    for _ in range(200):
        ice.advance(np.full(8, 8000.0), 0.01)
    tr = ice.truth()
    assert np.all(np.isfinite(tr.wheel_speed_radps)) and np.all(tr.slip > 0.5)
    # the ice can give at most μ W: the vehicle cannot accelerate faster than μ g
    assert tr.speed_mps <= 0.1 * 9.81 * 2.0 * 1.05


def test_load_transfer_under_acceleration_loads_the_rear() -> None:
    sim = _sim(spec=uniform_terrain(SURF["dry_asphalt"], VEH.n_wheels), seed=0)
    static = sim.truth().normal_load_n.copy()
    for _ in range(100):
        sim.advance(np.full(8, 3000.0), 0.01)
    rz = sim.truth().normal_load_n
    assert rz[6] > static[6] and rz[0] < static[0]
    assert abs(np.sum(rz) - VEH.weight_n) / VEH.weight_n < 0.01


def test_advance_returns_sensor_frames_and_rejects_bad_input() -> None:
    sim = _sim()
    fr = sim.advance(np.full(8, 500.0), 0.01)
    assert isinstance(fr, SensorFrame) and fr.wheel_speed_radps.shape == (8,)
    assert fr.accel_mps2 is not None and np.all(np.isfinite(fr.accel_mps2))
    # a NaN command entry is taken as zero torque, never integrated
    fr = sim.advance(np.array([np.nan] + [500.0] * 7), 0.01)
    assert np.all(np.isfinite(sim.truth().wheel_speed_radps))
    with pytest.raises(InputError):
        sim.advance(np.zeros(7), 0.01)
    with pytest.raises(InputError):
        sim.advance(np.zeros(8), float("nan"))
    with pytest.raises(InputError):
        sim.advance_engine(100.0, 0.01)
