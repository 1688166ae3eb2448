"""A steppable simulation: plant + driveline + sensors, advanced one control period at a
time by the caller (the closed-loop runner, or a ROS node in real time).

``advance(torque_nm, dt_s)`` holds a mechatronic torque command for ``dt_s`` (integrated at
the plant rate) and returns what the sensors report at the end; ``advance_engine`` does
the same for a mechanical driveline with an engine torque.  ``truth()`` and ``energy()``
give the true state and the energy books.  Nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.terrain import TerrainSpec
from ..core.types import SensorFrame
from ..core.vehicle import FloatArray, VehicleParams
from ..errors import InputError
from .driveline import MechanicalConfig, MechanicalDriveline, MechatronicDriveline
from .plant import Plant, PlantOptions
from .scenario import Scenario
from .sensors import SensorModel, SensorSettings, TruthState
from .terrain import GradePoint, PathTerrain, TerrainSegment


@dataclass(frozen=True)
class EnergyLedger:
    """Energy since the start of the run, J.  ``source_j`` is what the driveline took from
    the engine (or battery bus) side; ``residual_j`` what the books fail to explain."""

    source_j: float
    wheel_input_j: float
    driveline_branch_loss_j: float
    driveline_internal_j: float
    slip_loss_j: float
    lateral_slip_loss_j: float
    rolling_loss_j: float
    drag_loss_j: float
    kinetic_j: float
    potential_j: float
    wheel_positive_j: FloatArray
    wheel_negative_j: FloatArray
    distance_m: float

    @property
    def losses_j(self) -> float:
        return (self.driveline_branch_loss_j + self.driveline_internal_j + self.slip_loss_j
                + self.lateral_slip_loss_j + self.rolling_loss_j + self.drag_loss_j)

    @property
    def residual_j(self) -> float:
        """source − (ΔKE + ΔPE + every loss); zero up to rounding and the integrator."""
        return self.source_j - self.kinetic_j - self.potential_j - self.losses_j

    @property
    def useful_j(self) -> float:
        """Wheel input minus slip and rolling losses: the traction work that went into
        acceleration, grade and air drag (the paper's P_out integrated)."""
        return self.wheel_input_j - self.slip_loss_j - self.lateral_slip_loss_j \
            - self.rolling_loss_j


class Simulation:
    """Plant, driveline and sensors for one vehicle on one terrain.

    ``driveline``: ``"mechatronic"`` (individual wheel torques) or a
    :class:`MechanicalConfig`.  ``plant_dt_s`` is the fixed plant step (≤ 1 ms).
    """

    def __init__(self, vehicle: VehicleParams, terrain: PathTerrain, *,
                 driveline: str | MechanicalConfig = "mechatronic",
                 plant_options: PlantOptions | None = None,
                 sensors: SensorSettings | None = None, seed: int = 0,
                 plant_dt_s: float = 1e-3, actuator_tau_s: float = 0.02) -> None:
        if not 0.0 < plant_dt_s <= 1e-3 + 1e-12:
            raise InputError(f"plant_dt_s must be in (0, 1 ms], got {plant_dt_s}")
        self.vehicle = vehicle
        self.plant = Plant(vehicle, terrain, plant_options)
        self.plant_dt_s = plant_dt_s
        self._ke0 = self.plant.kinetic_j()  # an initial speed is not energy the run put in
        self.mechatronic: MechatronicDriveline | None = None
        self.mechanical: MechanicalDriveline | None = None
        if isinstance(driveline, MechanicalConfig):
            self.mechanical = MechanicalDriveline(vehicle, driveline)
            self._dl: MechatronicDriveline | MechanicalDriveline = self.mechanical
        elif driveline == "mechatronic":
            self.mechatronic = MechatronicDriveline(vehicle, actuator_tau_s)
            self._dl = self.mechatronic
        else:
            raise InputError(f"driveline must be 'mechatronic' or a MechanicalConfig, got "
                             f"{driveline!r}")
        self.sensors = SensorModel(vehicle.n_wheels, sensors, seed=seed + 7919)
        self._steer_axle = self._steer_geometry()
        self._steer_angle = 0.0
        # branch losses per J of positive / negative (≤ 0) wheel energy (eq. 9, 14): a branch
        # passes η⁺ of the power to its wheel and returns η⁻ of what its wheel drives back
        self._loss_pos = np.asarray(1.0 / vehicle.efficiency_positive - 1.0, dtype=float)
        self._loss_neg = np.asarray(-(1.0 - vehicle.efficiency_negative), dtype=float)
        self._truth: TruthState | None = None
        self._truth_key: tuple[int, float] = (-1, 0.0)

    @classmethod
    def from_scenario(cls, scenario: Scenario,
                      driveline: str | MechanicalConfig = "mechatronic") -> Simulation:
        """The plant of a scenario (same seed → same terrain and sensor noise)."""
        return cls(
            scenario.vehicle, make_path_terrain(scenario.segments, scenario.vehicle.n_wheels,
                                                scenario.seed, scenario.grade_profile,
                                                scenario.duration_s),
            driveline=driveline,
            plant_options=PlantOptions(radius_scale=scenario.radius_scale,
                                       preload_scale=scenario.preload_scale,
                                       radius_load_sensitivity_mpn=(
                                           scenario.radius_load_sensitivity_mpn),
                                       initial_speed_mps=scenario.initial_speed_mps),
            sensors=scenario.sensors, seed=scenario.seed,
            plant_dt_s=1.0 / scenario.plant_rate_hz, actuator_tau_s=scenario.actuator_tau_s)

    @classmethod
    def from_spec(cls, vehicle: VehicleParams, terrain: TerrainSpec, *, seed: int = 0,
                  **kwargs: object) -> Simulation:
        """A mechatronic simulation on one terrain spec (the ROS demo's entry point)."""
        path = make_path_terrain((TerrainSegment(0.0, terrain),), vehicle.n_wheels, seed)
        return cls(vehicle, path, seed=seed, **kwargs)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ stepping
    def _steer_geometry(self) -> FloatArray:
        """Per-wheel steer angle per rad of axle-1 angle: steered axles turn about the
        middle of the unsteered ones (multi-axle kinematic steering)."""
        v = self.vehicle
        fixed = [a.x_m for a in v.axles if not a.steered]
        x_ref = float(np.mean(fixed)) if fixed else v.cg_x_m
        x1 = v.axles[0].x_m
        lever = x1 - x_ref if abs(x1 - x_ref) > 1e-6 else 1.0
        gain = [((a.x_m - x_ref) / lever) if a.steered else 0.0 for a in v.axles]
        return np.repeat(np.asarray(gain, dtype=float), 2)

    def set_steer(self, axle1_angle_rad: float) -> None:
        """Road-wheel angle of axle 1 (left +); the other steered axles follow."""
        angle = float(axle1_angle_rad)
        if not math.isfinite(angle):
            raise InputError("steer angle must be finite")
        if angle != self._steer_angle:  # the driver mostly holds the wheel still
            self._steer_angle = angle
            self.plant.set_steer(self._steer_axle * angle)

    def _run(self, dt_s: float) -> SensorFrame:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise InputError(f"dt_s must be finite and > 0, got {dt_s}")
        n_steps = max(1, round(dt_s / self.plant_dt_s))
        dt = dt_s / n_steps
        self._dl.prepare(dt)
        self.plant.advance(n_steps, dt, self._dl.arrays)
        return self.sensors.measure(self.truth())

    def advance(self, torque_nm: FloatArray, dt_s: float) -> SensorFrame:
        """Hold the wheel torque command ``torque_nm`` (N·m, wheel order) for ``dt_s``."""
        if self.mechatronic is None:
            raise InputError("advance() needs the mechatronic driveline; use advance_engine()")
        self.mechatronic.set_command(torque_nm)
        return self._run(dt_s)

    def advance_engine(self, torque_nm: float, dt_s: float) -> SensorFrame:
        """Hold the engine torque (referred to wheel level, N·m) for ``dt_s``."""
        if self.mechanical is None:
            raise InputError("advance_engine() needs a mechanical driveline")
        self.mechanical.set_input_torque(torque_nm, self.plant.vx)
        return self._run(dt_s)

    # ------------------------------------------------------------------ truth
    @property
    def t_s(self) -> float:
        return self.plant.t_s

    def truth(self) -> TruthState:
        """The true state now (one record per plant state: repeated calls between steps
        return the same object)."""
        p = self.plant
        key = (p.steps, p.t_s)
        if self._truth is not None and self._truth_key == key:
            return self._truth
        self._truth_key = key
        self._truth = self._make_truth()
        return self._truth

    def _make_truth(self) -> TruthState:
        p = self.plant
        f = p.forces
        _z, pitch, roll, _zd, pitch_rate, roll_rate = p.suspension_state()
        return TruthState(
            t_s=p.t_s, speed_mps=p.vx, lateral_speed_mps=p.vy, yaw_rate_radps=p.r,
            accel_x_mps2=p.ax, accel_y_mps2=p.ay,
            pitch_rad=-pitch, roll_rad=roll,
            pitch_rate_radps=-pitch_rate, roll_rate_radps=roll_rate,
            grade_rad=p.terrain.grade_rad(p.s_m), distance_m=p.s_m,
            wheel_speed_radps=p.omega, wheel_torque_nm=p.wheel_torque_nm,
            slip=f.slip, force_long_n=f.force_long_n, normal_load_n=f.normal_load_n,
            friction=f.friction, rolling_radius_m=f.radius_m.copy(),
            suspension_deflection_m=(f.normal_load_n - p.static_load_n) / p.k,
        )

    def energy(self) -> EnergyLedger:
        """The energy books now (see :class:`EnergyLedger`)."""
        p = self.plant
        b = p.books
        wheel, branch, kinetic = p.energy_sums(self._loss_pos, self._loss_neg)
        internal = self.mechanical.books.internal_j if self.mechanical is not None else 0.0
        return EnergyLedger(
            source_j=wheel + branch + internal, wheel_input_j=wheel,
            driveline_branch_loss_j=branch, driveline_internal_j=internal,
            slip_loss_j=b.slip_j, lateral_slip_loss_j=b.lat_slip_j, rolling_loss_j=b.rolling_j,
            drag_loss_j=b.drag_j, kinetic_j=kinetic - self._ke0, potential_j=p.potential_j(),
            wheel_positive_j=p.wheel_pos_j, wheel_negative_j=p.wheel_neg_j, distance_m=p.s_m)


def make_path_terrain(segments: tuple[TerrainSegment, ...], n_wheels: int, seed: int,
                      grade: tuple[GradePoint, ...] = (), duration_s: float = 0.0
                      ) -> PathTerrain:
    """A PathTerrain long enough for ``duration_s`` at up to 30 m/s (2 km at least; it
    repeats beyond its length)."""
    length = max(2000.0, 30.0 * duration_s + 100.0)
    return PathTerrain(segments, n_wheels, seed, grade=grade, length_m=min(length, 20000.0))
