"""Closed loop: driver → controller → driveline → plant → sensors, recorded per control
period.

Controllers for the mechatronic driveline implement :class:`WheelTorqueController`
(``step(t_s, frame, demand) -> torque_nm``): :class:`PipelineController` is the product
(estimator, inverse dynamics, allocator, safety gate); :class:`TruthAllocationController`
feeds the allocator the plant's true state (an upper bound on what estimation allows).
A mechanical driveline gets its engine torque from :class:`EngineController` — the
driver's foot: the same inverse dynamics on the same state, through the differentials.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..allocation import AllocatorSettings, build_problem, make_allocator
from ..core.dynamics import required_traction
from ..core.efficiency import mobility_indices
from ..core.terrain import TerrainSpec
from ..core.types import Demand, SensorFrame
from ..core.vehicle import GRAVITY_MPS2, FloatArray, VehicleParams
from ..errors import InputError
from .driveline import MechanicalConfig
from .driver import Driver
from .scenario import Scenario
from .simulation import EnergyLedger, Simulation

if TYPE_CHECKING:
    from ..pipeline import CycleOutput

#: --driveline names: mechatronic strategies, and mechanical configurations
MECHATRONIC_STRATEGIES: tuple[str, ...] = ("optimal", "equal_torque", "load_proportional")
MECHANICAL_PRESETS: dict[str, MechanicalConfig] = {
    "open": MechanicalConfig("open", "open"),
    "locked": MechanicalConfig("locked", "locked"),
    "lsd": MechanicalConfig("open", "lsd"),
    "locked_axles": MechanicalConfig("locked", "open"),
    "locked_axles_lsd": MechanicalConfig("locked", "lsd"),
}


#: The allocator's OSQP wall-clock time limit makes a result depend on machine load; a
#: simulation must be reproducible bit for bit, so its controllers lift the limit (the
#: iteration limit still bounds the work).
DETERMINISTIC_ALLOCATOR = AllocatorSettings(osqp_time_limit_s=1e3)


class WheelTorqueController(Protocol):
    name: str

    def step(self, t_s: float, frame: SensorFrame, demand: Demand) -> FloatArray: ...


class PipelineController:
    """The product's :class:`~wheel_power_manager.pipeline.Pipeline` as a controller."""

    def __init__(self, vehicle: VehicleParams, terrain: TerrainSpec, strategy: str = "optimal",
                 control_rate_hz: float = 100.0) -> None:
        from ..pipeline import Pipeline, PipelineSettings  # the product, imported on use

        self.name = f"pipeline:{strategy}"
        self.pipeline = Pipeline(vehicle, terrain,
                                 PipelineSettings(strategy=strategy,
                                                  control_rate_hz=control_rate_hz,
                                                  allocator=DETERMINISTIC_ALLOCATOR))
        self.last: CycleOutput | None = None

    def step(self, t_s: float, frame: SensorFrame, demand: Demand) -> FloatArray:
        out = self.pipeline.step(t_s, frame, demand)
        self.last = out
        return np.asarray(out.command.torque_nm, dtype=float)


class TruthAllocationController:
    """make_allocator + build_problem on the plant's true state (no estimator, no gate)."""

    def __init__(self, sim: Simulation, strategy: str = "optimal") -> None:
        self.name = f"truth:{strategy}"
        self.sim = sim
        self.allocator = make_allocator(strategy, sim.vehicle.n_wheels, DETERMINISTIC_ALLOCATOR)
        self._prev: FloatArray | None = None

    def step(self, t_s: float, frame: SensorFrame, demand: Demand) -> FloatArray:
        v = self.sim.vehicle
        tr = self.sim.truth()
        f = self.sim.plant.terrain.nominal(self.sim.plant.s_m + self.sim.plant.a)
        traction = required_traction(v, tr.speed_mps, demand.accel_x_mps2, tr.normal_load_n,
                                     f[:, 1], grade_rad=tr.grade_rad,
                                     yaw_accel_radps2=demand.yaw_accel_radps2)
        yaw = traction.yaw_moment_nm if demand.yaw_accel_radps2 != 0.0 else None
        problem = build_problem(v, speed_mps=tr.speed_mps, required_force_n=traction.total_force_n,
                                normal_load_n=tr.normal_load_n, friction=tr.friction,
                                tire_b=f[:, 2], tire_c=f[:, 3], tire_e=f[:, 4],
                                rolling_radius_m=tr.rolling_radius_m, yaw_moment_nm=yaw,
                                previous_torque_nm=self._prev,
                                wheel_speed_radps=tr.wheel_speed_radps)
        torque = np.asarray(self.allocator.allocate(problem).torque_nm, dtype=float)
        self._prev = torque
        return torque


class EngineController:
    """Engine torque (referred to wheel level) for the demanded acceleration: the same
    inverse dynamics (eq. 20) on the same true state as :class:`TruthAllocationController`,
    so a mechanical and a mechatronic run ask for the same total force."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        v = sim.vehicle
        self._r = float(np.mean(v.rolling_radius_m[v.driven]))

    def step(self, demand: Demand) -> float:
        tr = self.sim.truth()
        f = self.sim.plant.terrain.nominal(self.sim.plant.s_m + self.sim.plant.a)
        req = required_traction(self.sim.vehicle, tr.speed_mps, demand.accel_x_mps2,
                                tr.normal_load_n, f[:, 1], grade_rad=tr.grade_rad)
        return req.total_force_n * self._r


@dataclass(frozen=True)
class RunRecord:
    """One run, sampled at the end of every control period.  Per-wheel arrays are
    (periods, wheels); cumulative energies (J) let any window's efficiency be computed."""

    scenario: str
    driveline: str
    t_s: FloatArray
    speed_mps: FloatArray
    target_speed_mps: FloatArray
    accel_demand_mps2: FloatArray
    yaw_rate_radps: FloatArray
    distance_m: FloatArray
    wheel_torque_nm: FloatArray
    wheel_speed_radps: FloatArray
    slip: FloatArray
    force_long_n: FloatArray
    normal_load_n: FloatArray
    friction: FloatArray
    p_x: FloatArray
    p_mu: FloatArray
    #: cumulative energies, J (columns of EnergyLedger at each sample)
    source_j: FloatArray
    wheel_input_j: FloatArray
    branch_loss_j: FloatArray
    internal_loss_j: FloatArray
    slip_loss_j: FloatArray
    rolling_loss_j: FloatArray
    drag_loss_j: FloatArray
    kinetic_j: FloatArray
    potential_j: FloatArray
    final: EnergyLedger
    wall_time_s: float


def _controller(sim: Simulation, scenario: Scenario, strategy: str,
                source: str) -> WheelTorqueController:
    if source == "truth":
        return TruthAllocationController(sim, strategy)
    if source == "pipeline":
        return PipelineController(scenario.vehicle, scenario.terrain, strategy,
                                  scenario.control_rate_hz)
    raise InputError(f"controller source must be 'pipeline' or 'truth', got {source!r}")


def run(scenario: Scenario, driveline: str = "optimal", *, duration_s: float | None = None,
        controller: str = "pipeline",
        progress: Callable[[float], None] | None = None,
        wall_clock: Callable[[], float] | None = None,
        wrap_controller: Callable[[WheelTorqueController], WheelTorqueController] | None = None
        ) -> RunRecord:
    """Run ``scenario`` closed loop with ``driveline`` (a mechatronic strategy, a key of
    :data:`MECHANICAL_PRESETS`, or ``"standard"`` = the scenario's standard driveline).

    ``controller`` = ``"pipeline"`` (the product) or ``"truth"`` (allocator on true state).
    ``progress(fraction)`` is called about once per simulated second; ``wall_clock`` (e.g.
    ``time.perf_counter``) only measures the run's wall time — the loop never reads it.
    ``wrap_controller`` replaces the mechatronic controller by what it returns for it (a
    wrapper that times or logs its steps, say).
    """
    dur = scenario.duration_s if duration_s is None else float(duration_s)
    if not (np.isfinite(dur) and dur > 0.0):
        raise InputError(f"duration must be > 0 s, got {dur}")
    if driveline in MECHATRONIC_STRATEGIES:
        sim = Simulation.from_scenario(scenario, "mechatronic")
        inner = _controller(sim, scenario, driveline, controller)
        ctrl: WheelTorqueController | None = inner if wrap_controller is None else \
            wrap_controller(inner)
        engine = None
    else:
        cfg = scenario.standard_driveline if driveline == "standard" else \
            MECHANICAL_PRESETS.get(driveline)
        if cfg is None:
            raise InputError(f"unknown driveline {driveline!r}; expected one of "
                             f"{(*MECHATRONIC_STRATEGIES, 'standard', *MECHANICAL_PRESETS)}")
        sim = Simulation.from_scenario(scenario, cfg)
        ctrl = None
        engine = EngineController(sim)
    t0 = wall_clock() if wall_clock is not None else 0.0
    v = scenario.vehicle
    driver = Driver(scenario.driver)
    period = 1.0 / scenario.control_rate_hz
    n_cycles = round(dur / period)
    n = v.n_wheels
    recorder = CycleRecorder(n_cycles, n)
    frame = sim.sensors.measure(sim.truth())
    every = max(1, round(1.0 / period))
    for k in range(n_cycles):
        t = k * period
        tr = sim.truth()
        demand, steer = driver.step(t, tr.speed_mps, tr.yaw_rate_radps)
        sim.set_steer(steer)
        if ctrl is not None:
            frame = sim.advance(ctrl.step(t, frame, demand), period)
        else:
            assert engine is not None
            frame = sim.advance_engine(engine.step(demand), period)
        recorder.record(k, sim, v, driver.target_speed_mps(t), demand.accel_x_mps2)
        if progress is not None and (k + 1) % every == 0:
            progress((k + 1) / n_cycles)
    label = driveline if driveline != "standard" else f"standard({sim.mechanical.config.label})" \
        if sim.mechanical is not None else driveline
    return recorder.run_record(scenario.name, label, n_cycles, sim.energy(),
                               (wall_clock() - t0) if wall_clock is not None else float("nan"))


class CycleRecorder:
    """One row per control period of what a run did (truth, energy books, mobility), shared
    by :func:`run` and the ROS demo's plant so both produce the same :class:`RunRecord`."""

    SCALARS = ("t", "v", "vt", "ad", "r", "s", "px", "pmu", "src", "win", "br", "int", "sl",
               "rl", "dr", "ke", "pe")
    WHEEL = ("T", "w", "slip", "fx", "rz", "mu")

    def __init__(self, n_cycles: int, n_wheels: int) -> None:
        self._rec = {k: np.zeros(n_cycles) for k in self.SCALARS}
        self._wheel = {k: np.zeros((n_cycles, n_wheels)) for k in self.WHEEL}
        self._max_torque: FloatArray | None = None

    def record(self, k: int, sim: Simulation, v: VehicleParams, target_speed_mps: float,
               accel_demand_mps2: float) -> None:
        """Row ``k`` from the simulation's state now."""
        tr, e = sim.truth(), sim.energy()
        if self._max_torque is None:
            self._max_torque = np.where(v.driven, v.max_torque_nm, 0.0)
        resist = float(sim.plant.forces.rolling_resistance_n.sum()) + v.mass_kg \
            * GRAVITY_MPS2 * math.sin(tr.grade_rad) + sim.plant.drag_k * tr.speed_mps \
            * abs(tr.speed_mps)
        mob = mobility_indices(resist, tr.normal_load_n, tr.friction, self._max_torque,
                               tr.rolling_radius_m)
        rec, wheel = self._rec, self._wheel
        for key, val in (("t", tr.t_s), ("v", tr.speed_mps), ("vt", target_speed_mps),
                         ("ad", accel_demand_mps2), ("r", tr.yaw_rate_radps),
                         ("s", tr.distance_m), ("px", mob.p_x), ("pmu", mob.p_mu),
                         ("src", e.source_j), ("win", e.wheel_input_j),
                         ("br", e.driveline_branch_loss_j), ("int", e.driveline_internal_j),
                         ("sl", e.slip_loss_j + e.lateral_slip_loss_j),
                         ("rl", e.rolling_loss_j), ("dr", e.drag_loss_j), ("ke", e.kinetic_j),
                         ("pe", e.potential_j)):
            rec[key][k] = val
        for key, arr in (("T", tr.wheel_torque_nm), ("w", tr.wheel_speed_radps),
                         ("slip", tr.slip), ("fx", tr.force_long_n), ("rz", tr.normal_load_n),
                         ("mu", tr.friction)):
            wheel[key][k] = arr

    def run_record(self, scenario: str, label: str, n_done: int, final: EnergyLedger,
                   wall_time_s: float) -> RunRecord:
        """The first ``n_done`` rows (at least one) as a :class:`RunRecord`."""
        m = max(n_done, 1)
        r = {k: a[:m] for k, a in self._rec.items()}
        w = {k: a[:m] for k, a in self._wheel.items()}
        return RunRecord(
            scenario=scenario, driveline=label, t_s=r["t"], speed_mps=r["v"],
            target_speed_mps=r["vt"], accel_demand_mps2=r["ad"], yaw_rate_radps=r["r"],
            distance_m=r["s"], wheel_torque_nm=w["T"], wheel_speed_radps=w["w"],
            slip=w["slip"], force_long_n=w["fx"], normal_load_n=w["rz"], friction=w["mu"],
            p_x=r["px"], p_mu=r["pmu"], source_j=r["src"], wheel_input_j=r["win"],
            branch_loss_j=r["br"], internal_loss_j=r["int"], slip_loss_j=r["sl"],
            rolling_loss_j=r["rl"], drag_loss_j=r["dr"], kinetic_j=r["ke"],
            potential_j=r["pe"], final=final, wall_time_s=wall_time_s)
