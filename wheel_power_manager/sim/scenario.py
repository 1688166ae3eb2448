"""Scenarios: ``config/scenarios/*.yaml`` → frozen :class:`Scenario`.

A scenario names the vehicle, the terrain (``config.terrain_from_dict`` format, plus
optional path ``segments`` and a ``grade_profile``), per-wheel radius and preload
deviations, the driver profile, the standard driveline to compare with, the duration, the
seed and the sensor noise.  Every problem raises :class:`ConfigError` with the file and the
dotted key.  doc/simulator.md lists every key.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import (
    check_number,
    config_dir,
    load_surfaces,
    load_vehicle,
    load_yaml,
    terrain_from_dict,
)
from ..core.terrain import TerrainSpec
from ..core.vehicle import FloatArray, VehicleParams
from ..errors import ConfigError
from .driveline import UNIT_KINDS, MechanicalConfig
from .sensors import SensorSettings
from .terrain import GradePoint, TerrainSegment


@dataclass(frozen=True)
class DriverProfile:
    """Longitudinal: accelerate at up to ``accel_limit_mps2`` (reached with ``jerk_mps3``)
    towards the target speed, then hold it (P gain ``speed_gain_per_s``).  The target is
    ``target_speed_mps`` or, when given, the piecewise-linear ``speed_profile`` (t, v).
    Lateral: ``steer_profile`` (t, road-wheel angle of axle 1 in rad, linear between; the
    YAML gives degrees);
    ``hold_heading`` adds a yaw-rate demand −k r (mechatronic) / a steering correction
    (mechanical) so a split-μ run stays straight."""

    accel_limit_mps2: float = 2.6
    decel_limit_mps2: float = 3.0
    jerk_mps3: float = 4.0
    target_speed_mps: float = 5.0
    speed_gain_per_s: float = 1.5
    speed_profile: tuple[tuple[float, float], ...] = ()
    steer_profile: tuple[tuple[float, float], ...] = ()
    hold_heading: bool = False


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: str
    vehicle: VehicleParams
    terrain: TerrainSpec
    segments: tuple[TerrainSegment, ...]
    grade_profile: tuple[GradePoint, ...]
    radius_scale: FloatArray
    preload_scale: FloatArray
    radius_load_sensitivity_mpn: float
    driver: DriverProfile
    standard_driveline: MechanicalConfig
    duration_s: float
    seed: int
    plant_rate_hz: float
    control_rate_hz: float
    actuator_tau_s: float
    initial_speed_mps: float
    sensors: SensorSettings

    def with_changes(self, **changes: Any) -> Scenario:
        """A copy with some fields replaced (the reproduction table varies one at a time)."""
        return dataclasses.replace(self, **changes)


def scenario_dir() -> Path:
    return config_dir() / "scenarios"


def shipped_scenarios() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in scenario_dir().glob("*.yaml")))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return scenario_dir() / f"{name_or_path}.yaml"


class _R:
    """Typed reads from one mapping of a scenario file, errors naming file and key."""

    def __init__(self, data: Any, source: str, prefix: str) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(source, prefix or "<root>",
                              f"expected a mapping, got {type(data).__name__}")
        self.d, self.src, self.pre = data, source, prefix

    def k(self, name: str) -> str:
        return f"{self.pre}.{name}" if self.pre else name

    def num(self, name: str, default: float, lo: float | None = None,
            hi: float | None = None, lo_open: bool = False) -> float:
        return check_number(self.d.get(name, default), self.src, self.k(name), lo=lo, hi=hi,
                            lo_open=lo_open)

    def sub(self, name: str) -> _R:
        return _R(self.d.get(name, {}) or {}, self.src, self.k(name))

    def pairs(self, name: str) -> tuple[tuple[float, float], ...]:
        raw = self.d.get(name, [])
        if not isinstance(raw, Sequence) or isinstance(raw, str):
            raise ConfigError(self.src, self.k(name), "expected a list of [x, y] pairs")
        out = []
        for i, pr in enumerate(raw):
            if not isinstance(pr, Sequence) or isinstance(pr, str) or len(pr) != 2:
                raise ConfigError(self.src, f"{self.k(name)}[{i}]", "expected [x, y]")
            out.append((check_number(pr[0], self.src, f"{self.k(name)}[{i}][0]"),
                        check_number(pr[1], self.src, f"{self.k(name)}[{i}][1]")))
        xs = [p[0] for p in out]
        if any(b <= a for a, b in itertools.pairwise(xs)):
            raise ConfigError(self.src, self.k(name), "first values must increase")
        return tuple(out)

    def per_wheel(self, name: str, n: int, default: float, lo: float, hi: float) -> FloatArray:
        raw = self.d.get(name, default)
        if isinstance(raw, Sequence) and not isinstance(raw, str):
            if len(raw) != n:
                raise ConfigError(self.src, self.k(name),
                                  f"has {len(raw)} values but the vehicle has {n} wheels")
            return np.array([check_number(x, self.src, f"{self.k(name)}[{i}]", lo=lo, hi=hi)
                             for i, x in enumerate(raw)])
        return np.full(n, check_number(raw, self.src, self.k(name), lo=lo, hi=hi))


def _mechanical(r: _R) -> MechanicalConfig:
    vals = {}
    for key in ("interaxle", "interwheel"):
        v = r.d.get(key, MechanicalConfig.__dataclass_fields__[key].default)
        if v not in UNIT_KINDS:
            raise ConfigError(r.src, r.k(key), f"must be one of {UNIT_KINDS}, got {v!r}")
        vals[key] = v
    return MechanicalConfig(interaxle=vals["interaxle"], interwheel=vals["interwheel"],
                            max_bias=r.num("max_bias", 2.0, lo=1.0, hi=20.0))


def scenario_from_dict(data: Any, source: str = "<dict>") -> Scenario:
    """Build a :class:`Scenario` from a parsed scenario document."""
    r = _R(data, source, "")
    known = {"name", "description", "vehicle", "terrain", "segments", "grade_profile",
             "wheels", "driver", "standard_driveline", "duration_s", "seed", "plant_rate_hz",
             "control_rate_hz", "actuator_tau_s", "initial_speed_mps", "sensors"}
    for key in r.d:
        if key not in known:
            raise ConfigError(source, str(key), f"unknown key; known: {sorted(known)}")
    name = r.d.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(source, "name", "expected a non-empty string")
    veh_name = r.d.get("vehicle")
    if not isinstance(veh_name, str):
        raise ConfigError(source, "vehicle", "expected a vehicle name or path")
    vehicle = load_vehicle(veh_name)
    n = vehicle.n_wheels
    surfaces = load_surfaces()
    if "terrain" not in r.d:
        raise ConfigError(source, "terrain", "missing")
    terrain = terrain_from_dict(r.d["terrain"], surfaces, n, source, "terrain")
    segments = [TerrainSegment(0.0, terrain)]
    raw_seg = r.d.get("segments", [])
    if not isinstance(raw_seg, list):
        raise ConfigError(source, "segments", "expected a list")
    for i, sg in enumerate(raw_seg):
        sr = _R(sg, source, f"segments[{i}]")
        start = sr.num("start_m", -1.0, lo=0.0, lo_open=True)
        if "terrain" not in sr.d:
            raise ConfigError(source, f"segments[{i}].terrain", "missing")
        spec = terrain_from_dict(sr.d["terrain"], surfaces, n, source, f"segments[{i}].terrain")
        if start <= segments[-1].start_m:
            raise ConfigError(source, f"segments[{i}].start_m", "segment starts must increase")
        segments.append(TerrainSegment(start, spec))
    grade = tuple(GradePoint(d, g / 100.0) for d, g in r.pairs("grade_profile"))
    w = r.sub("wheels")
    radius_dev = w.per_wheel("radius_deviation", n, 0.0, -0.2, 0.2)
    preload_dev = w.per_wheel("preload_deviation", n, 0.0, -0.5, 0.5)
    dr = r.sub("driver")
    driver = DriverProfile(
        accel_limit_mps2=dr.num("accel_limit_mps2", 2.6, lo=0.0, lo_open=True, hi=20.0),
        decel_limit_mps2=dr.num("decel_limit_mps2", 3.0, lo=0.0, lo_open=True, hi=20.0),
        jerk_mps3=dr.num("jerk_mps3", 4.0, lo=0.0, lo_open=True),
        target_speed_mps=dr.num("target_speed_mps", 5.0, lo=0.0, hi=60.0),
        speed_gain_per_s=dr.num("speed_gain_per_s", 1.5, lo=0.0, lo_open=True, hi=50.0),
        speed_profile=dr.pairs("speed_profile"),
        steer_profile=tuple((ts, math.radians(deg)) for ts, deg in dr.pairs("steer_profile")),
        hold_heading=bool(dr.d.get("hold_heading", False)),
    )
    sens = r.sub("sensors")
    defaults = SensorSettings()
    sensor_vals = {}
    for key in sens.d:
        if key not in SensorSettings.__dataclass_fields__:
            raise ConfigError(source, sens.k(str(key)), "unknown sensor setting")
    for f in dataclasses.fields(SensorSettings):
        sensor_vals[f.name] = sens.num(f.name, getattr(defaults, f.name), lo=0.0)
    seed = r.d.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(source, "seed", f"expected a non-negative integer, got {seed!r}")
    plant_hz = r.num("plant_rate_hz", 1000.0, lo=1000.0, hi=100000.0)
    control_hz = r.num("control_rate_hz", 100.0, lo=1.0, hi=plant_hz)
    if abs(plant_hz / control_hz - round(plant_hz / control_hz)) > 1e-9:
        raise ConfigError(source, "control_rate_hz", "plant_rate_hz must be a multiple of it")
    desc = r.d.get("description", "")
    return Scenario(
        name=name, description=str(desc), source=source, vehicle=vehicle, terrain=terrain,
        segments=tuple(segments), grade_profile=grade,
        radius_scale=1.0 + radius_dev, preload_scale=1.0 + preload_dev,
        radius_load_sensitivity_mpn=w.num("radius_load_sensitivity_mpn", 0.0, lo=0.0, hi=1e-5),
        driver=driver, standard_driveline=_mechanical(r.sub("standard_driveline")),
        duration_s=r.num("duration_s", 40.0, lo=0.0, lo_open=True, hi=3600.0),
        seed=seed, plant_rate_hz=plant_hz, control_rate_hz=control_hz,
        actuator_tau_s=r.num("actuator_tau_s", 0.02, lo=0.0, lo_open=True, hi=1.0),
        initial_speed_mps=r.num("initial_speed_mps", 0.0, lo=0.0, hi=60.0),
        sensors=SensorSettings(**sensor_vals),
    )


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``paper_fig4``) or a scenario YAML by path."""
    path = resolve_scenario_path(name_or_path)
    if not path.is_file():
        raise ConfigError(str(path), "<file>", "no such scenario; shipped: "
                          + ", ".join(shipped_scenarios()))
    data, source = load_yaml(path)
    return scenario_from_dict(data, source)
