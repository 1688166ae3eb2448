"""A small truth-generating plant for the estimator tests (not the project's simulator).

Longitudinal vehicle on Magic Formula tyres (core/tire.py), wheel inertia, quasi-static normal
loads from core/loads.py, known torques per wheel, aero drag and grade.  Integrated at 1 kHz
(wheel spin is stiff: the slip time constant is a few ms, so the wheel step is
semi-implicit in ω); sensors sampled at ``est_rate_hz`` with seeded Gaussian noise:

- wheel speeds ω_i + N(0, σ_ω); the measured torque T_i + N(0, σ_T)
- IMU specific force ``a + g sin(θ + pitch) + bias`` (pitch from the suspension deflections)
- ground speed every ``ground_period_s`` (None = never)

The truth slip uses the true rolling radius: ``s = 1 − V/(ω r_true)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from wheel_power_manager.core import tire
from wheel_power_manager.core.loads import normal_loads_n
from wheel_power_manager.core.terrain import TerrainSpec
from wheel_power_manager.core.types import SensorFrame
from wheel_power_manager.core.vehicle import GRAVITY_MPS2, FloatArray, VehicleParams

TorqueProfile = Callable[[float, float, FloatArray], FloatArray]
"""(t_s, speed_mps, normal_load_n) -> torque per wheel, N·m."""


@dataclass(frozen=True)
class Truth:
    t_s: float
    speed_mps: float
    accel_mps2: float
    slip: FloatArray
    normal_load_n: FloatArray
    force_n: FloatArray
    friction: FloatArray
    utilisation: FloatArray


@dataclass
class PlantConfig:
    vehicle: VehicleParams
    #: the true surfaces (μ, B, C, E, f) under each wheel
    terrain: TerrainSpec
    torque: TorqueProfile
    initial_speed_mps: float = 8.0
    #: true radius / nominal radius per wheel (None = all 1)
    radius_factor: FloatArray | None = None
    est_rate_hz: float = 100.0
    sim_rate_hz: float = 1000.0
    ground_period_s: float | None = 0.1
    wheel_noise_radps: float = 0.02
    accel_noise_mps2: float = 0.05
    ground_noise_mps: float = 0.05
    torque_noise_nm: float = 5.0
    imu_bias_mps2: float = 0.0
    seed: int = 0
    #: measured torque in the frame (True) or only as the applied torque (False)
    torque_in_frame: bool = True
    deflection_noise_m: float | None = None
    extra: dict[str, float] = field(default_factory=dict)


def _pitch_rad(vehicle: VehicleParams, loads_n: FloatArray, static_n: FloatArray) -> float:
    """Nose-up pitch from the deflection change: least-squares slope of δ over x."""
    d = (loads_n - static_n) / vehicle.suspension_stiffness_npm
    x = vehicle.wheel_x_m - vehicle.wheel_x_m.mean()
    return float(-(x @ d) / (x @ x))


def run_plant(cfg: PlantConfig, duration_s: float
              ) -> list[tuple[SensorFrame, FloatArray, Truth]]:
    """Simulate ``duration_s``; returns (frame, applied torque, truth) at every sample."""
    v = cfg.vehicle
    ter = cfg.terrain
    rng = np.random.default_rng(cfg.seed)
    n = v.n_wheels
    kr = np.ones(n) if cfg.radius_factor is None else np.asarray(cfg.radius_factor, float)
    r = v.rolling_radius_m * kr
    inertia = v.wheel_inertia_kgm2
    mu, b, c, e = ter.friction, ter.tire_b, ter.tire_c, ter.tire_e
    f_rr = ter.rolling_resistance
    grade = ter.grade_rad
    m = v.mass_kg
    h = 1.0 / cfg.sim_rate_hz
    sub = round(cfg.sim_rate_hz / cfg.est_rate_hz)
    static = normal_loads_n(v)
    speed = cfg.initial_speed_mps
    accel = 0.0
    loads = normal_loads_n(v, 0.0, 0.0, grade)
    # Start in equilibrium with the initial torque: the wheel speeds at the slip that force needs.
    tq0 = cfg.torque(0.0, speed, loads)
    s0 = tire.slip_from_force(tq0 / r - f_rr * loads, loads, mu, b, c, e)
    omega = speed / (r * (1.0 - s0))
    out: list[tuple[SensorFrame, FloatArray, Truth]] = []
    steps = round(duration_s * cfg.est_rate_hz)
    next_ground = 0.0
    for k in range(1, steps + 1):
        torque = np.asarray(cfg.torque(k / cfg.est_rate_hz, speed, loads), dtype=float)
        loads = normal_loads_n(v, accel, 0.0, grade)
        for _ in range(sub):
            vt = omega * r
            den = np.maximum(np.abs(vt), 0.1)
            slip = (vt - speed) / den
            fx = tire.force_n(slip, loads, mu, b, c, e)
            dfds = tire.dforce_dslip(slip, loads, mu, b, c, e)
            ds_domega = r * speed / (den * den)
            rhs = torque - r * (fx + f_rr * loads * np.sign(vt))
            omega = omega + h * rhs / (inertia + h * r * dfds * ds_domega)
            drag = 0.5 * v.air_density_kgpm3 * v.drag_area_m2 * speed * abs(speed)
            accel = (float(np.sum(fx)) - drag - m * GRAVITY_MPS2 * np.sin(grade)) / m
            speed += h * accel
        t = k / cfg.est_rate_hz
        vt = omega * r
        slip = 1.0 - speed / vt
        fx = tire.force_n(slip, loads, mu, b, c, e)
        truth = Truth(t, speed, accel, slip, loads.copy(), fx, mu.copy(),
                      np.abs(fx) / (mu * loads))
        pitch = _pitch_rad(v, loads, static)
        imu_x = (accel + GRAVITY_MPS2 * np.sin(grade + pitch) + cfg.imu_bias_mps2
                 + rng.normal(0.0, cfg.accel_noise_mps2))
        ground = None
        if cfg.ground_period_s is not None and t >= next_ground - 1e-9:
            ground = speed + float(rng.normal(0.0, cfg.ground_noise_mps))
            next_ground = t + cfg.ground_period_s
        meas_tq = torque + rng.normal(0.0, cfg.torque_noise_nm, n)
        defl = None
        if cfg.deflection_noise_m is not None:
            defl = loads / v.suspension_stiffness_npm + rng.normal(0.0, cfg.deflection_noise_m, n)
        frame = SensorFrame(
            t_s=t,
            wheel_speed_radps=omega + rng.normal(0.0, cfg.wheel_noise_radps, n),
            wheel_torque_nm=meas_tq if cfg.torque_in_frame else np.full(n, np.nan),
            accel_mps2=np.array([imu_x, 0.0, GRAVITY_MPS2]),
            gyro_radps=np.zeros(3),
            ground_speed_mps=ground,
            suspension_deflection_m=defl,
        )
        out.append((frame, meas_tq if not cfg.torque_in_frame else torque, truth))
    return out


def drive_cycle_torque(vehicle: VehicleParams, accel_peak_mps2: float = 2.0,
                       period_s: float = 8.0) -> TorqueProfile:
    """Equal torque on the driven wheels: a smooth accelerate / cruise / brake cycle."""
    driven = vehicle.driven.astype(float)
    nd = float(driven.sum())
    r = vehicle.rolling_radius_m

    def profile(t_s: float, speed_mps: float, loads: FloatArray) -> FloatArray:
        a = accel_peak_mps2 * np.sin(2.0 * np.pi * t_s / period_s)
        drag = 0.5 * vehicle.air_density_kgpm3 * vehicle.drag_area_m2 * speed_mps ** 2
        total = vehicle.mass_kg * a + drag + 0.012 * float(np.sum(loads))
        return np.asarray(driven * total / nd * r, dtype=float)

    return profile


def constant_accel_torque(vehicle: VehicleParams, accel_mps2: float,
                          ramp_s: float = 1.0) -> TorqueProfile:
    """Equal torque for a steady acceleration after a ramp (excites the tyres)."""
    driven = vehicle.driven.astype(float)
    nd = float(driven.sum())
    r = vehicle.rolling_radius_m

    def profile(t_s: float, speed_mps: float, loads: FloatArray) -> FloatArray:
        a = accel_mps2 * min(t_s / ramp_s, 1.0)
        drag = 0.5 * vehicle.air_density_kgpm3 * vehicle.drag_area_m2 * speed_mps ** 2
        total = vehicle.mass_kg * a + drag + 0.012 * float(np.sum(loads))
        return np.asarray(driven * total / nd * r, dtype=float)

    return profile
