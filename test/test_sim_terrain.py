"""Terrain: seeded, statistics as specified, segments per wheel, periodic wrap."""

from __future__ import annotations

import numpy as np
import pytest

from wheel_power_manager.config import load_surfaces
from wheel_power_manager.core.terrain import RandomField, TerrainSpec, uniform_terrain
from wheel_power_manager.errors import InputError
from wheel_power_manager.sim.terrain import (
    GradePoint,
    PathTerrain,
    TerrainSegment,
    gauss_markov,
    iso8608_profile,
)

SURF = load_surfaces()


def _spec(surface: str = "concrete", std: float = 0.1, rough: str | None = "C") -> TerrainSpec:
    base = uniform_terrain(SURF[surface], 8)
    return TerrainSpec(base.surfaces, RandomField(1.0, std, 10.0), RandomField(1.0, std, 10.0),
                       0.0, rough)


def test_same_seed_same_terrain_other_seed_other_terrain() -> None:
    a = PathTerrain((TerrainSegment(0.0, _spec()),), 8, seed=5)
    b = PathTerrain((TerrainSegment(0.0, _spec()),), 8, seed=5)
    c = PathTerrain((TerrainSegment(0.0, _spec()),), 8, seed=6)
    s = np.linspace(0.0, 50.0, 8)
    assert np.array_equal(a.fields(s)[0], b.fields(s)[0])
    assert not np.array_equal(a.fields(s)[0], c.fields(s)[0])


def test_gauss_markov_std_and_correlation() -> None:
    rng = np.random.default_rng(0)
    xs = [gauss_markov(40000, 0.05, 0.1, 20.0, rng) for _ in range(10)]
    assert np.mean([x.std() for x in xs]) == pytest.approx(0.1, rel=0.05)
    lag = 400  # 20 m: exp(-1)
    rho = np.mean([np.mean(x * np.roll(x, lag)) / np.mean(x * x) for x in xs])
    assert rho == pytest.approx(np.exp(-1.0), abs=0.08)


@pytest.mark.parametrize("cls,gd0", [("A", 16e-6), ("C", 256e-6), ("E", 4096e-6)])
def test_iso8608_rms_matches_the_class(cls: str, gd0: float) -> None:
    z = iso8608_profile(40000, 0.05, cls, np.random.default_rng(1))
    # ∫ Gd0 (n/n0)^-2 dn over 0.011..2.83 cycle/m, n0 = 0.1
    expected = np.sqrt(gd0 * 0.01 * (1 / 0.011 - 1 / 2.83))
    assert z.std() == pytest.approx(expected, rel=0.1)
    assert np.all(np.abs(z) < 8 * expected)


def test_segments_switch_each_wheel_at_its_own_contact_point_and_grade_profile() -> None:
    seg = (TerrainSegment(0.0, _spec("concrete", 0.0, None)),
           TerrainSegment(10.0, _spec("ice", 0.0, None)))
    t = PathTerrain(seg, 8, seed=0, grade=(GradePoint(0.0, 0.0), GradePoint(100.0, 0.1)))
    s = np.array([10.5, 10.5, 9.5, 9.5, 12.0, 12.0, 2.0, 2.0])
    mu = t.fields(s)[0][:, 0]
    assert np.allclose(mu[[0, 1, 4, 5]], SURF["ice"].friction)
    assert np.allclose(mu[[2, 3, 6, 7]], SURF["concrete"].friction)
    assert t.grade_rad(50.0) == pytest.approx(np.arctan(0.05))
    assert t.grade_rad(500.0) == pytest.approx(np.arctan(0.1))


def test_profile_is_continuous_across_the_wrap() -> None:
    t = PathTerrain((TerrainSegment(0.0, _spec()),), 8, seed=2, length_m=200.0)
    eps = 1e-6
    z_end = t.fields(np.full(8, t.length_m - eps))[0][:, 2]
    z_start = t.fields(np.full(8, eps))[0][:, 2]
    np.testing.assert_allclose(z_end, z_start, atol=1e-6)


def test_bad_segments_are_rejected() -> None:
    with pytest.raises(InputError):
        PathTerrain((TerrainSegment(5.0, _spec()),), 8, seed=0)
    with pytest.raises(InputError):
        PathTerrain((TerrainSegment(0.0, _spec()),), 6, seed=0)
