"""The plant's option and result records (kept apart from the integrator in ``plant``,
which re-exports them)."""

from __future__ import annotations

from dataclasses import dataclass

from ..core.vehicle import FloatArray


@dataclass(frozen=True)
class PlantOptions:
    """Deviations and model options of one plant.

    ``radius_scale``: per-wheel factor on the nominal rolling radius (1.02 = 2 % larger tyre).
    ``preload_scale``: per-wheel factor on the static spring preload (uneven springs or
    ride-height: shifts load among wheels of a statically indeterminate vehicle).
    ``radius_load_sensitivity_mpn``: rolling radius loss per N of load above the mean
    static wheel load (m/N; a radial truck tyre's rolling radius moves by about a third of
    its deflection, e.g. 3e-7 m/N), so unequal axle loads give unequal radii.
    """

    radius_scale: FloatArray | None = None
    preload_scale: FloatArray | None = None
    radius_load_sensitivity_mpn: float = 0.0
    initial_speed_mps: float = 0.0
    #: roll inertia as a fraction of m (track/2)²; pitch inertia is taken equal to yaw
    roll_inertia_factor: float = 0.35


@dataclass(frozen=True)
class WheelForces:
    """Per-wheel results of the last step (wheel order), all in SI units."""

    slip: FloatArray
    force_long_n: FloatArray
    force_lat_n: FloatArray
    normal_load_n: FloatArray
    rolling_resistance_n: FloatArray
    radius_m: FloatArray
    friction: FloatArray


class EnergyBooks:
    """Where the wheel input energy went since the start, J (the input itself is
    ``Plant.wheel_input_j()``)."""

    __slots__ = ("drag_j", "lat_slip_j", "rolling_j", "slip_j")

    def __init__(self) -> None:
        self.slip_j = 0.0
        self.lat_slip_j = 0.0
        self.rolling_j = 0.0
        self.drag_j = 0.0
