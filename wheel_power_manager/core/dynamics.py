"""Inverse vehicle dynamics (design.md eq. 20): the demanded motion → the total
circumferential force (and yaw moment) the wheels must develop."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.typing import ArrayLike

from ..errors import InputError
from .jit import kernel
from .types import new_record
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
    rz = np.asarray(normal_load_n, dtype=float)
    f = np.asarray(rolling_resistance, dtype=float)
    if rz.shape != (vehicle.n_wheels,) or f.shape not in ((), (vehicle.n_wheels,)):
        raise InputError(f"required_traction: expected {vehicle.n_wheels} wheels, got "
                         f"normal_load {rz.shape}, rolling_resistance {f.shape}")
    if not (np.all(np.isfinite(rz)) and np.all(np.isfinite(f))):
        raise InputError("required_traction: normal load or rolling resistance not finite")
    return traction_from_rolling_sum(vehicle, speed_mps, accel_x_mps2, float(np.sum(f * rz)),
                                     grade_rad=grade_rad, yaw_accel_radps2=yaw_accel_radps2)


def traction_from_rolling_sum(vehicle: VehicleParams, speed_mps: float, accel_x_mps2: float,
                              rolling_sum_n: float, grade_rad: float = 0.0,
                              yaw_accel_radps2: float = 0.0) -> TractionDemand:
    """Eq. 20 as :func:`required_traction`, given ``rolling_sum_n`` = Σ f_i R_z,i (N, the
    magnitude of the rolling resistance) already summed — the control cycle sums it in
    compiled code with :func:`rolling_resistance_sum_n`."""
    speed = float(speed_mps)
    accel = float(accel_x_mps2)
    # One test for all five: a sum is finite only if every term is (inf − inf is NaN).
    if not math.isfinite(speed + accel + grade_rad + yaw_accel_radps2 + rolling_sum_n):
        for name, val in (("speed_mps", speed), ("accel_x_mps2", accel),
                          ("grade_rad", grade_rad), ("yaw_accel_radps2", yaw_accel_radps2),
                          ("rolling resistance sum", rolling_sum_n)):
            if not math.isfinite(val):
                raise InputError(f"required_traction: {name} is not finite ({val})")
        raise InputError("required_traction: the inputs are too large to add up")
    ref = speed if abs(speed) > 1e-3 else accel
    direction = 1.0 if ref > 0.0 else -1.0 if ref < 0.0 else 0.0
    inertia = vehicle.mass_kg * accel * vehicle.rotating_mass_factor
    grade = vehicle.mass_kg * GRAVITY_MPS2 * math.sin(grade_rad)
    rolling = direction * rolling_sum_n
    drag = air_drag_n(vehicle, speed)
    # new_record: a control cycle makes one of these every cycle.
    return new_record(TractionDemand, {
        "total_force_n": inertia + grade + rolling + drag, "inertia_force_n": inertia,
        "grade_force_n": grade, "rolling_resistance_n": rolling, "air_drag_n": drag,
        "yaw_moment_nm": float(vehicle.yaw_inertia_kgm2 * yaw_accel_radps2)})


def cycle_traction(vehicle: VehicleParams, rolling_resistance: npt.NDArray[np.float64],
                   normal_load_n: npt.NDArray[np.float64], speed_mps: float,
                   accel_x_mps2: float, grade_rad: float, yaw_accel_radps2: float
                   ) -> TractionDemand:
    """:func:`rolling_resistance_sum_n` then :func:`traction_from_rolling_sum` (the control
    cycle's inverse dynamics) in one compiled call, :func:`traction_kernel`; where that
    declines (an input not finite, or not a float), the two functions run and raise what
    they raise."""
    v = vehicle
    try:
        ok, terms = traction_kernel(
            rolling_resistance, normal_load_n, speed_mps, accel_x_mps2, grade_rad,
            yaw_accel_radps2, v.mass_kg, v.rotating_mass_factor, v.air_density_kgpm3,
            v.drag_area_m2, v.yaw_inertia_kgm2)
    except TypeError:
        ok = False
    if not ok:
        return traction_from_rolling_sum(
            v, speed_mps, accel_x_mps2, rolling_resistance_sum_n(rolling_resistance,
                                                                 normal_load_n),
            grade_rad=grade_rad, yaw_accel_radps2=yaw_accel_radps2)
    total, inertia, grade, rolling, drag, yaw = terms
    return new_record(TractionDemand, {
        "total_force_n": total, "inertia_force_n": inertia, "grade_force_n": grade,
        "rolling_resistance_n": rolling, "air_drag_n": drag, "yaw_moment_nm": yaw})


_IN = "Array(float64, 1, 'A', readonly=True)"


@kernel(f"float64({_IN}, {_IN})")
def rolling_resistance_sum_n(rolling_resistance: npt.NDArray[np.float64],
                             normal_load_n: npt.NDArray[np.float64]) -> float:
    """Σ f_i R_z,i (N) over the wheels whose load estimate is finite: a wheel without one
    carries nothing in the inverse dynamics.  One f and one load per wheel; a non-finite f
    makes the sum non-finite, which :func:`traction_from_rolling_sum` rejects."""
    n = normal_load_n.shape[0]
    if rolling_resistance.shape[0] != n:
        raise InputError("rolling_resistance_sum_n: one rolling resistance per wheel needed")
    total = 0.0
    for i in range(n):
        rz = normal_load_n[i]
        if np.isfinite(rz):
            total += rolling_resistance[i] * rz
    return total


@kernel(f"Tuple((boolean, UniTuple(float64, 6)))({_IN}, {_IN}, float64, float64, float64, "
        "float64, float64, float64, float64, float64, float64)")
def traction_kernel(rolling_resistance: npt.NDArray[np.float64],
                    normal_load_n: npt.NDArray[np.float64], speed_mps: float,
                    accel_x_mps2: float, grade_rad: float, yaw_accel_radps2: float,
                    mass_kg: float, rotating_mass_factor: float, air_density_kgpm3: float,
                    drag_area_m2: float, yaw_inertia_kgm2: float
                    ) -> tuple[bool, tuple[float, float, float, float, float, float]]:
    """:func:`rolling_resistance_sum_n` then :func:`traction_from_rolling_sum` in one call,
    the same operations in the same order: (True, TractionDemand's fields in order), or
    (False, zeros) where that function raises (an input or the sum not finite): the caller
    then runs it for its error."""
    rolling_sum_n = rolling_resistance_sum_n(rolling_resistance, normal_load_n)
    speed = speed_mps
    accel = accel_x_mps2
    if not np.isfinite(speed + accel + grade_rad + yaw_accel_radps2 + rolling_sum_n):
        return False, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    ref = speed if abs(speed) > 1e-3 else accel
    direction = 1.0 if ref > 0.0 else -1.0 if ref < 0.0 else 0.0
    inertia = mass_kg * accel * rotating_mass_factor
    grade = mass_kg * GRAVITY_MPS2 * math.sin(grade_rad)
    rolling = direction * rolling_sum_n
    drag = 0.5 * air_density_kgpm3 * drag_area_m2 * speed * abs(speed)
    return True, (inertia + grade + rolling + drag, inertia, grade, rolling, drag,
                  yaw_inertia_kgm2 * yaw_accel_radps2)
