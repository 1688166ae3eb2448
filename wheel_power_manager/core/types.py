"""The frozen records that pass between layers (sensors → estimator → allocator → gate).

Every per-wheel array is in the vehicle's wheel order (``VehicleParams.wheel_names``).
Missing per-wheel samples are NaN in the arrays; a missing scalar is ``None``.
Times are seconds on the caller's clock (``t_s``); nothing here reads a clock.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from .vehicle import BoolArray, FloatArray

R = TypeVar("R")

_new_object = object.__new__
_set_attribute = object.__setattr__


def new_record(cls: type[R], fields: dict[str, Any]) -> R:
    """An instance of the frozen dataclass ``cls`` whose attributes are ``fields`` (every
    field, in declaration order, nothing else), made without the generated ``__init__``.

    The control cycle makes a dozen records every cycle; a frozen dataclass's ``__init__``
    sets each field through ``object.__setattr__`` (6.5 µs for AllocationResult's 18 fields
    here, against 2 µs this way).  Only for classes without ``__post_init__`` or defaults
    computed in ``__init__``: the record is then the same as the one ``cls(**fields)`` makes
    (test_pipeline_records.py checks each class the cycle builds this way).
    """
    obj = _new_object(cls)
    _set_attribute(obj, "__dict__", fields)
    return obj


@dataclass(frozen=True)
class SensorFrame:
    """What the sensors said at ``t_s``.  Any field may be absent for a given cycle."""

    t_s: float
    #: wheel angular speed ω_i, rad/s (NaN where a wheel has no fresh sample)
    wheel_speed_radps: FloatArray
    #: measured wheel torque, N·m (NaN where not measured)
    wheel_torque_nm: FloatArray
    #: IMU specific force in the body frame (REP-103 FLU: x fwd, y left, z up), m/s²
    accel_mps2: FloatArray | None = None
    #: IMU angular rate (x roll rate, y pitch rate, z yaw rate), rad/s
    gyro_radps: FloatArray | None = None
    #: independent ground speed (GNSS / odometry) along x, m/s
    ground_speed_mps: float | None = None
    #: suspension deflection per wheel, m (positive = compressed), NaN when not measured
    suspension_deflection_m: FloatArray | None = None


@dataclass(frozen=True)
class Estimate:
    """The estimator's belief at ``t_s``, with variances."""

    t_s: float
    speed_mps: float
    speed_var: float
    accel_mps2: float
    accel_var: float
    yaw_rate_radps: float
    grade_rad: float
    #: s_i = 1 − V_x / (ω_i r_i)
    slip: FloatArray
    slip_var: FloatArray
    normal_load_n: FloatArray
    normal_load_var: FloatArray
    rolling_radius_m: FloatArray
    #: |F_x,i| / (μ_i R_z,i) with the current μ estimate
    friction_utilisation: FloatArray
    #: peak friction μ_i estimate and its variance (prior when not excited)
    friction_peak: FloatArray
    friction_peak_var: FloatArray
    #: False for wheels whose sensor is excluded (failed, stale, absurd)
    wheel_valid: BoolArray
    #: human-readable reasons for anything degraded this cycle (goes to /diagnostics)
    warnings: tuple[str, ...] = ()

    @property
    def healthy(self) -> bool:
        return bool(np.all(self.wheel_valid)) and not self.warnings


@dataclass(frozen=True)
class Demand:
    """The demanded motion: either an acceleration (inverse dynamics turns it into a force)
    or the force and yaw moment directly (``force_n`` set)."""

    t_s: float
    accel_x_mps2: float = 0.0
    yaw_accel_radps2: float = 0.0
    force_n: float | None = None
    yaw_moment_nm: float | None = None


class AllocationStatus(enum.StrEnum):
    """How the allocator produced its torques."""

    OPTIMAL = "optimal"  # QP solved, demand met, every check passed
    SATURATED = "saturated"  # demand beyond capacity: mobility mode, most traction delivered
    FALLBACK = "fallback"  # solver failed or a check failed: load-proportional split
    BASELINE = "baseline"  # a baseline strategy produced it (equal torque, locked, ...)


@dataclass(frozen=True)
class AllocationProblem:
    """One cycle's allocation problem (design.md eq. 19–23)."""

    speed_mps: float
    required_force_n: float
    normal_load_n: FloatArray
    friction: FloatArray
    tire_b: FloatArray
    tire_c: FloatArray
    tire_e: FloatArray
    rolling_radius_m: FloatArray
    efficiency_positive: FloatArray
    efficiency_negative: FloatArray
    max_torque_nm: FloatArray
    #: most negative torque allowed (0 = drive only)
    min_torque_nm: FloatArray
    max_power_w: FloatArray
    #: lateral position of each wheel, m (REP-103: left +)
    y_m: FloatArray
    #: demanded yaw moment Σ y_i F_x,i, N·m; None = no yaw constraint
    yaw_moment_nm: float | None = None
    #: last command, for the per-cycle rate limit; None = no rate limit this cycle
    previous_torque_nm: FloatArray | None = None
    max_torque_step_nm: FloatArray | None = None
    #: measured wheel speeds (for the locked-driveline baseline), rad/s
    wheel_speed_radps: FloatArray | None = None

    @property
    def n_wheels(self) -> int:
        return int(self.normal_load_n.shape[0])


@dataclass(frozen=True)
class AllocationResult:
    """What the allocator decided, and how well."""

    status: AllocationStatus
    torque_nm: FloatArray
    force_n: FloatArray
    slip: FloatArray
    total_force_n: float
    yaw_moment_nm: float
    unallocated_force_n: float
    unallocated_yaw_moment_nm: float
    #: True where a wheel sits on a limit (friction, torque, power or rate)
    saturated: BoolArray
    slip_loss_w: float
    driveline_loss_w: float
    slip_efficiency: float
    driveline_efficiency: float
    solve_time_us: float
    iterations: int
    p_x: float
    p_mu: float
    message: str = ""

    @property
    def total_loss_w(self) -> float:
        return self.slip_loss_w + self.driveline_loss_w


@dataclass(frozen=True)
class TorqueCommand:
    """What goes out to the drives after the safety gate."""

    t_s: float
    torque_nm: FloatArray
    #: True when the gate is ramping to zero (stale inputs, e-stop, fault)
    safe_state: bool
    reasons: tuple[str, ...] = ()


def nan_array(n: int) -> FloatArray:
    """A per-wheel array of NaN (no sample)."""
    return np.full(n, np.nan)
