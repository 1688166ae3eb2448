"""Config loading: the shipped files load; broken ones fail at load time naming file and key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from wheel_power_manager.config import (
    config_dir,
    load_surfaces,
    load_vehicle,
    terrain_from_dict,
    vehicle_from_dict,
)
from wheel_power_manager.errors import ConfigError

VEHICLES = sorted(p.stem for p in (config_dir() / "vehicles").glob("*.yaml"))


@pytest.mark.parametrize("name", VEHICLES)
def test_shipped_vehicles_load(name: str) -> None:
    v = load_vehicle(name)
    assert v.n_wheels == 2 * v.n_axles == len(v.wheel_names) == len(v.joint_names)
    assert np.all(v.rolling_radius_m > 0) and np.all(v.max_torque_nm > 0)


def test_required_vehicles_are_shipped() -> None:
    assert {"man_10t_8x8", "hmmwv_4x4", "man_7t_6x6", "robot_4x4"} <= set(VEHICLES)
    assert load_vehicle("man_10t_8x8").n_wheels == 8
    assert load_vehicle("man_7t_6x6").n_wheels == 6


def test_terrains_cover_the_surfaces() -> None:
    s = load_surfaces()
    assert {"dry_asphalt", "wet_asphalt", "concrete", "gravel", "snow", "ice", "sand",
            "clay"} <= set(s)
    assert s["ice"].friction < s["snow"].friction < s["gravel"].friction < s["concrete"].friction


def base() -> dict:
    return yaml.safe_load((config_dir() / "vehicles" / "hmmwv_4x4.yaml").read_text())


@pytest.mark.parametrize(("mutate", "key", "text"), [
    (lambda d: d.update(mass_kg=-5.0), "mass_kg", "must be >"),
    (lambda d: d.update(mass_kg=float("nan")), "mass_kg", "finite"),
    (lambda d: d.update(mass_kg="heavy"), "mass_kg", "expected a number"),
    (lambda d: d["wheels"].update(rolling_radius_m=[0.45, 0.45, 0.45]), "wheels.rolling_radius_m",
     "3 values but the vehicle has 4 wheels"),
    (lambda d: d["wheels"].update(efficiency_positive=1.2), "wheels.efficiency_positive", "<= 1"),
    (lambda d: d["wheels"].pop("max_torque_nm"), "wheels.max_torque_nm", "missing"),
    (lambda d: d["axles"][1].update(track_m=0), "axles[1].track_m", "must be >"),
    (lambda d: d["energy"].update(kind="steam"), "energy.kind", "fuel"),
    (lambda d: d.update(axles=[]), "axles", "non-empty"),
    (lambda d: [a.update(driven=False) for a in d["axles"]], "axles", "no axle is driven"),
    (lambda d: d["wheels"].update(names=["a", "b", "c"]), "wheels.names", "4 unique"),
])
def test_bad_vehicle_names_file_and_key(mutate, key: str, text: str) -> None:  # type: ignore[no-untyped-def]
    d = base()
    mutate(d)
    with pytest.raises(ConfigError) as err:
        vehicle_from_dict(d, "veh.yaml")
    assert err.value.source == "veh.yaml" and err.value.key == key
    assert text in str(err.value)


def test_missing_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_vehicle(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("mass_kg: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML") as err:
        load_vehicle(bad)
    assert str(bad) in str(err.value)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_vehicle(bad)


def test_terrain_blocks() -> None:
    s = load_surfaces()
    t = terrain_from_dict({"surface": "concrete"}, s, 8)
    assert len(t.surfaces) == 8 and t.friction[0] == s["concrete"].friction
    t = terrain_from_dict({"left": "ice", "right": "dry_asphalt", "grade_percent": 10}, s, 4)
    assert [x.name for x in t.surfaces] == ["ice", "dry_asphalt"] * 2
    assert t.grade_rad == pytest.approx(np.arctan(0.1))
    t = terrain_from_dict({"axles": ["sand", "sand", "clay"], "roughness_class": "C",
                           "friction_variation": {"std": 0.1, "correlation_length_m": 5}}, s, 6)
    assert t.surfaces[4].name == "clay" and t.friction_variation.std == 0.1
    with pytest.raises(ConfigError, match="unknown surface 'lava'") as err:
        terrain_from_dict({"surface": "lava"}, s, 4, "scn.yaml")
    assert err.value.key == "terrain.surface"
    with pytest.raises(ConfigError, match="one per axle"):
        terrain_from_dict({"axles": ["sand"]}, s, 4)
    with pytest.raises(ConfigError, match="ISO 8608"):
        terrain_from_dict({"surface": "sand", "roughness_class": "Z"}, s, 4)


def test_bad_surface_table(tmp_path: Path) -> None:
    p = tmp_path / "t.yaml"
    p.write_text("surfaces:\n  mud: {friction: 0.3, B: 5, C: 0.9, E: 0.5, rolling_resistance: 0.1}\n")
    with pytest.raises(ConfigError) as err:
        load_surfaces(p)
    assert err.value.key == "surfaces.mud.C"
