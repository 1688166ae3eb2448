"""Inverse vehicle dynamics (design.md eq. 20): the demanded motion → the total
circumferential force (and yaw moment) the wheels must develop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from .vehicle import GRAVITY_MPS2, VehicleParams


@dataclass(frozen=True)
class TractionDemand:
    """Result of the inverse dynamics for one cycle, all in N (moments N·m)."""

    #: F_xΣ — what the wheels must push in total
    total_force_n: float
    inertia_force_n: float
    grade_force_n: float
    rolling_resistance_n: float
    air_drag_n: float
    yaw_moment_nm: float

    @property
    def resistance_n(self) -> float:
        """F_ψ of eq. 24: the road resistance the wheels must overcome to move at all
        (rolling + grade + air), without the inertia term."""
        return self.rolling_resistance_n + self.grade_force_n + self.air_drag_n


def air_drag_n(vehicle: VehicleParams, speed_mps: float) -> float:
    """D_a = ½ ρ C_d A V |V| (signed so it always opposes motion)."""
    return 0.5 * vehicle.air_density_kgpm3 * vehicle.drag_area_m2 * speed_mps * abs(speed_mps)


def required_traction(vehicle: VehicleParams, speed_mps: float, accel_x_mps2: float,
                      normal_load_n: ArrayLike, rolling_resistance: ArrayLike,
                      grade_rad: float = 0.0, yaw_accel_radps2: float = 0.0) -> TractionDemand:
    """Eq. 20: ``F_xΣ = m a_x δ_r + W sin θ + Σ f_i R_z,i + D_a``.

    Rolling resistance opposes the direction of travel; at standstill it is only what is
    needed to start moving in the demanded direction (sign of a_x).  The yaw moment is the
    rigid-body demand ``I_z ψ̈``; tyre side forces are not modelled here.
    """
    for name, val in (("speed_mps", speed_mps), ("accel_x_mps2", accel_x_mps2),
                      ("grade_rad", grade_rad), ("yaw_accel_radps2", yaw_accel_radps2)):
        if not np.isfinite(val):
            raise InputError(f"required_traction: {name} is not finite ({val})")
    rz = np.asarray(normal_load_n, dtype=float)
    f = np.asarray(rolling_resistance, dtype=float)
    if rz.shape != (vehicle.n_wheels,) or f.shape not in ((), (vehicle.n_wheels,)):
        raise InputError(f"required_traction: expected {vehicle.n_wheels} wheels, got "
                         f"normal_load {rz.shape}, rolling_resistance {f.shape}")
    if not (np.all(np.isfinite(rz)) and np.all(np.isfinite(f))):
        raise InputError("required_traction: normal load or rolling resistance not finite")
    direction = np.sign(speed_mps) if abs(speed_mps) > 1e-3 else np.sign(accel_x_mps2)
    inertia = vehicle.mass_kg * accel_x_mps2 * vehicle.rotating_mass_factor
    grade = vehicle.mass_kg * GRAVITY_MPS2 * float(np.sin(grade_rad))
    rolling = float(direction * np.sum(f * rz))
    drag = air_drag_n(vehicle, speed_mps)
    total = inertia + grade + rolling + drag
    return TractionDemand(
        total_force_n=float(total),
        inertia_force_n=float(inertia),
        grade_force_n=grade,
        rolling_resistance_n=rolling,
        air_drag_n=float(drag),
        yaw_moment_nm=float(vehicle.yaw_inertia_kgm2 * yaw_accel_radps2),
    )
