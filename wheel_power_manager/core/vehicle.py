"""Vehicle description: axles, wheels, mass, drivelines and energy source.

Frames follow REP-103: x forward, y left, z up, positions in metres relative to the vehicle
reference point (``base_link``).  Wheels are ordered axle by axle from the front, left wheel
before right wheel; every per-wheel array in the package uses this order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

GRAVITY_MPS2 = 9.80665
AIR_DENSITY_KGPM3 = 1.225


@dataclass(frozen=True)
class Axle:
    """One axle: two wheels at ``(x_m, +track/2)`` (left) and ``(x_m, -track/2)`` (right)."""

    x_m: float
    track_m: float
    driven: bool
    steered: bool
    #: vertical stiffness of one wheel's suspension (spring + tyre in series), N/m
    suspension_stiffness_npm: float
    #: vertical damping of one wheel's suspension, N·s/m
    suspension_damping_nspm: float


@dataclass(frozen=True)
class EnergySource:
    """What turns the wheel power into fuel or battery energy (design.md eq. 1, 3, 8).

    ``kind == "fuel"``: an engine with a constant specific fuel consumption ``g_e``
    [g/kWh] behind a transmission of efficiency ``transmission_efficiency``.
    ``kind == "electric"``: a battery behind motor/inverter efficiency
    ``drive_efficiency`` (the per-wheel branch efficiency stays in the wheel data).
    """

    kind: Literal["fuel", "electric"]
    specific_fuel_consumption_gpkwh: float = 0.0
    transmission_efficiency: float = 1.0
    drive_efficiency: float = 1.0


@dataclass(frozen=True)
class VehicleParams:
    """Everything the model needs to know about one vehicle.  Per-wheel arrays have length
    ``n_wheels`` in the package's wheel order (see module docstring)."""

    name: str
    mass_kg: float
    cg_x_m: float
    cg_y_m: float
    cg_height_m: float
    yaw_inertia_kgm2: float
    #: aerodynamic drag area C_d·A, m²
    drag_area_m2: float
    #: rotating-mass factor δ_r of eq. 20 (≥ 1)
    rotating_mass_factor: float
    axles: tuple[Axle, ...]
    wheel_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    rolling_radius_m: FloatArray
    wheel_inertia_kgm2: FloatArray
    #: branch efficiency for power flowing from the driveline to the wheel (η⁺ of eq. 9)
    efficiency_positive: FloatArray
    #: branch efficiency for power flowing back from the wheel into the driveline (η⁻)
    efficiency_negative: FloatArray
    max_torque_nm: FloatArray
    #: most negative torque (braking / regeneration); 0 means the wheel can only drive
    min_torque_nm: FloatArray
    max_power_w: FloatArray
    energy: EnergySource
    air_density_kgpm3: float = AIR_DENSITY_KGPM3
    wheel_x_m: FloatArray = field(init=False)
    wheel_y_m: FloatArray = field(init=False)
    driven: BoolArray = field(init=False)
    suspension_stiffness_npm: FloatArray = field(init=False)
    suspension_damping_nspm: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        # Derived per-wheel geometry, computed once so hot paths only index arrays.
        xs, ys, dr, k, c = [], [], [], [], []
        for axle in self.axles:
            for side in (1.0, -1.0):
                xs.append(axle.x_m)
                ys.append(side * axle.track_m / 2.0)
                dr.append(axle.driven)
                k.append(axle.suspension_stiffness_npm)
                c.append(axle.suspension_damping_nspm)
        object.__setattr__(self, "wheel_x_m", np.asarray(xs, dtype=float))
        object.__setattr__(self, "wheel_y_m", np.asarray(ys, dtype=float))
        object.__setattr__(self, "driven", np.asarray(dr, dtype=bool))
        object.__setattr__(self, "suspension_stiffness_npm", np.asarray(k, dtype=float))
        object.__setattr__(self, "suspension_damping_nspm", np.asarray(c, dtype=float))
        for arr_name in (
            "rolling_radius_m",
            "wheel_inertia_kgm2",
            "efficiency_positive",
            "efficiency_negative",
            "max_torque_nm",
            "min_torque_nm",
            "max_power_w",
        ):
            arr = np.asarray(getattr(self, arr_name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, arr_name, arr)

    @property
    def n_wheels(self) -> int:
        return 2 * len(self.axles)

    @property
    def n_axles(self) -> int:
        return len(self.axles)

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_MPS2

    def wheel_index(self, name: str) -> int:
        """Index of a wheel by its name or its joint name."""
        if name in self.wheel_names:
            return self.wheel_names.index(name)
        return self.joint_names.index(name)


def default_wheel_names(n_axles: int) -> tuple[str, ...]:
    """``a1_left, a1_right, a2_left, ...`` — axle 1 is the front axle."""
    return tuple(f"a{i + 1}_{side}" for i in range(n_axles) for side in ("left", "right"))
