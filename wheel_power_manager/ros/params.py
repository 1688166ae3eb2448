"""ROS parameters of the suite: declaration, validation and the run-time limits.

Static parameters (vehicle, terrain, strategy, rates, CAN) are read once, at configure time,
into :class:`SuiteParams`; any problem raises :class:`ConfigError` whose key is the
parameter name, so ``--params-file`` mistakes name the exact line.  Changing a static
parameter while the node is configured is refused (it would silently not take effect).
Run-time limits (``limits.*``) are validated in the set-parameters callback and applied to
the safety gate at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..allocation import STRATEGIES
from ..config import config_dir, load_surfaces, load_vehicle, terrain_from_dict
from ..core.terrain import TerrainSpec
from ..core.vehicle import VehicleParams
from ..errors import ConfigError, WpmError

SOURCE = "<ros parameters>"


@dataclass(frozen=True)
class _Spec:
    default: Any
    description: str
    runtime: bool = False
    fp_range: tuple[float, float] | None = None


#: name → spec; the one table the node declares, the YAML file mirrors and doc/ros.md lists
PARAMETERS: dict[str, _Spec] = {
    "vehicle": _Spec("man_10t_8x8", "shipped vehicle name or path to a vehicle YAML"),
    "terrain.surface": _Spec("concrete", "surface under every wheel (terrains.yaml name)"),
    "terrain.wheels": _Spec([""], "one surface per wheel (overrides terrain.surface when "
                            "non-empty)"),
    "terrain.grade_percent": _Spec(0.0, "prior road grade, % (the estimator tracks it)"),
    "terrain.surfaces_file": _Spec("", "terrains.yaml to use; empty = the shipped one"),
    "strategy": _Spec("optimal", f"allocation strategy, one of {', '.join(STRATEGIES)}"),
    "control_rate_hz": _Spec(100.0, "control rate, Hz: the staleness unit (the watchdog "
                             "runs every two periods, at least 10 ms)"),
    "stale_wheel_periods": _Spec(5.0, "wheel states older than this many periods are stale"),
    "stale_demand_s": _Spec(0.5, "a demand older than this is stale, s"),
    "status_rate_hz": _Spec(50.0, "rate of estimate/allocation/efficiency topics, Hz "
                            "(0 = every cycle); commands always go out every cycle"),
    "diagnostics_rate_hz": _Spec(1.0, "periodic /diagnostics rate, Hz (1 Hz as "
                                 "diagnostic_updater; level changes are published at once)"),
    "ignore_unknown_joints": _Spec(False, "accept JointState messages naming non-wheel "
                                   "joints (steering...) and ignore those"),
    "frame_id": _Spec("base_link", "frame of the published estimates"),
    "autostart": _Spec(True, "configure and activate at start-up (lifecycle nodes)"),
    "can.enabled": _Spec(False, "send torque commands on CAN (and read wheel speeds)"),
    "can.interface": _Spec("socketcan", "python-can interface (socketcan; virtual in tests)"),
    "can.channel": _Spec("can0", "CAN channel (can0, vcan0; a name for virtual)"),
    "can.bitrate": _Spec(500000, "CAN bitrate, bit/s (socketcan ignores it: set by ip link)"),
    "can.map": _Spec("", "CAN map YAML (DBC + codec section); empty = the shipped "
                     "config/can/wpm_driveline_map.yaml"),
    "can.dbc": _Spec("", "DBC file overriding the map's; empty = the map's own"),
    "can.fd": _Spec(False, "use the CAN FD command frame (one frame for all wheels)"),
    "can.command_timeout_s": _Spec(0.1, "CAN bridge: no command for this long → zero "
                                   "torque with the enable bit cleared, s"),
    "can.wheel_states_from_can": _Spec(False, "take wheel states from CAN instead of the "
                                       "wheel_states topic (and republish them there)"),
    "limits.torque_scale": _Spec(1.0, "fraction of each wheel's rated torque allowed, 0..1 "
                                 "(run time)", True, (0.0, 1.0)),
    "limits.ramp_up_time_s": _Spec(0.25, "time for a 0 → full-scale torque change, s "
                                   "(run time)", True, (0.001, 60.0)),
    "limits.ramp_down_time_s": _Spec(0.05, "time for a full-scale → 0 change, s (run time)",
                                     True, (0.001, 10.0)),
}

RUNTIME = frozenset(k for k, s in PARAMETERS.items() if s.runtime)


@dataclass(frozen=True)
class RuntimeLimits:
    torque_scale: float = 1.0
    ramp_up_time_s: float = 0.25
    ramp_down_time_s: float = 0.05


@dataclass(frozen=True)
class CanParams:
    enabled: bool
    interface: str
    channel: str
    bitrate: int
    map_path: Path
    dbc_path: Path | None
    fd: bool
    command_timeout_s: float
    wheel_states_from_can: bool


@dataclass(frozen=True)
class SuiteParams:
    """Everything a node of the suite needs, validated."""

    vehicle: VehicleParams
    terrain: TerrainSpec
    strategy: str
    control_rate_hz: float
    stale_wheel_periods: float
    stale_demand_s: float
    status_rate_hz: float
    diagnostics_rate_hz: float
    ignore_unknown_joints: bool
    frame_id: str
    autostart: bool
    can: CanParams
    limits: RuntimeLimits


def declare_parameters(node: Node, names: Sequence[str] | None = None) -> None:
    """Declare the suite's parameters (all of them, or ``names``) with descriptions."""
    for name in names if names is not None else PARAMETERS:
        spec = PARAMETERS[name]
        desc = ParameterDescriptor(description=spec.description)
        if spec.fp_range is not None:
            desc.floating_point_range = [FloatingPointRange(
                from_value=spec.fp_range[0], to_value=spec.fp_range[1], step=0.0)]
        if not node.has_parameter(name):
            node.declare_parameter(name, spec.default, desc)


def _get(values: dict[str, Any], name: str) -> Any:
    if name not in values:
        return PARAMETERS[name].default
    return values[name]


def _positive(values: dict[str, Any], name: str, hi: float = math.inf) -> float:
    val = _get(values, name)
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ConfigError(SOURCE, name, f"expected a number, got {val!r}")
    x = float(val)
    if not (math.isfinite(x) and 0.0 < x <= hi):
        raise ConfigError(SOURCE, name, f"must be > 0 and <= {hi:g}, got {x}")
    return x


def _string(values: dict[str, Any], name: str, allow_empty: bool = False) -> str:
    val = _get(values, name)
    if not isinstance(val, str) or (not val and not allow_empty):
        raise ConfigError(SOURCE, name, f"expected a non-empty string, got {val!r}")
    return val


def _bool(values: dict[str, Any], name: str) -> bool:
    val = _get(values, name)
    if not isinstance(val, bool):
        raise ConfigError(SOURCE, name, f"expected true or false, got {val!r}")
    return val


def validate_limits(values: dict[str, Any], base: RuntimeLimits | None = None) -> RuntimeLimits:
    """The ``limits.*`` entries of ``values`` over ``base``; ConfigError when out of range."""
    base = base or RuntimeLimits()
    out: dict[str, float] = {"torque_scale": base.torque_scale,
                             "ramp_up_time_s": base.ramp_up_time_s,
                             "ramp_down_time_s": base.ramp_down_time_s}
    for key in out:
        name = f"limits.{key}"
        if name not in values:
            continue
        val = values[name]
        if isinstance(val, bool) or not isinstance(val, (int, float)) \
                or not math.isfinite(float(val)):
            raise ConfigError(SOURCE, name, f"expected a finite number, got {val!r}")
        lo, hi = PARAMETERS[name].fp_range or (-math.inf, math.inf)
        if not lo <= float(val) <= hi:
            raise ConfigError(SOURCE, name, f"must be within [{lo:g}, {hi:g}], got {val}")
        out[key] = float(val)
    return RuntimeLimits(**out)


def validate(values: dict[str, Any]) -> SuiteParams:
    """Parameter values (name → python value) → SuiteParams, or ConfigError."""
    try:
        vehicle = load_vehicle(_string(values, "vehicle"))
    except ConfigError as exc:
        raise ConfigError(SOURCE, "vehicle", str(exc)) from exc
    surfaces_file = _string(values, "terrain.surfaces_file", allow_empty=True)
    try:
        surfaces = load_surfaces(surfaces_file or None)
    except ConfigError as exc:
        raise ConfigError(SOURCE, "terrain.surfaces_file", str(exc)) from exc
    wheels = [w for w in (_get(values, "terrain.wheels") or []) if w]
    grade = _get(values, "terrain.grade_percent")
    if isinstance(grade, bool) or not isinstance(grade, (int, float)):
        raise ConfigError(SOURCE, "terrain.grade_percent", f"expected a number, got {grade!r}")
    block: dict[str, Any] = {"grade_percent": float(grade)}
    if wheels:
        block["wheels"] = list(wheels)
        key = "terrain.wheels"
    else:
        block["surface"] = _string(values, "terrain.surface")
        key = "terrain.surface"
    try:
        terrain = terrain_from_dict(block, surfaces, vehicle.n_wheels, source=SOURCE,
                                    prefix="terrain")
    except ConfigError as exc:
        raise ConfigError(SOURCE, key, exc.reason) from exc
    strategy = _string(values, "strategy")
    if strategy not in STRATEGIES:
        raise ConfigError(SOURCE, "strategy", f"unknown strategy {strategy!r}; one of "
                          f"{list(STRATEGIES)}")
    rate = _positive(values, "control_rate_hz", hi=10000.0)
    status_rate = _get(values, "status_rate_hz")
    if isinstance(status_rate, bool) or not isinstance(status_rate, (int, float)) \
            or not (math.isfinite(float(status_rate)) and float(status_rate) >= 0.0):
        raise ConfigError(SOURCE, "status_rate_hz", f"must be >= 0, got {status_rate!r}")
    bitrate = _get(values, "can.bitrate")
    if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
        raise ConfigError(SOURCE, "can.bitrate", f"expected a positive integer, got {bitrate!r}")
    dbc = _string(values, "can.dbc", allow_empty=True)
    map_file = _string(values, "can.map", allow_empty=True)
    can = CanParams(enabled=_bool(values, "can.enabled"),
                    interface=_string(values, "can.interface"),
                    channel=_string(values, "can.channel"), bitrate=bitrate,
                    map_path=(Path(map_file) if map_file
                              else config_dir() / "can" / "wpm_driveline_map.yaml"),
                    dbc_path=Path(dbc) if dbc else None, fd=_bool(values, "can.fd"),
                    command_timeout_s=_positive(values, "can.command_timeout_s", hi=10.0),
                    wheel_states_from_can=_bool(values, "can.wheel_states_from_can"))
    if can.enabled and not can.map_path.is_file():
        raise ConfigError(SOURCE, "can.map", f"CAN map file not found: {can.map_path}")
    if can.enabled and can.dbc_path is not None and not can.dbc_path.is_file():
        raise ConfigError(SOURCE, "can.dbc", f"DBC file not found: {can.dbc_path}")
    if can.wheel_states_from_can and not can.enabled:
        raise ConfigError(SOURCE, "can.wheel_states_from_can", "needs can.enabled: true")
    return SuiteParams(
        vehicle=vehicle, terrain=terrain, strategy=strategy, control_rate_hz=rate,
        stale_wheel_periods=_positive(values, "stale_wheel_periods", hi=1000.0),
        stale_demand_s=_positive(values, "stale_demand_s", hi=60.0),
        status_rate_hz=float(status_rate),
        diagnostics_rate_hz=_positive(values, "diagnostics_rate_hz", hi=1000.0),
        ignore_unknown_joints=_bool(values, "ignore_unknown_joints"),
        frame_id=_string(values, "frame_id"), autostart=_bool(values, "autostart"),
        can=can, limits=validate_limits(values))


def read_parameters(node: Node, names: Sequence[str] | None = None) -> dict[str, Any]:
    """Current values of the declared suite parameters (name → python value)."""
    out: dict[str, Any] = {}
    for name in names if names is not None else PARAMETERS:
        if node.has_parameter(name):
            out[name] = node.get_parameter(name).value
    return out


class ParameterGuard:
    """The set-parameters callback: validates ``limits.*`` and hands them to ``apply``;
    refuses static parameters while ``is_configured()`` (they apply only at configure)."""

    def __init__(self, apply: Callable[[RuntimeLimits], None],
                 is_configured: Callable[[], bool]) -> None:
        self._apply = apply
        self._is_configured = is_configured
        self.limits = RuntimeLimits()

    def __call__(self, params: list[Parameter]) -> SetParametersResult:
        static = [p.name for p in params if p.name in PARAMETERS and p.name not in RUNTIME]
        if static and self._is_configured():
            return SetParametersResult(successful=False, reason=(
                f"{', '.join(static)} take effect only at configure: deactivate and clean "
                "up the node first"))
        runtime = {p.name: p.value for p in params if p.name in RUNTIME}
        if not runtime:
            return SetParametersResult(successful=True)
        try:
            limits = validate_limits(runtime, self.limits)
            if self._is_configured():
                self._apply(limits)
        except WpmError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.limits = limits
        return SetParametersResult(successful=True)
