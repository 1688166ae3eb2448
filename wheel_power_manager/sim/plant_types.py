"""The plant's option and result records (kept apart from the integrator in ``plant``,
which re-exports them), and the arrays a driveline hands to the plant's kernel."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.vehicle import FloatArray
from . import plant_kernel as pk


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


@dataclass(frozen=True)
class EnergyBooks:
    """Where the wheel input energy went since the start, J (the input itself is
    ``Plant.wheel_input_j()``)."""

    slip_j: float = 0.0
    lat_slip_j: float = 0.0
    rolling_j: float = 0.0
    drag_j: float = 0.0


class DrivelineArrays:
    """A driveline's state and parameters in the layout of ``plant_kernel`` (the rows and
    indices defined there): per-wheel rows ``dw``, scalars ``ds``, integer settings ``dk``,
    driven axles' (left, right) wheel indices ``axles`` and per-axle rows ``aw``."""

    __slots__ = ("aw", "axles", "dk", "ds", "dw")

    def __init__(self, kind: int, n_wheels: int, axles: list[int]) -> None:
        self.dw = np.zeros((pk.N_DL_WHEEL, n_wheels))
        self.ds = np.zeros(pk.N_DL_SCALARS)
        self.dk = np.zeros(4, dtype=np.int64)
        self.dk[pk.D_KIND] = kind
        ax = np.asarray(axles, dtype=np.int64)
        self.axles = np.ascontiguousarray(np.vstack([2 * ax, 2 * ax + 1]))
        self.aw = np.zeros((pk.N_AXLE_ROWS, ax.shape[0]))

    def row(self, index: int) -> FloatArray:
        """A copy of the per-wheel row ``index`` of ``dw``."""
        out: FloatArray = self.dw[index].copy()
        return out

    @classmethod
    def hold(cls, n_wheels: int) -> DrivelineArrays:
        """No driveline: the plant keeps the torques it was given."""
        return cls(pk.DL_HOLD, n_wheels, [])
