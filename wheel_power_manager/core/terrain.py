"""Terrain: named surfaces, which surface lies under which wheel, and the probabilistic
description the simulator samples from (design.md §1: μ and f are random processes)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .vehicle import FloatArray

#: ISO 8608 road classes: geometric mean of the displacement PSD Gd(n0) at
#: n0 = 0.1 cycle/m, in m³ (ISO 8608:2016, Table 1).
ISO8608_GD_N0_M3: dict[str, float] = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}


@dataclass(frozen=True)
class Surface:
    """A surface: peak friction μ, Magic Formula shape B, C, E, rolling resistance f."""

    name: str
    friction: float
    b: float
    c: float
    e: float
    rolling_resistance: float


@dataclass(frozen=True)
class RandomField:
    """A stationary random process along the path: mean, standard deviation and
    correlation length (first-order Gauss–Markov, so the autocorrelation is
    ``exp(-|Δx| / correlation_length_m)``)."""

    mean: float
    std: float
    correlation_length_m: float


@dataclass(frozen=True)
class TerrainSpec:
    """The terrain under a vehicle: one surface per wheel (split-μ, axle by axle, or all
    alike), their random variation, the grade and the road roughness."""

    surfaces: tuple[Surface, ...]
    #: relative std of μ (multiplies each wheel's surface μ) and its correlation length
    friction_variation: RandomField
    #: relative std of f and its correlation length
    rolling_resistance_variation: RandomField
    grade_rad: float
    roughness_class: str | None

    @property
    def friction(self) -> FloatArray:
        return np.array([s.friction for s in self.surfaces], dtype=float)

    @property
    def rolling_resistance(self) -> FloatArray:
        return np.array([s.rolling_resistance for s in self.surfaces], dtype=float)

    @property
    def tire_b(self) -> FloatArray:
        return np.array([s.b for s in self.surfaces], dtype=float)

    @property
    def tire_c(self) -> FloatArray:
        return np.array([s.c for s in self.surfaces], dtype=float)

    @property
    def tire_e(self) -> FloatArray:
        return np.array([s.e for s in self.surfaces], dtype=float)


def uniform_terrain(surface: Surface, n_wheels: int, grade_rad: float = 0.0) -> TerrainSpec:
    """The same surface under every wheel, no random variation."""
    return TerrainSpec(
        surfaces=(surface,) * n_wheels,
        friction_variation=RandomField(1.0, 0.0, 10.0),
        rolling_resistance_variation=RandomField(1.0, 0.0, 10.0),
        grade_rad=grade_rad,
        roughness_class=None,
    )
