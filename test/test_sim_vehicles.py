"""Every shipped vehicle with every driveline kind: a hard start on rough gravel up a grade
stays finite, closes its energy books and a lock locks (light wheels used to blow up
behind a locked driveline: the explicit lock coupling against a 0.04 kg·m² robot wheel)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wheel_power_manager.config import config_dir, load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.sim.driveline import (
    LOCK_DAMPING_NMSPRAD,
    LOCK_STIFFNESS_NMPRAD,
    MechanicalConfig,
    MechanicalDriveline,
    lock_coupling,
)
from wheel_power_manager.sim.runner import run
from wheel_power_manager.sim.scenario import load_scenario
from wheel_power_manager.sim.simulation import Simulation, make_path_terrain
from wheel_power_manager.sim.terrain import TerrainSegment

VEHICLES = sorted(p.stem for p in (config_dir() / "vehicles").glob("*.yaml"))
DRIVELINES = ("open", "lsd", "locked", "locked_axles", "locked_axles_lsd", "optimal")
SECONDS = 3.0


def _scenario_file(tmp: Path, vehicle: str) -> Path:
    """Full acceleration from standstill on rough gravel up 8 %, one tyre 2 % large (so a
    lock winds up and power circulates)."""
    veh = load_vehicle(vehicle)
    dev = [0.0] * veh.n_wheels
    dev[int(np.flatnonzero(veh.driven)[0])] = 0.02
    path = tmp / f"hard_{vehicle}.yaml"
    path.write_text(f"""
name: hard_{vehicle}
vehicle: {vehicle}
duration_s: {SECONDS}
seed: 7
terrain:
  surface: gravel
  friction_variation: {{std: 0.05, correlation_length_m: 2.0}}
  rolling_resistance_variation: {{std: 0.10, correlation_length_m: 2.0}}
  grade_percent: 8.0
  roughness_class: C
wheels:
  radius_deviation: {dev}
driver: {{accel_limit_mps2: 3.0, jerk_mps3: 20.0, target_speed_mps: 6.0}}
""")
    return path


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_every_vehicle_and_driveline_stays_finite_and_balanced(vehicle: str,
                                                               tmp_path: Path) -> None:
    sc = load_scenario(_scenario_file(tmp_path, vehicle))
    driven = sc.vehicle.driven
    for dl in DRIVELINES:
        rec = run(sc, dl, controller="truth")
        for name in ("speed_mps", "wheel_speed_radps", "wheel_torque_nm", "slip",
                     "normal_load_n", "source_j"):
            assert np.all(np.isfinite(getattr(rec, name))), (dl, name)
        f = rec.final
        assert f.source_j > 0.0 and rec.distance_m[-1] > 1.0, dl
        assert abs(f.residual_j) <= 0.005 * f.source_j, (dl, f.residual_j / f.source_j)
        w = rec.wheel_speed_radps[30:][:, driven]  # after the first 0.3 s (the wind-up)
        axle = 0.5 * (w[:, 0::2] + w[:, 1::2])
        # free, the 2 % tyre turns ~2 % slower; locked, within a quarter of that (the
        # coupling's wind-up on the rough road) of the others
        tol = 0.005 * np.mean(np.abs(w), axis=1) + 0.01
        spread = np.ptp(w, axis=1)
        if dl == "open":
            assert np.max(spread - 2.0 * tol) > 0.0  # so the check below can tell
        if dl == "locked":
            assert np.all(spread < tol), (dl, float(np.max(spread / tol)))
        if dl.startswith("locked_axles"):
            assert np.all(np.ptp(axle, axis=1) < tol), dl
        if dl == "locked":
            # the large tyre is made to turn as fast as its axle partner: it slips more and
            # drives more
            tq = np.mean(rec.wheel_torque_nm[30:][:, driven], axis=0)
            assert tq[0] > 1.05 * tq[1], tq


def test_robot_locked_at_constant_engine_torque_stays_locked() -> None:
    """The original failure: robot_4x4, everything locked, 50 N·m, went NaN within steps."""
    veh = load_vehicle("robot_4x4")
    spec = uniform_terrain(load_surfaces()["gravel"], veh.n_wheels)
    path = make_path_terrain((TerrainSegment(0.0, spec),), veh.n_wheels, 3)
    sim = Simulation(veh, path, driveline=MechanicalConfig("locked", "locked"), seed=3)
    for _ in range(200):
        sim.advance_engine(50.0, 0.01)
        om = sim.plant.omega
        assert np.all(np.isfinite(om))
    assert float(np.ptp(sim.plant.omega)) < 0.02
    e = sim.energy()
    assert abs(e.residual_j) <= 1e-6 * e.source_j
    assert sim.plant.vx > 1.0


def test_lock_coupling_is_the_stiff_one_for_heavy_wheels_and_stable_for_light() -> None:
    assert lock_coupling(32.3 * 0.93, 1e-3) == (LOCK_STIFFNESS_NMPRAD, LOCK_DAMPING_NMSPRAD)
    assert lock_coupling(7.31 * 0.93, 1e-3) == (LOCK_STIFFNESS_NMPRAD, LOCK_DAMPING_NMSPRAD)
    # the per-step map of the relative mode (the kernel's: torque at the start of the step,
    # wind-up with the mid-step speed) has spectral radius < 1 for every inertia, and is
    # dead-beat where the coupling is softened
    dt = 1e-3
    for j in (0.04 * 0.8, 1.2 * 0.93, 7.31 * 0.93, 32.3 * 0.93, 1e4):
        k, c = lock_coupling(j, dt)
        a = dt / j
        m = np.array([[1.0 - a * k * dt / 2.0, dt * (1.0 - a * c / 2.0)], [-a * k, 1.0 - a * c]])
        rho = float(np.max(np.abs(np.linalg.eigvals(m))))
        assert rho < 1.0, j
        if k < LOCK_STIFFNESS_NMPRAD:
            assert rho < 1e-6, j
    dl = MechanicalDriveline(load_vehicle("robot_4x4"), MechanicalConfig("locked", "locked"))
    dl.prepare(5e-4)
    ka, ca, kw, cw = dl.lock_couplings
    assert (kw, cw) == lock_coupling(0.04 * 0.8, 5e-4)
    assert (ka, ca) == lock_coupling(2.0 * 0.04 * 0.8, 5e-4)
