"""Load and validate the vehicle and terrain YAML files into core objects.

Every problem — a missing file, bad YAML, a missing or mistyped key, a non-physical value,
a wheel-count mismatch, an unknown surface — raises :class:`ConfigError` naming the file and
the dotted key, at load time, so nothing non-physical reaches a control cycle.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .core.terrain import RandomField, Surface, TerrainSpec
from .core.vehicle import (
    Axle,
    EnergySource,
    FloatArray,
    VehicleParams,
    default_wheel_names,
)
from .errors import ConfigError

PACKAGE_ROOT = Path(__file__).resolve().parent
#: config/ next to the package in a source checkout; share/wheel_power_manager/config when
#: installed by colcon or pip (setup.py installs it there).
_CANDIDATE_CONFIG_DIRS = (
    PACKAGE_ROOT.parent / "config",
    # <prefix>/lib/pythonX.Y/site-packages/wheel_power_manager → <prefix>/share/... (colcon)
    *([PACKAGE_ROOT.parents[3] / "share" / "wheel_power_manager" / "config"]
      if len(PACKAGE_ROOT.parents) > 3 else []),
    Path(sys.prefix) / "share" / "wheel_power_manager" / "config",
)


def config_dir() -> Path:
    """The directory holding the shipped configs (vehicles/, terrains.yaml, scenarios/)."""
    for cand in _CANDIDATE_CONFIG_DIRS:
        if (cand / "terrains.yaml").is_file():
            return cand
    raise ConfigError("<install>", "config", "cannot find the shipped config directory")


def resolve_vehicle_path(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a shipped vehicle (``man_10t_8x8``)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return config_dir() / "vehicles" / f"{name_or_path}.yaml"


class _Reader:
    """Typed access to a mapping that remembers where it came from, for error messages."""

    def __init__(self, data: Any, source: str, prefix: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(source, prefix or "<root>",
                              f"expected a mapping, got {type(data).__name__}")
        self.data = data
        self.source = source
        self.prefix = prefix

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, message: str) -> ConfigError:
        return ConfigError(self.source, self.key(name), message)

    def has(self, name: str) -> bool:
        return name in self.data

    def sub(self, name: str) -> _Reader:
        if name not in self.data:
            raise self.fail(name, "missing")
        return _Reader(self.data[name], self.source, self.key(name))

    def raw(self, name: str, default: Any = ...) -> Any:
        if name not in self.data:
            if default is ...:
                raise self.fail(name, "missing")
            return default
        return self.data[name]

    def number(self, name: str, default: float | None = None, *, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False) -> float:
        val = self.raw(name, default if default is not None else ...)
        return check_number(val, self.source, self.key(name), lo=lo, hi=hi, lo_open=lo_open)

    def string(self, name: str, default: str | None = None) -> str:
        val = self.raw(name, default if default is not None else ...)
        if not isinstance(val, str) or not val:
            raise self.fail(name, f"expected a non-empty string, got {val!r}")
        return val

    def boolean(self, name: str, default: bool | None = None) -> bool:
        val = self.raw(name, default if default is not None else ...)
        if not isinstance(val, bool):
            raise self.fail(name, f"expected true or false, got {val!r}")
        return val

    def per_wheel(self, name: str, n: int, default: float | None = None, *,
                  lo: float | None = None, hi: float | None = None,
                  lo_open: bool = False) -> FloatArray:
        """A scalar (same for every wheel) or a list of exactly ``n`` numbers."""
        val = self.raw(name, default if default is not None else ...)
        if isinstance(val, Sequence) and not isinstance(val, str):
            if len(val) != n:
                raise self.fail(name, f"has {len(val)} values but the vehicle has {n} wheels")
            return np.array([check_number(v, self.source, f"{self.key(name)}[{i}]", lo=lo,
                                          hi=hi, lo_open=lo_open) for i, v in enumerate(val)])
        x = check_number(val, self.source, self.key(name), lo=lo, hi=hi, lo_open=lo_open)
        return np.full(n, x)


def check_number(val: Any, source: str, key: str, *, lo: float | None = None,
                 hi: float | None = None, lo_open: bool = False) -> float:
    """A finite real number within [lo, hi] (or (lo, hi] with ``lo_open``)."""
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ConfigError(source, key, f"expected a number, got {val!r}")
    x = float(val)
    if not math.isfinite(x):
        raise ConfigError(source, key, f"must be finite, got {x}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ConfigError(source, key, f"must be {'>' if lo_open else '>='} {lo}, got {x}")
    if hi is not None and x > hi:
        raise ConfigError(source, key, f"must be <= {hi}, got {x}")
    return x


#: yaml.safe_load's loader, with libyaml's C parser when PyYAML was built with it
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(path: str | Path) -> tuple[Any, str]:
    """Parse a YAML file; a missing file or bad YAML is a :class:`ConfigError`."""
    p = Path(path)
    source = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(source, "<file>", f"cannot read: {exc.strerror or exc}") from exc
    try:
        # libyaml's parser where PyYAML has it (the same documents, ~10x faster: start-up)
        return yaml.load(text, Loader=_SAFE_LOADER), source
    except yaml.YAMLError as exc:
        raise ConfigError(source, "<yaml>", f"not valid YAML: {exc}") from exc


def vehicle_from_dict(data: Any, source: str = "<dict>") -> VehicleParams:
    """Build :class:`VehicleParams` from a parsed vehicle YAML document."""
    r = _Reader(data, source)
    axles_raw = r.raw("axles")
    if not isinstance(axles_raw, list) or not axles_raw:
        raise r.fail("axles", "expected a non-empty list of axles")
    axles = []
    for i, a in enumerate(axles_raw):
        ar = _Reader(a, source, f"axles[{i}]")
        axles.append(Axle(
            x_m=ar.number("x_m"),
            track_m=ar.number("track_m", lo=0.0, lo_open=True, hi=10.0),
            driven=ar.boolean("driven"),
            steered=ar.boolean("steered", False),
            suspension_stiffness_npm=ar.number("suspension_stiffness_npm", lo=0.0, lo_open=True),
            suspension_damping_nspm=ar.number("suspension_damping_nspm", 0.0, lo=0.0),
        ))
    n = 2 * len(axles)
    w = r.sub("wheels")
    names = w.raw("names", None)
    if names is None:
        wheel_names = default_wheel_names(len(axles))
    else:
        if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
            raise w.fail("names", "expected a list of strings")
        if len(names) != n or len(set(names)) != n:
            raise w.fail("names", f"needs {n} unique names (2 per axle), got {names}")
        wheel_names = tuple(names)
    joints = w.raw("joint_names", None)
    if joints is None:
        joint_names = tuple(f"{nm}_wheel_joint" for nm in wheel_names)
    else:
        if not isinstance(joints, list) or len(joints) != n or len(set(joints)) != n:
            raise w.fail("joint_names", f"needs {n} unique joint names, got {joints}")
        joint_names = tuple(str(j) for j in joints)
    eff_pos = w.per_wheel("efficiency_positive", n, lo=0.0, lo_open=True, hi=1.0)
    eff_neg = w.per_wheel("efficiency_negative", n, lo=0.0, lo_open=True, hi=1.0)
    max_t = w.per_wheel("max_torque_nm", n, lo=0.0, lo_open=True)
    min_t = w.per_wheel("min_torque_nm", n, 0.0, hi=0.0) if w.has("min_torque_nm") else np.zeros(n)
    cg = r.sub("cg")
    e = r.sub("energy")
    kind = e.string("kind")
    if kind == "fuel":
        energy = EnergySource("fuel",
                              specific_fuel_consumption_gpkwh=e.number(
                                  "specific_fuel_consumption_gpkwh", lo=0.0, lo_open=True),
                              transmission_efficiency=e.number("transmission_efficiency", 1.0,
                                                               lo=0.0, lo_open=True, hi=1.0))
    elif kind == "electric":
        energy = EnergySource("electric",
                              drive_efficiency=e.number("drive_efficiency", lo=0.0, lo_open=True,
                                                        hi=1.0))
    else:
        raise e.fail("kind", f"must be 'fuel' or 'electric', got {kind!r}")
    driven_any = any(a.driven for a in axles)
    if not driven_any:
        raise r.fail("axles", "no axle is driven")
    return VehicleParams(
        name=r.string("name"),
        mass_kg=r.number("mass_kg", lo=0.0, lo_open=True),
        cg_x_m=cg.number("x_m"),
        cg_y_m=cg.number("y_m", 0.0),
        cg_height_m=cg.number("height_m", lo=0.0, lo_open=True, hi=10.0),
        yaw_inertia_kgm2=r.number("yaw_inertia_kgm2", lo=0.0, lo_open=True),
        drag_area_m2=r.number("drag_area_m2", lo=0.0),
        rotating_mass_factor=r.number("rotating_mass_factor", 1.0, lo=1.0, hi=3.0),
        axles=tuple(axles),
        wheel_names=wheel_names,
        joint_names=joint_names,
        rolling_radius_m=w.per_wheel("rolling_radius_m", n, lo=0.0, lo_open=True, hi=5.0),
        wheel_inertia_kgm2=w.per_wheel("inertia_kgm2", n, lo=0.0, lo_open=True),
        efficiency_positive=eff_pos,
        efficiency_negative=eff_neg,
        max_torque_nm=max_t,
        min_torque_nm=min_t,
        max_power_w=w.per_wheel("max_power_w", n, lo=0.0, lo_open=True),
        energy=energy,
        air_density_kgpm3=r.number("air_density_kgpm3", 1.225, lo=0.0, lo_open=True),
    )


def load_vehicle(path_or_name: str | Path) -> VehicleParams:
    """Load a vehicle YAML file (or a shipped vehicle by name)."""
    data, source = load_yaml(resolve_vehicle_path(path_or_name))
    if isinstance(data, Mapping) and "vehicle" in data:
        return vehicle_from_dict(data["vehicle"], source + ":vehicle")
    return vehicle_from_dict(data, source)


def surfaces_from_dict(data: Any, source: str = "<dict>") -> dict[str, Surface]:
    """The ``surfaces:`` table of terrains.yaml → name → :class:`Surface`."""
    r = _Reader(data, source)
    table = r.sub("surfaces")
    out: dict[str, Surface] = {}
    for name in table.data:
        s = table.sub(str(name))
        out[str(name)] = Surface(
            name=str(name),
            friction=s.number("friction", lo=0.0, lo_open=True, hi=2.0),
            b=s.number("B", lo=0.0, lo_open=True, hi=100.0),
            c=s.number("C", lo=1.0, lo_open=True, hi=2.5),
            e=s.number("E", lo=-10.0, hi=1.0),
            rolling_resistance=s.number("rolling_resistance", lo=0.0, hi=0.5),
        )
        srf = out[str(name)]
        # With E = 1 the curve saturates at atan: it only has a peak if tan(π/2C) < π/2.
        if srf.e >= 1.0 and math.tan(math.pi / (2.0 * srf.c)) >= math.pi / 2.0 - 1e-6:
            raise table.fail(f"{name}.C", f"with E = 1, C = {srf.c} gives no force peak; "
                             "use C > 1.57 or E < 1")
    if not out:
        raise r.fail("surfaces", "no surface defined")
    return out


def load_surfaces(path: str | Path | None = None) -> dict[str, Surface]:
    """Load terrains.yaml (the shipped one when ``path`` is None)."""
    data, source = load_yaml(path if path is not None else config_dir() / "terrains.yaml")
    return surfaces_from_dict(data, source)


def terrain_from_dict(data: Any, surfaces: Mapping[str, Surface], n_wheels: int,
                      source: str = "<dict>", prefix: str = "terrain") -> TerrainSpec:
    """A scenario's ``terrain:`` block.  The surface under the wheels is given by exactly one
    of ``surface`` (all wheels), ``left``/``right`` (split-μ), ``axles`` (one per axle) or
    ``wheels`` (one per wheel)."""
    r = _Reader(data, source, prefix)

    def surf(key: str, name: Any) -> Surface:
        if not isinstance(name, str) or name not in surfaces:
            raise ConfigError(source, f"{prefix}.{key}",
                              f"unknown surface {name!r}; known: {sorted(surfaces)}")
        return surfaces[name]

    given = [k for k in ("surface", "left", "wheels", "axles") if r.has(k)]
    if len(given) != 1 and not (set(given) == {"left"} and r.has("right")):
        raise r.fail("surface", "give exactly one of surface, left+right, axles, wheels")
    if r.has("surface"):
        per_wheel = [surf("surface", r.raw("surface"))] * n_wheels
    elif r.has("left"):
        left, right = surf("left", r.raw("left")), surf("right", r.raw("right"))
        per_wheel = [left, right] * (n_wheels // 2)
    elif r.has("axles"):
        ax = r.raw("axles")
        if not isinstance(ax, list) or len(ax) != n_wheels // 2:
            raise r.fail("axles", f"needs {n_wheels // 2} surfaces (one per axle)")
        per_wheel = [surf(f"axles[{i}]", a) for i, a in enumerate(ax) for _ in range(2)]
    else:
        wh = r.raw("wheels")
        if not isinstance(wh, list) or len(wh) != n_wheels:
            raise r.fail("wheels", f"needs {n_wheels} surfaces (one per wheel)")
        per_wheel = [surf(f"wheels[{i}]", a) for i, a in enumerate(wh)]

    def field(key: str) -> RandomField:
        if not r.has(key):
            return RandomField(1.0, 0.0, 10.0)
        fr = r.sub(key)
        return RandomField(1.0, fr.number("std", 0.0, lo=0.0, hi=0.5),
                           fr.number("correlation_length_m", 10.0, lo=0.0, lo_open=True))

    grade_rad = math.atan(r.number("grade_percent", 0.0, lo=-100.0, hi=100.0) / 100.0)
    rough = r.raw("roughness_class", None)
    if rough is not None and rough not in ("A", "B", "C", "D", "E", "F", "G", "H"):
        raise r.fail("roughness_class", f"must be an ISO 8608 class A..H, got {rough!r}")
    return TerrainSpec(surfaces=tuple(per_wheel), friction_variation=field("friction_variation"),
                       rolling_resistance_variation=field("rolling_resistance_variation"),
                       grade_rad=grade_rad, roughness_class=rough)
