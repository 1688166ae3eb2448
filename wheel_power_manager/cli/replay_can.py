"""``wpm replay-can LOG --map MAP.yaml [--dbc DBC] [--csv OUT] [--e2e]``: decode a CAN log
(candump -L .log, .asc, .blf) through the same DBC map the suite uses, print a summary."""

from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from msg_adapters.can_map import CanMap, DecodedSignals, iter_log_messages, load_can_map

from ..config import config_dir
from ..errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="CAN log: candump -L (.log), Vector .asc or .blf")
    parser.add_argument("--map", required=True, dest="map_path",
                        help="map YAML path, or a shipped name under config/can/ "
                             "(rav4_wheel_speeds_map, rivian_axle_torque_map, ...)")
    parser.add_argument("--dbc", help="DBC file (overrides the one the map names)")
    parser.add_argument("--csv", help="write one row per decoded frame to this CSV file")
    parser.add_argument("--e2e", action="store_true",
                        help="check CRC/alive counter of frames the map's codec section "
                             "protects (driveline DBC) and reject the ones that fail")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def resolve_map(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.is_file():
        return p
    shipped = config_dir() / "can" / (name_or_path if name_or_path.endswith(".yaml")
                                      else f"{name_or_path}.yaml")
    if shipped.is_file():
        return shipped
    raise ConfigError(name_or_path, "--map", "no such file or shipped CAN map")


@dataclass
class _Channel:
    n: int = 0
    invalid: int = 0
    total: float = 0.0
    lo: float = math.inf
    hi: float = -math.inf
    t_first: float = math.nan
    t_last: float = math.nan

    def add(self, t_s: float, v: float | None) -> None:
        if v is None:
            return
        if not math.isfinite(v):
            self.invalid += 1
            return
        self.n += 1
        self.total += v
        self.lo, self.hi = min(self.lo, v), max(self.hi, v)
        self.t_first = t_s if math.isnan(self.t_first) else self.t_first
        self.t_last = t_s

    def summary(self) -> dict[str, Any]:
        span = self.t_last - self.t_first
        return {"samples": self.n, "invalid": self.invalid,
                "min": self.lo if self.n else None, "mean": self.total / self.n if self.n else None,
                "max": self.hi if self.n else None,
                "rate_hz": (self.n - 1) / span if self.n > 1 and span > 0 else None}


def _columns(cm: CanMap) -> list[str]:
    return (["t_s", "message"] + [f"speed_{w}_radps" for w in cm.wheel_names]
            + [f"torque_{w}_nm" for w in cm.wheel_names]
            + ["vehicle_speed_mps", "accel_x_mps2", "yaw_rate_radps"])


def _row(d: DecodedSignals) -> list[str]:
    def f(v: float | None) -> str:
        return "" if v is None or not math.isfinite(v) else f"{v:.6g}"
    return ([f"{d.t_s:.6f}", d.message_name] + [f(float(v)) for v in d.wheel_speed_radps]
            + [f(float(v)) for v in d.wheel_torque_nm]
            + [f(d.vehicle_speed_mps), f(d.accel_x_mps2), f(d.yaw_rate_radps)])


def replay(log: Path, cm: CanMap, *, e2e: bool = False, csv_out: TextIO | None = None
           ) -> dict[str, Any]:
    """Decode ``log`` through ``cm``; return the summary (and write CSV rows if asked)."""
    codec = None
    if e2e:
        from msg_adapters.can_codec import DrivelineCodec
        codec = DrivelineCodec(cm)
    channels: dict[str, _Channel] = {}
    for w in cm.wheel_names:
        channels[f"speed_{w}_radps"] = _Channel()
        channels[f"torque_{w}_nm"] = _Channel()
    for k in ("vehicle_speed_mps", "accel_x_mps2", "yaw_rate_radps"):
        channels[k] = _Channel()
    writer = csv.writer(csv_out) if csv_out is not None else None
    if writer is not None:
        writer.writerow(_columns(cm))
    e2e_rejected: dict[str, int] = {}
    t0 = t1 = math.nan
    for msg in iter_log_messages(log, cm.stats):
        t0 = msg.timestamp if math.isnan(t0) else t0
        t1 = msg.timestamp
        if codec is not None and codec.decode(msg, msg.timestamp) is None \
                and codec.last_rejected is not None:
            fid, status = codec.last_rejected
            codec.last_rejected = None
            cm.stats.frames += 1
            cm.stats.reject(f"0x{fid:03X}: e2e {status.value}")
            e2e_rejected[status.value] = e2e_rejected.get(status.value, 0) + 1
            continue
        d = cm.decode(msg)
        if d is None:
            continue
        for i, w in enumerate(cm.wheel_names):
            channels[f"speed_{w}_radps"].add(d.t_s, _opt(d.wheel_speed_radps[i]))
            channels[f"torque_{w}_nm"].add(d.t_s, _opt(d.wheel_torque_nm[i]))
        channels["vehicle_speed_mps"].add(d.t_s, d.vehicle_speed_mps)
        channels["accel_x_mps2"].add(d.t_s, d.accel_x_mps2)
        channels["yaw_rate_radps"].add(d.t_s, d.yaw_rate_radps)
        if writer is not None:
            writer.writerow(_row(d))
    st = cm.stats
    return {
        "log": str(log), "dbc_map": cm.source, "frames": st.frames, "decoded": st.decoded,
        "ignored": st.ignored, "rejected": st.rejected, "reject_reasons": st.reject_reasons,
        "e2e_rejected": e2e_rejected, "malformed_lines": st.malformed_lines,
        "invalid_values": st.invalid_values,
        "duration_s": t1 - t0 if not math.isnan(t0) else 0.0,
        "channels": {k: c.summary() for k, c in channels.items() if c.n or c.invalid},
    }


def _opt(v: Any) -> float | None:
    f = float(v)
    return None if math.isnan(f) else f


def run(args: argparse.Namespace) -> int:
    cm = load_can_map(resolve_map(args.map_path), dbc_override=args.dbc)
    log = Path(args.log)
    if args.csv:
        with open(args.csv, "w", newline="", encoding="utf-8") as fh:
            summary = replay(log, cm, e2e=args.e2e, csv_out=fh)
    else:
        summary = replay(log, cm, e2e=args.e2e)
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        _print(summary)
    if summary["decoded"] == 0:
        print("no frame of the log matched the map", flush=True)
        return 1
    return 0


def _print(s: dict[str, Any]) -> None:
    print(f"{s['log']}: {s['frames']} frames over {s['duration_s']:.1f} s "
          f"(map {s['dbc_map']})")
    print(f"  decoded {s['decoded']}, ignored (IDs not in the map) {s['ignored']}, "
          f"rejected {s['rejected']}, malformed lines {s['malformed_lines']}, "
          f"invalid values {s['invalid_values']}")
    for reason, n in sorted(s["reject_reasons"].items()):
        print(f"    rejected {n:6d}  {reason}")
    print(f"  {'channel':<26} {'samples':>8} {'invalid':>7} {'min':>10} {'mean':>10} "
          f"{'max':>10} {'rate_Hz':>8}")
    for name, c in s["channels"].items():
        def g(v: float | None) -> str:
            return f"{v:10.3f}" if v is not None else f"{'-':>10}"
        rate = f"{c['rate_hz']:8.1f}" if c["rate_hz"] is not None else f"{'-':>8}"
        print(f"  {name:<26} {c['samples']:8d} {c['invalid']:7d} {g(c['min'])} {g(c['mean'])} "
              f"{g(c['max'])} {rate}")
