"""``wpm allocate --problem FILE``: solve torque-allocation problems given as JSON.

FILE (``-`` for stdin) holds one JSON object, or JSON Lines with one problem per line.  Every
problem gets one JSON line on stdout: the result, or ``{"error": {"field", "message"}}`` for a
malformed problem, and the batch goes on.  The schema is documented in doc/allocation.md.
Exit status 0 when every problem was well formed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from ..allocation import Allocator, make_allocator
from ..core.types import AllocationProblem, AllocationResult

CLI_STRATEGIES = ("optimal", "equal_torque", "load_proportional", "locked")
_TOP_KEYS = {"speed_mps", "required_force_n", "yaw_moment_nm", "strategy", "wheels"}
_WHEEL_KEYS = {"name", "normal_load_n", "friction", "tire", "rolling_radius_m",
               "driveline_efficiency", "max_torque_nm", "y_m"}
#: no torque or power limit given: large finite stand-ins (the allocator wants numbers)
_UNLIMITED_TORQUE_NM = 1e8
_UNLIMITED_POWER_W = 1e9


class ProblemError(Exception):
    """A malformed problem: ``field`` is the JSON path of the offending entry."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class ParsedProblem:
    strategy: str
    names: tuple[str, ...]
    problem: AllocationProblem


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--problem", required=True, metavar="FILE",
                        help="JSON problem, or JSON Lines (one per line); '-' reads stdin")
    parser.add_argument("--warm", action="store_true",
                        help="keep the warm start between consecutive problems of the same "
                             "size and strategy (a time series); default: each one cold")
    parser.add_argument("--indent", type=int, default=None,
                        help="pretty-print with this indent (a single problem only)")


def _number(obj: dict[str, Any], key: str, path: str, *, required: bool = True,
            default: float | None = None) -> float:
    if key not in obj:
        if required:
            raise ProblemError(f"{path}{key}", "missing")
        assert default is not None
        return default
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProblemError(f"{path}{key}", f"expected a number, got {json.dumps(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise ProblemError(f"{path}{key}", f"must be finite, got {value}")
    return x


def _check(cond: bool, field: str, message: str) -> None:
    if not cond:
        raise ProblemError(field, message)


def _unknown(obj: dict[str, Any], allowed: set[str], path: str) -> None:
    extra = sorted(set(obj) - allowed)
    if extra:
        raise ProblemError(f"{path}{extra[0]}", "unknown key")


def parse_problem(obj: Any) -> ParsedProblem:
    """Validate one decoded JSON problem; raise ProblemError naming the first bad field."""
    _check(isinstance(obj, dict), "", "a problem must be a JSON object")
    _unknown(obj, _TOP_KEYS, "")
    speed = _number(obj, "speed_mps", "")
    _check(speed >= 0.0, "speed_mps", "must be ≥ 0")
    force = _number(obj, "required_force_n", "")
    yaw = _number(obj, "yaw_moment_nm", "", required=False, default=math.nan)
    strategy = obj.get("strategy", "optimal")
    _check(strategy in CLI_STRATEGIES, "strategy", f"must be one of {', '.join(CLI_STRATEGIES)}")
    wheels = obj.get("wheels")
    _check(isinstance(wheels, list) and len(wheels) > 0, "wheels",
           "must be a non-empty list of wheel objects")
    rows: list[dict[str, float]] = []
    names: list[str] = []
    for i, w in enumerate(wheels):
        p = f"wheels[{i}]."
        _check(isinstance(w, dict), f"wheels[{i}]", "must be an object")
        _unknown(w, _WHEEL_KEYS, p)
        name = w.get("name", f"wheel_{i}")
        _check(isinstance(name, str), f"{p}name", "must be a string")
        tyre = w.get("tire")
        _check(isinstance(tyre, dict), f"{p}tire", "missing or not an object {B, C, E}")
        _unknown(tyre, {"B", "C", "E"}, f"{p}tire.")
        row = {
            "load": _number(w, "normal_load_n", p),
            "mu": _number(w, "friction", p),
            "b": _number(tyre, "B", f"{p}tire."),
            "c": _number(tyre, "C", f"{p}tire."),
            "e": _number(tyre, "E", f"{p}tire."),
            "r": _number(w, "rolling_radius_m", p),
            "eta": _number(w, "driveline_efficiency", p),
            "tmax": _number(w, "max_torque_nm", p, required=False, default=_UNLIMITED_TORQUE_NM),
            "y": _number(w, "y_m", p, required=False, default=math.nan),
        }
        _check(row["load"] >= 0.0, f"{p}normal_load_n", "must be ≥ 0")
        _check(row["mu"] >= 0.0, f"{p}friction", "must be ≥ 0")
        _check(row["b"] > 0.0, f"{p}tire.B", "must be > 0")
        _check(1.0 < row["c"] < 2.5, f"{p}tire.C", "must be in (1, 2.5)")
        _check(row["e"] <= 1.0, f"{p}tire.E", "must be ≤ 1")
        _check(row["r"] > 0.0, f"{p}rolling_radius_m", "must be > 0")
        _check(0.0 < row["eta"] <= 1.0, f"{p}driveline_efficiency", "must be in (0, 1]")
        _check(row["tmax"] >= 0.0, f"{p}max_torque_nm", "must be ≥ 0")
        if not math.isnan(yaw):
            _check(not math.isnan(row["y"]), f"{p}y_m", "required when yaw_moment_nm is given")
        rows.append(row)
        names.append(name)

    def col(key: str) -> np.ndarray:
        return np.array([r[key] for r in rows], dtype=float)

    y = col("y")
    problem = AllocationProblem(
        speed_mps=speed, required_force_n=force, normal_load_n=col("load"),
        friction=col("mu"), tire_b=col("b"), tire_c=col("c"), tire_e=col("e"),
        rolling_radius_m=col("r"), efficiency_positive=col("eta"),
        efficiency_negative=col("eta"), max_torque_nm=col("tmax"),
        min_torque_nm=-col("tmax"), max_power_w=np.full(len(rows), _UNLIMITED_POWER_W),
        y_m=np.where(np.isnan(y), 0.0, y),
        yaw_moment_nm=None if math.isnan(yaw) else yaw)
    return ParsedProblem(strategy=str(strategy), names=tuple(names), problem=problem)


def _finite(x: float) -> float | None:
    """JSON has no NaN/inf: they become null."""
    return float(x) if math.isfinite(x) else None


def result_json(names: tuple[str, ...], res: AllocationResult) -> dict[str, Any]:
    return {
        "status": res.status.value,
        "wheels": [{"name": n, "torque_nm": _finite(res.torque_nm[i]),
                    "force_n": _finite(res.force_n[i]), "slip": _finite(res.slip[i])}
                   for i, n in enumerate(names)],
        "total_force_n": _finite(res.total_force_n),
        "yaw_moment_nm": _finite(res.yaw_moment_nm),
        "unallocated_force_n": _finite(res.unallocated_force_n),
        "loss_w": {"slip": _finite(res.slip_loss_w), "driveline": _finite(res.driveline_loss_w),
                   "total": _finite(res.total_loss_w)},
        "slip_efficiency": _finite(res.slip_efficiency),
        "driveline_efficiency": _finite(res.driveline_efficiency),
        "solve_time_us": _finite(res.solve_time_us),
        "iterations": int(res.iterations),
    }


def _documents(text: str) -> Iterator[tuple[int, str]]:
    """(line number, JSON text) of each problem: the whole text when it is one JSON value,
    else each non-blank line."""
    stripped = text.strip()
    if not stripped:
        return
    try:
        json.loads(stripped)
    except json.JSONDecodeError:
        pass
    else:
        yield 1, stripped
        return
    for lineno, line in enumerate(text.splitlines(), start=1):
        if line.strip():
            yield lineno, line


def solve_stream(text: str, out: TextIO, err: TextIO, *, warm: bool = False,
                 indent: int | None = None) -> int:
    """Solve every problem in ``text``; return the number of malformed ones."""
    allocators: dict[tuple[str, int], Allocator] = {}
    errors = 0
    for lineno, doc in _documents(text):
        try:
            try:
                obj = json.loads(doc)
            except json.JSONDecodeError as exc:
                raise ProblemError("", f"line {lineno}: invalid JSON: {exc.msg}") from exc
            parsed = parse_problem(obj)
        except ProblemError as exc:
            errors += 1
            out.write(json.dumps({"error": {"field": exc.field, "message": exc.message,
                                            "line": lineno}}) + "\n")
            continue
        key = (parsed.strategy, parsed.problem.n_wheels)
        alloc = allocators.get(key)
        if alloc is None:
            alloc = allocators[key] = make_allocator(parsed.strategy, parsed.problem.n_wheels)
        elif not warm:
            alloc.reset()
        res = alloc.allocate(parsed.problem)
        if res.message and res.status.value == "fallback":
            err.write(f"line {lineno}: {res.message}\n")
        out.write(json.dumps(result_json(parsed.names, res), indent=indent) + "\n")
    return errors


def run(args: argparse.Namespace) -> int:
    if args.problem == "-":
        text = sys.stdin.read()
    else:
        try:
            with open(args.problem, encoding="utf-8") as fh:
                text = fh.read()
        except OSError as exc:
            print(f"wpm allocate: cannot read {args.problem}: {exc.strerror}", file=sys.stderr)
            return 2
    errors = solve_stream(text, sys.stdout, sys.stderr, warm=args.warm, indent=args.indent)
    return 1 if errors else 0
