"""Scenario files: every shipped one loads; a bad one names the file and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from wheel_power_manager.errors import ConfigError
from wheel_power_manager.sim.scenario import load_scenario, shipped_scenarios

REQUIRED = {"paper_fig4", "mixed_surface", "soft_soil_grade", "split_mu", "low_mu_limit"}


def test_all_required_scenarios_ship_and_load() -> None:
    assert set(shipped_scenarios()) >= REQUIRED
    for name in shipped_scenarios():
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.vehicle.n_wheels == len(sc.terrain.surfaces)
        assert sc.duration_s > 0 and sc.plant_rate_hz >= 1000.0


def test_paper_fig4_is_the_papers_profile() -> None:
    sc = load_scenario("paper_fig4")
    assert sc.vehicle.name == "man_10t_8x8"
    assert sc.driver.accel_limit_mps2 == pytest.approx(2.6)
    assert sc.driver.target_speed_mps == pytest.approx(5.0)
    assert sc.terrain.grade_rad == 0.0
    assert {s.name for s in sc.terrain.surfaces} == {"concrete"}
    assert sc.duration_s == pytest.approx(40.0)
    assert sc.standard_driveline.max_bias == pytest.approx(2.0)


def _write(tmp_path: Path, doc: dict[str, object]) -> Path:
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


@pytest.mark.parametrize("patch,key", [
    ({"duration_s": -1.0}, "duration_s"),
    ({"terrain": {"surface": "lava"}}, "terrain.surface"),
    ({"wheels": {"radius_deviation": [0.01, 0.0]}}, "wheels.radius_deviation"),
    ({"driver": {"accel_limit_mps2": "fast"}}, "driver.accel_limit_mps2"),
    ({"standard_driveline": {"interaxle": "welded"}}, "standard_driveline.interaxle"),
    ({"segments": [{"start_m": 5.0}]}, "segments[0].terrain"),
    ({"sensors": {"latency_s": float("nan")}}, "sensors.latency_s"),
    ({"seed": 1.5}, "seed"),
    ({"colour": "red"}, "colour"),
])
def test_bad_scenarios_name_file_and_key(tmp_path: Path, patch: dict[str, object],
                                         key: str) -> None:
    doc: dict[str, object] = {"name": "x", "vehicle": "man_10t_8x8",
                              "terrain": {"surface": "concrete"}}
    doc.update(patch)
    path = _write(tmp_path, doc)
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    assert exc.value.key == key
    assert str(path) in str(exc.value)


def test_deviations_are_applied_per_wheel(tmp_path: Path) -> None:
    path = _write(tmp_path, {"name": "x", "vehicle": "man_10t_8x8",
                             "terrain": {"surface": "concrete"},
                             "wheels": {"radius_deviation": [0.02] + [0.0] * 7},
                             "driver": {"steer_profile": [[0.0, 0.0], [1.0, 10.0]]}})
    sc = load_scenario(path)
    assert sc.radius_scale[0] == pytest.approx(1.02) and np.all(sc.radius_scale[1:] == 1.0)
    assert sc.driver.steer_profile[1][1] == pytest.approx(np.radians(10.0))


def test_unknown_scenario_lists_the_shipped_ones() -> None:
    with pytest.raises(ConfigError, match="paper_fig4"):
        load_scenario("no_such_scenario")
