"""Probabilistic terrain along the path (design.md §1: μ and f are random processes).

A :class:`PathTerrain` is sampled by path distance.  Everything random is drawn once, at
construction, from one seeded generator, onto a regular grid of spacing ``grid_m`` along the
path for each of the two wheel tracks (left, right):

- μ and f multipliers: first-order Gauss–Markov processes with the relative std and
  correlation length of ``TerrainSpec.friction_variation`` / ``rolling_resistance_variation``
  (``x[k+1] = φ x[k] + sqrt(1 − φ²) σ w``, ``φ = exp(−Δ/ℓ)``), so the autocorrelation is
  ``exp(−|Δs|/ℓ)`` as RandomField documents.
- road micro-profile: ISO 8608, ``G_d(n) = G_d(n0) (n/n0)^−2`` over 0.011–2.83 cycle/m,
  generated as a sum of sinusoids with random phases (amplitude ``sqrt(2 G_d(n_k) Δn)``),
  independently for the two tracks.

Both are sums of cosines at the grid's discrete frequencies, evaluated by inverse FFT, so
the fields are periodic over the grid's ``length_m``: beyond it the terrain repeats
seamlessly and an unbounded real-time run never runs out of road.  Surfaces may change
along the path (``segments``); each segment is a full per-wheel surface assignment, and a
wheel uses the segment under its own contact point, so axle 4 reaches gravel later than
axle 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..core.terrain import ISO8608_GD_N0_M3, TerrainSpec
from ..core.vehicle import FloatArray
from ..errors import InputError

_ISO_N_MIN = 0.011  # cycle/m, ISO 8608 spatial frequency range
_ISO_N_MAX = 2.83
_ISO_N0 = 0.1
#: μ and f multipliers are clipped here so a 3-σ excursion never makes them non-physical
_MIN_MULTIPLIER = 0.2


@dataclass(frozen=True)
class TerrainSegment:
    """From path distance ``start_m`` on, the per-wheel surfaces of ``spec`` apply."""

    start_m: float
    spec: TerrainSpec


@dataclass(frozen=True)
class GradePoint:
    """Grade (tan θ as a fraction, +uphill) at path distance ``distance_m``; linear between."""

    distance_m: float
    grade: float


@dataclass(frozen=True)
class TerrainSample:
    """What the wheels stand on at one instant, per wheel (wheel order of the vehicle)."""

    friction: FloatArray
    rolling_resistance: FloatArray
    tire_b: FloatArray
    tire_c: FloatArray
    tire_e: FloatArray
    #: road height under the wheel, m, and its slope along the path dz/ds
    road_z_m: FloatArray
    road_slope: FloatArray


@dataclass(frozen=True)
class TerrainTables:
    """A :class:`PathTerrain` as plain arrays: ``flat`` (grid point · 2 + track, [μ mult,
    f mult, road z m, dz/ds]) with one extra grid point, ``track`` per wheel (0 left,
    1 right), segment ``starts`` (m), ``surf`` (segment, wheel, [μ, f, B, C, E]) and the
    grade profile (distance m, tan θ)."""

    flat: FloatArray
    track: npt.NDArray[np.int64]
    starts: FloatArray
    surf: FloatArray
    grade_d: FloatArray
    grade_v: FloatArray


def _periodic_field(n_points: int, spacing_m: float, psd: FloatArray,
                    rng: np.random.Generator) -> FloatArray:
    """A real periodic random field on ``n_points`` grid points whose one-sided PSD at the
    spatial frequencies ``k / (n_points spacing)`` (k = 0 … n/2) is ``psd`` [unit²·m]:
    a sum of cosines with random phases and amplitudes ``sqrt(2 G(n_k) Δn)``, evaluated by
    an inverse real FFT (the same sum, O(N log N))."""
    dn = 1.0 / (n_points * spacing_m)
    amp = np.sqrt(2.0 * psd * dn)
    phase = rng.uniform(0.0, 2.0 * np.pi, psd.shape[0])
    spec = amp * np.exp(1j * phase) * (n_points / 2.0)
    spec[0] = 0.0
    return np.asarray(np.fft.irfft(spec, n=n_points), dtype=float)


def iso8608_profile(n_points: int, spacing_m: float, roughness_class: str,
                    rng: np.random.Generator) -> FloatArray:
    """Road height (m) on a periodic grid for one track of an ISO 8608 class:
    ``G_d(n) = G_d(n0) (n / n0)^−2`` between 0.011 and 2.83 cycle/m, zero outside."""
    gd0 = ISO8608_GD_N0_M3[roughness_class]
    n = np.fft.rfftfreq(n_points, spacing_m)
    band = (n >= _ISO_N_MIN) & (n <= _ISO_N_MAX)
    psd = np.asarray(np.where(band, gd0 * (np.maximum(n, _ISO_N_MIN) / _ISO_N0) ** -2, 0.0),
                     dtype=float)
    return _periodic_field(n_points, spacing_m, psd, rng)


def gauss_markov(n_points: int, spacing_m: float, std: float, correlation_length_m: float,
                 rng: np.random.Generator) -> FloatArray:
    """Zero-mean stationary field with autocorrelation ``std² exp(−|Δs|/ℓ)`` (first-order
    Gauss–Markov), periodic over the grid: its one-sided PSD is the Lorentzian
    ``4 ℓ std² / (1 + (2π n ℓ)²)``, normalised so the sample variance matches std² exactly
    in expectation over the discrete frequencies."""
    if std <= 0.0:
        rng.uniform(0.0, 1.0, n_points // 2 + 1)  # keep the stream aligned
        return np.zeros(n_points)
    n = np.fft.rfftfreq(n_points, spacing_m)
    psd = np.asarray(4.0 * correlation_length_m
                     / (1.0 + (2.0 * np.pi * n * correlation_length_m) ** 2), dtype=float)
    x = _periodic_field(n_points, spacing_m, psd, rng)
    # The discrete, periodic spectrum misses a little of the continuous variance; rescale.
    dn = 1.0 / (n_points * spacing_m)
    var = float(np.sum(psd[1:] * dn))
    return np.asarray(x * (std / np.sqrt(var)), dtype=float)


class PathTerrain:
    """Seeded terrain along the path for a vehicle with ``n_wheels`` wheels.

    ``segments`` must start with one at 0 m; ``grade`` is a piecewise-linear profile (the
    constant ``grade_rad`` of the first segment's spec when empty).
    """

    def __init__(self, segments: tuple[TerrainSegment, ...], n_wheels: int, seed: int,
                 grade: tuple[GradePoint, ...] = (), length_m: float = 2000.0,
                 grid_m: float = 0.05) -> None:
        if not segments or segments[0].start_m != 0.0:
            raise InputError("PathTerrain: the first segment must start at 0 m")
        if any(len(sg.spec.surfaces) != n_wheels for sg in segments):
            raise InputError(f"PathTerrain: every segment needs {n_wheels} surfaces")
        starts = np.array([sg.start_m for sg in segments])
        if np.any(np.diff(starts) <= 0.0):
            raise InputError("PathTerrain: segment starts must increase")
        self.n_wheels = n_wheels
        self.segments = segments
        self.grid_m = grid_m
        # An even number of points for the real FFT; the grid is periodic, point n_grid
        # equals point 0.
        self.n_grid = 2 * int(np.ceil(length_m / grid_m / 2.0))
        self.length_m = self.n_grid * grid_m
        self._starts = starts
        base = segments[0].spec
        rng = np.random.default_rng(seed)
        # (grid, track, field): field 0 = μ multiplier, 1 = f multiplier, 2 = z, 3 = dz/ds
        table = np.zeros((self.n_grid, 2, 4))
        fv, rv = base.friction_variation, base.rolling_resistance_variation
        for track in range(2):
            table[:, track, 0] = 1.0 + gauss_markov(self.n_grid, grid_m, fv.std,
                                                    fv.correlation_length_m, rng)
            table[:, track, 1] = 1.0 + gauss_markov(self.n_grid, grid_m, rv.std,
                                                    rv.correlation_length_m, rng)
            if base.roughness_class is not None:
                z = iso8608_profile(self.n_grid, grid_m, base.roughness_class, rng)
                table[:, track, 2] = z
                table[:, track, 3] = (np.roll(z, -1) - np.roll(z, 1)) / (2.0 * grid_m)
        table[:, :, :2] = np.maximum(table[:, :, :2], _MIN_MULTIPLIER)
        self._table = table
        self._track = np.arange(n_wheels) % 2  # left wheels are even (package wheel order)
        # Per segment and wheel: μ, f, B, C, E of the nominal surface.
        self._surf = np.array([[[sf.friction, sf.rolling_resistance, sf.b, sf.c, sf.e]
                                for sf in sg.spec.surfaces] for sg in segments])
        self._single = len(segments) == 1
        if grade:
            d = np.array([g.distance_m for g in grade])
            if np.any(np.diff(d) <= 0.0):
                raise InputError("PathTerrain: grade profile distances must increase")
            self._grade_d = d
            self._grade_v = np.array([g.grade for g in grade])
        else:
            self._grade_d = np.array([0.0])
            self._grade_v = np.array([float(np.tan(base.grade_rad))])
        self._wheel_idx = np.arange(n_wheels)
        # Flattened (grid·track, field) table with one extra row pair so idx + 2 never
        # leaves it; the nominal μ and f of a single-segment terrain are folded in once.
        self._flat = np.concatenate([table, table[:1]]).reshape(-1, 4)
        self._nom_scale = np.column_stack([self._surf[0][:, 0], self._surf[0][:, 1],
                                           np.ones(n_wheels), np.ones(n_wheels)])
        self._shape0 = np.ascontiguousarray(self._surf[0][:, 2:])
        self._grade_const = float(np.arctan(self._grade_v[0])) if self._grade_v.shape[0] == 1 \
            else None

    def grade_rad(self, s_m: float) -> float:
        """Grade angle (+uphill) at path distance ``s_m`` (constant beyond the profile)."""
        if self._grade_const is not None:
            return self._grade_const
        return float(np.arctan(np.interp(s_m, self._grade_d, self._grade_v)))

    def nominal(self, s_m: FloatArray) -> FloatArray:
        """(n_wheels, 5) nominal μ, f, B, C, E of the surface under each wheel at ``s_m``."""
        if self._single:
            return np.asarray(self._surf[0], dtype=float)
        seg = np.searchsorted(self._starts, s_m, side="right") - 1
        return np.asarray(self._surf[np.maximum(seg, 0), self._wheel_idx], dtype=float)

    def fields(self, s_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The hot-path sampler: ``(rows, shape)`` with ``rows`` (n, 4) = μ, f, road z (m),
        road slope dz/ds, and ``shape`` (n, 3) = Magic Formula B, C, E, per wheel.

        Positions before the start of the grid (rear axles at t = 0) wrap to its end."""
        u = np.mod(s_m, self.length_m) * (1.0 / self.grid_m)
        i0 = u.astype(np.int64)
        idx = i0 * 2 + self._track
        lo = self._flat[idx]
        rows = lo + (self._flat[idx + 2] - lo) * (u - i0)[:, None]
        if self._single:
            rows *= self._nom_scale
            return rows, self._shape0
        nom = self.nominal(s_m)
        rows[:, :2] *= nom[:, :2]
        return rows, np.asarray(nom[:, 2:], dtype=float)

    def kernel_tables(self) -> TerrainTables:
        """The arrays the plant's kernel samples (``sim.plant_kernel._sample_terrain``)."""
        return TerrainTables(
            flat=np.ascontiguousarray(self._flat), track=self._track.astype(np.int64),
            starts=np.ascontiguousarray(self._starts, dtype=float),
            surf=np.ascontiguousarray(self._surf, dtype=float),
            grade_d=np.ascontiguousarray(self._grade_d, dtype=float),
            grade_v=np.ascontiguousarray(self._grade_v, dtype=float))

    def sample(self, s_m: FloatArray) -> TerrainSample:
        """The terrain under each wheel, whose contact points are at path distances ``s_m``."""
        rows, shape = self.fields(np.asarray(s_m, dtype=float))
        return TerrainSample(
            friction=rows[:, 0].copy(), rolling_resistance=rows[:, 1].copy(),
            tire_b=shape[:, 0].copy(), tire_c=shape[:, 1].copy(), tire_e=shape[:, 2].copy(),
            road_z_m=rows[:, 2].copy(), road_slope=rows[:, 3].copy(),
        )
