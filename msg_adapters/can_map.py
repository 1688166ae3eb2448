"""A YAML-configured mapping from DBC messages/signals to wheels and vehicle channels.

A user with their own DBC writes a YAML file instead of code (see ``config/can/*_map.yaml``
and ``doc/can.md``)::

    dbc: path/to/file.dbc          # relative to this YAML, or absolute
    wheel_names: [a1_left, a1_right, a2_left, a2_right]
    nominal_radius_m: 0.33         # turns linear wheel speeds (km/h, m/s) into rad/s
    wheel_speeds:
      - {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FL, wheel: a1_left, unit: km/h}
    wheel_torques:                 # one signal may cover several wheels (per-axle torque):
      - {message: VDM_Torque_Front, signal: VDM_OutputTorqueFront,
         wheels: [a1_left, a1_right], unit: N*m}    # split equally among them
    vehicle_speed: {message: SPEED, signal: SPEED, unit: km/h}
    accel_x: {message: KINEMATICS, signal: ACCEL_X, unit: m/s^2}
    yaw_rate: {message: KINEMATICS, signal: YAW_RATE, unit: deg/s, scale: -1.0}

Every binding may also carry ``scale``/``offset`` (applied to the DBC physical value before
the unit conversion: ``si = unit_factor * (scale * value + offset)``), ``min``/``max`` (SI
units; outside → the channel is NaN/None for that frame and counted) and ``fault_signal``
with optional ``ok_values`` (default ``[0]``): a value outside ``ok_values`` invalidates
the channel for that frame.

Decoding never raises on a bad frame: wrong length, undecodable payloads and malformed log
lines are counted in :attr:`CanMap.stats` and skipped.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import numpy.typing as npt
import yaml

from wheel_power_manager.errors import ConfigError

from .dbc import load_dbc

FloatArray = npt.NDArray[np.float64]

_KMH = 1.0 / 3.6
_MPH = 0.44704
#: unit → (kind, factor to SI); kind "linear" speeds are divided by the wheel radius
_SPEED_UNITS: dict[str, tuple[str, float]] = {
    "rad/s": ("angular", 1.0),
    "rpm": ("angular", 2.0 * math.pi / 60.0),
    "deg/s": ("angular", math.pi / 180.0),
    "km/h": ("linear", _KMH),
    "kph": ("linear", _KMH),
    "m/s": ("linear", 1.0),
    "mph": ("linear", _MPH),
}
_VEHICLE_SPEED_UNITS = {"m/s": 1.0, "km/h": _KMH, "kph": _KMH, "mph": _MPH}
_TORQUE_UNITS = {"n*m": 1.0, "nm": 1.0, "n.m": 1.0, "kn*m": 1000.0, "knm": 1000.0}
_ACCEL_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "g": 9.80665}
_RATE_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "deg/sec": math.pi / 180.0}
_TOP_KEYS = {
    "dbc", "wheel_names", "nominal_radius_m", "wheel_speeds", "wheel_torques",
    "vehicle_speed", "accel_x", "yaw_rate", "description", "codec",
}
_BINDING_KEYS = {
    "message", "signal", "wheel", "wheels", "unit", "scale", "offset", "min", "max",
    "fault_signal", "ok_values", "radius_m",
}


@dataclass(frozen=True)
class DecodedSignals:
    """What one CAN frame said, in SI units, in the map's wheel order.

    Per-wheel arrays are NaN where this frame carries nothing (or an invalid value) for that
    wheel; a vehicle channel is ``None`` when absent. ``t_s`` is the frame's timestamp, s.
    """

    t_s: float
    #: wheel angular speed, rad/s
    wheel_speed_radps: FloatArray
    #: wheel torque, N·m
    wheel_torque_nm: FloatArray
    vehicle_speed_mps: float | None = None
    accel_x_mps2: float | None = None
    yaw_rate_radps: float | None = None
    #: the DBC message the values came from
    message_name: str = ""


@dataclass
class DecodeStats:
    """Counters of what the decoder saw (mutable; read them for a summary or diagnostics)."""

    frames: int = 0
    decoded: int = 0
    #: frames whose ID the map does not use (normal on a shared bus)
    ignored: int = 0
    rejected: int = 0
    #: reason → count, e.g. ``"WHEEL_SPEEDS: wrong length 7"``
    reject_reasons: dict[str, int] = field(default_factory=dict)
    #: channel values outside min/max or flagged by a fault signal
    invalid_values: int = 0
    #: log lines the log reader could not parse
    malformed_lines: int = 0

    def reject(self, reason: str) -> None:
        self.rejected += 1
        self.reject_reasons[reason] = self.reject_reasons.get(reason, 0) + 1


@dataclass(frozen=True)
class _Binding:
    message: str
    signal: str
    #: wheel indices this value is written to (several = split equally, for per-axle torque)
    wheels: tuple[int, ...]
    factor: float
    scale: float
    offset: float
    lo: float
    hi: float
    fault_signal: str | None
    ok_values: tuple[float, ...]

    def value(self, decoded: Mapping[str, Any]) -> float | None:
        """SI value of this binding, or None when absent or invalid in this frame."""
        raw = decoded.get(self.signal)
        if raw is None or isinstance(raw, str):
            return None
        if self.fault_signal is not None:
            flag = decoded.get(self.fault_signal)
            if flag is None or isinstance(flag, str) or float(flag) not in self.ok_values:
                return math.nan
        si = self.factor * (self.scale * float(raw) + self.offset)
        if not math.isfinite(si) or si < self.lo or si > self.hi:
            return math.nan
        return si


class CanMap:
    """The loaded mapping; :meth:`decode` turns a ``can.Message`` into :class:`DecodedSignals`."""

    def __init__(
        self,
        db: cantools.database.can.Database,
        wheel_names: Sequence[str],
        speeds: Sequence[_Binding],
        torques: Sequence[_Binding],
        scalars: Mapping[str, _Binding],
        source: str = "<dict>",
        codec: Mapping[str, Any] | None = None,
    ) -> None:
        self.db = db
        self.wheel_names: tuple[str, ...] = tuple(wheel_names)
        self.source = source
        #: the optional ``codec:`` section, read by :mod:`msg_adapters.can_codec`
        self.codec_config: Mapping[str, Any] = dict(codec or {})
        self.stats = DecodeStats()
        self._by_id: dict[tuple[int, bool], Any] = {}
        self._speeds: dict[str, list[_Binding]] = {}
        self._torques: dict[str, list[_Binding]] = {}
        self._scalars: dict[str, list[tuple[str, _Binding]]] = {}
        for b in speeds:
            self._speeds.setdefault(b.message, []).append(b)
        for b in torques:
            self._torques.setdefault(b.message, []).append(b)
        for name, b in scalars.items():
            self._scalars.setdefault(b.message, []).append((name, b))
        for name in {*self._speeds, *self._torques, *self._scalars}:
            m = db.get_message_by_name(name)
            self._by_id[(m.frame_id, bool(m.is_extended_frame))] = m

    @property
    def n_wheels(self) -> int:
        return len(self.wheel_names)

    @property
    def frame_ids(self) -> tuple[int, ...]:
        """Arbitration IDs the map decodes (for receive filters)."""
        return tuple(sorted(fid for fid, _ in self._by_id))

    def reset_stats(self) -> None:
        self.stats = DecodeStats()

    def decode(self, msg: can.Message) -> DecodedSignals | None:
        """Decode one frame; None for frames the map does not use or cannot decode.

        Never raises on bad frame content: the reason is counted in :attr:`stats`.
        """
        self.stats.frames += 1
        if msg.is_error_frame or msg.is_remote_frame:
            self.stats.ignored += 1
            return None
        m = self._by_id.get((int(msg.arbitration_id), bool(msg.is_extended_id)))
        if m is None:
            self.stats.ignored += 1
            return None
        data = bytes(msg.data or b"")
        if len(data) != m.length:
            self.stats.reject(f"{m.name}: wrong length {len(data)}")
            return None
        try:
            values = m.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises DecodeError, ValueError, KeyError...
            self.stats.reject(f"{m.name}: undecodable ({type(exc).__name__})")
            return None
        n = self.n_wheels
        speed = np.full(n, np.nan)
        torque = np.full(n, np.nan)
        for b in self._speeds.get(m.name, ()):
            v = b.value(values)
            if v is not None:
                self._count_invalid(v)
                speed[list(b.wheels)] = v
        for b in self._torques.get(m.name, ()):
            v = b.value(values)
            if v is not None:
                self._count_invalid(v)
                torque[list(b.wheels)] = v / len(b.wheels)
        scal: dict[str, float | None] = {}
        for name, b in self._scalars.get(m.name, ()):
            v = b.value(values)
            if v is not None:
                self._count_invalid(v)
                scal[name] = v if math.isfinite(v) else None
        speed.setflags(write=False)
        torque.setflags(write=False)
        self.stats.decoded += 1
        return DecodedSignals(
            t_s=float(msg.timestamp),
            message_name=m.name,
            wheel_speed_radps=speed,
            wheel_torque_nm=torque,
            vehicle_speed_mps=scal.get("vehicle_speed"),
            accel_x_mps2=scal.get("accel_x"),
            yaw_rate_radps=scal.get("yaw_rate"),
        )

    def _count_invalid(self, v: float) -> None:
        if not math.isfinite(v):
            self.stats.invalid_values += 1


# --------------------------------------------------------------------------- loading


def load_can_map(path: str | Path, dbc_override: str | Path | None = None) -> CanMap:
    """Load a map YAML (and the DBC it names, or ``dbc_override``). Raises ConfigError."""
    p = Path(path)
    try:
        raw = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(str(p), "<file>", f"cannot read map: {exc}") from exc
    return can_map_from_dict(raw, source=str(p), base_dir=p.parent, dbc_override=dbc_override)


def can_map_from_dict(
    raw: Any,
    *,
    source: str = "<dict>",
    base_dir: Path | None = None,
    dbc_override: str | Path | None = None,
) -> CanMap:
    """Build a :class:`CanMap` from an already-parsed YAML mapping."""
    if not isinstance(raw, Mapping):
        raise ConfigError(source, "<root>", "expected a mapping")
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ConfigError(source, sorted(unknown)[0], "unknown key")
    if dbc_override is not None:
        dbc_path = Path(dbc_override)
    else:
        if not isinstance(raw.get("dbc"), str):
            raise ConfigError(source, "dbc", "a DBC path is required (or pass --dbc)")
        dbc_path = Path(raw["dbc"])
        if not dbc_path.is_absolute():
            dbc_path = (base_dir or Path.cwd()) / dbc_path
    if not dbc_path.is_file():
        raise ConfigError(source, "dbc", f"DBC file not found: {dbc_path}")
    db = load_dbc(dbc_path)

    names = raw.get("wheel_names")
    if (
        not isinstance(names, list)
        or not names
        or not all(isinstance(n, str) for n in names)
        or len(set(names)) != len(names)
    ):
        raise ConfigError(source, "wheel_names", "a non-empty list of distinct names")
    radius = raw.get("nominal_radius_m")
    if radius is not None and not (_is_num(radius) and 0.0 < float(radius) < 5.0):
        raise ConfigError(source, "nominal_radius_m", "must be a number in (0, 5) m")

    ctx = _Ctx(source, db, tuple(names), None if radius is None else float(radius))
    speeds = [ctx.binding(b, f"wheel_speeds[{i}]", "speed")
              for i, b in enumerate(_as_list(raw, "wheel_speeds", source))]
    torques = [ctx.binding(b, f"wheel_torques[{i}]", "torque")
               for i, b in enumerate(_as_list(raw, "wheel_torques", source))]
    scalars: dict[str, _Binding] = {}
    for key, kind in (("vehicle_speed", "vspeed"), ("accel_x", "accel"), ("yaw_rate", "rate")):
        if raw.get(key) is not None:
            scalars[key] = ctx.binding(raw[key], key, kind)
    if not speeds and not torques and not scalars:
        raise ConfigError(source, "<root>", "the map binds no signal")
    codec = raw.get("codec")
    if codec is not None and not isinstance(codec, Mapping):
        raise ConfigError(source, "codec", "expected a mapping")
    return CanMap(db, names, speeds, torques, scalars, source=source, codec=codec)


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(float(v))


def _as_list(raw: Mapping[str, Any], key: str, source: str) -> list[Any]:
    v = raw.get(key)
    if v is None:
        return []
    if not isinstance(v, list):
        raise ConfigError(source, key, "expected a list")
    return v


@dataclass(frozen=True)
class _Ctx:
    source: str
    db: Any
    wheel_names: tuple[str, ...]
    radius_m: float | None

    def binding(self, b: Any, key: str, kind: str) -> _Binding:
        src = self.source
        if not isinstance(b, Mapping):
            raise ConfigError(src, key, "expected a mapping")
        unknown = set(b) - _BINDING_KEYS
        if unknown:
            raise ConfigError(src, f"{key}.{sorted(unknown)[0]}", "unknown key")
        msg_name, sig_name = b.get("message"), b.get("signal")
        try:
            m = self.db.get_message_by_name(msg_name)
        except KeyError:
            raise ConfigError(src, f"{key}.message", f"no message {msg_name!r} in DBC") from None
        sig_names = {s.name for s in m.signals}
        if sig_name not in sig_names:
            raise ConfigError(src, f"{key}.signal", f"no signal {sig_name!r} in {msg_name}")
        fault = b.get("fault_signal")
        if fault is not None and fault not in sig_names:
            raise ConfigError(src, f"{key}.fault_signal", f"no signal {fault!r} in {msg_name}")
        ok_values = b.get("ok_values", [0])
        if not isinstance(ok_values, list) or not all(_is_num(v) for v in ok_values):
            raise ConfigError(src, f"{key}.ok_values", "a list of numbers")
        for k in ("scale", "offset", "min", "max", "radius_m"):
            if k in b and not _is_num(b[k]):
                raise ConfigError(src, f"{key}.{k}", "must be a finite number")
        unit = str(b.get("unit", "")).strip().lower().replace(" ", "")
        factor = self._factor(kind, unit, b, key)
        wheels = self._wheels(b, key, kind)
        return _Binding(
            message=m.name, signal=str(sig_name), wheels=wheels, factor=factor,
            scale=float(b.get("scale", 1.0)), offset=float(b.get("offset", 0.0)),
            lo=float(b.get("min", -math.inf)), hi=float(b.get("max", math.inf)),
            fault_signal=fault, ok_values=tuple(float(v) for v in ok_values),
        )

    def _factor(self, kind: str, unit: str, b: Mapping[str, Any], key: str) -> float:
        tables: dict[str, Mapping[str, Any]] = {
            "torque": _TORQUE_UNITS, "vspeed": _VEHICLE_SPEED_UNITS,
            "accel": _ACCEL_UNITS, "rate": _RATE_UNITS, "speed": _SPEED_UNITS,
        }
        table = tables[kind]
        if unit not in table:
            raise ConfigError(self.source, f"{key}.unit",
                              f"unit {unit!r} not one of {sorted(table)}")
        if kind != "speed":
            return float(table[unit])
        sort, f = _SPEED_UNITS[unit]
        if sort == "angular":
            return f
        radius = b.get("radius_m", self.radius_m)
        if radius is None or float(radius) <= 0.0:
            raise ConfigError(self.source, f"{key}.unit",
                              "a linear wheel speed needs nominal_radius_m (or radius_m)")
        return f / float(radius)

    def _wheels(self, b: Mapping[str, Any], key: str, kind: str) -> tuple[int, ...]:
        if kind not in ("speed", "torque"):
            if "wheel" in b or "wheels" in b:
                raise ConfigError(self.source, key, "a vehicle channel takes no wheel")
            return ()
        names = [b["wheel"]] if "wheel" in b else b.get("wheels")
        if not isinstance(names, list) or not names:
            raise ConfigError(self.source, key, "give 'wheel' or a non-empty 'wheels' list")
        out = []
        for n in names:
            if n not in self.wheel_names:
                raise ConfigError(self.source, f"{key}.wheel", f"unknown wheel {n!r}")
            out.append(self.wheel_names.index(n))
        return tuple(out)


# Log reading lives in can_log.py; imported here for callers of the one-module API.
from .can_log import iter_decoded_log, iter_log_messages  # noqa: E402

__all__ = ["CanMap", "DecodeStats", "DecodedSignals", "can_map_from_dict", "iter_decoded_log",
           "iter_log_messages", "load_can_map", "load_dbc"]
