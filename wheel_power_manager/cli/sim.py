"""``wpm sim SCENARIO``: run a closed-loop scenario and compare drivelines.

By default the optimal split (the product's pipeline on the mechatronic driveline) and the
scenario's standard mechanical driveline are run and compared; ``--driveline`` runs one.
Writes a CSV per run and a PNG report into ``--out``, prints a summary table (``--json``:
the same as JSON, keys in doc/simulator.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..sim.metrics import RunSummary, gain, summarize
from ..sim.report import write_csv, write_png
from ..sim.runner import MECHANICAL_PRESETS, MECHATRONIC_STRATEGIES, RunRecord
from ..sim.runner import run as run_scenario
from ..sim.scenario import load_scenario, shipped_scenarios

DRIVELINES = (*MECHATRONIC_STRATEGIES, "standard", *MECHANICAL_PRESETS)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a shipped scenario name ("
                        + ", ".join(shipped_scenarios()) + ") or a scenario YAML path")
    parser.add_argument("--driveline", choices=DRIVELINES, action="append",
                        help="run only this driveline (repeat to run several; default: "
                        "optimal and standard, compared)")
    parser.add_argument("--out", type=Path, default=None,
                        help="directory for the CSV time series and the PNG report")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds (default: the scenario's duration_s)")
    parser.add_argument("--controller", choices=("pipeline", "truth"), default="pipeline",
                        help="mechatronic controller: the product's pipeline (default) or "
                        "the allocator fed with the plant's true state")


class _Progress:
    """A single progress line on stderr for runs that take more than a couple of seconds."""

    def __init__(self, label: str, duration_s: float) -> None:
        self.label = label
        self.duration_s = duration_s
        self.t0 = time.perf_counter()
        self.shown = False

    def __call__(self, fraction: float) -> None:
        elapsed = time.perf_counter() - self.t0
        if elapsed < 2.0 and not self.shown:
            return
        self.shown = True
        eta = elapsed / max(fraction, 1e-9) * (1.0 - fraction)
        print(f"\r{self.label}: {fraction * self.duration_s:6.1f}/{self.duration_s:.1f} s "
              f"simulated, {elapsed:5.1f} s elapsed, ~{eta:4.0f} s left", end="",
              file=sys.stderr, flush=True)

    def done(self) -> None:
        if self.shown:
            print(file=sys.stderr, flush=True)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _summary_json(s: RunSummary) -> dict[str, Any]:
    return {k: (_finite(v) if isinstance(v, float) else v) for k, v in asdict(s).items()}


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    drivelines = args.driveline or ["optimal", "standard"]
    duration = scenario.duration_s if args.duration is None else args.duration
    records: list[RunRecord] = []
    summaries: list[RunSummary] = []
    for dl in drivelines:
        prog = _Progress(f"{scenario.name} [{dl}]", duration)
        rec = run_one(scenario, dl, duration, args.controller, prog)
        prog.done()
        records.append(rec)
        summaries.append(summarize(rec, scenario.vehicle))
    if args.out is not None:
        out: Path = args.out
        out.mkdir(parents=True, exist_ok=True)
        for rec, dl in zip(records, drivelines, strict=True):
            write_csv(rec, scenario.vehicle, out / f"{scenario.name}_{dl}.csv")
        write_png(records, scenario.vehicle, out / f"{scenario.name}.png",
                  title=f"{scenario.name}: {scenario.description}")
    opt = next((s for s in summaries if s.driveline == "optimal"), None)
    gains = [gain(opt, s) for s in summaries if opt is not None and s is not opt]
    if args.json:
        print(json.dumps({
            "scenario": scenario.name, "duration_s": duration, "controller": args.controller,
            "runs": [_summary_json(s) for s in summaries],
            "gains": [{k: (_finite(v) if isinstance(v, float) else v)
                       for k, v in asdict(g).items()} for g in gains],
            "outputs": str(args.out) if args.out is not None else None,
        }, indent=2))
        return 0
    unit = summaries[0].consumption_unit
    print(f"{scenario.name}: {scenario.description} ({duration:.1f} s, seed {scenario.seed})")
    print(f"{'driveline':<34} {'η_rg':>7} {'η_δ':>7} {'η_f':>7} {'η_M':>7} {'η_tr':>7} "
          f"{unit:>8} {'circ kJ':>8} {'min p_μ':>8} {'resid':>9}")
    for s in summaries:
        print(f"{s.driveline:<34} {s.running_gear_efficiency:7.4f} {s.slip_efficiency:7.4f} "
              f"{s.rolling_efficiency:7.4f} {s.driveline_efficiency:7.4f} "
              f"{s.overall_efficiency:7.4f} {s.consumption_per_km:8.1f} {s.circulating_kj:8.1f} "
              f"{s.min_p_mu:8.3f} {s.energy_residual_rel:9.1e}")
    for g in gains:
        print(f"optimal vs {g.reference}: running-gear {g.running_gear_pct:+.2f} %, "
              f"overall {g.overall_pct:+.2f} %, consumption {g.consumption_saving_pct:+.2f} % "
              "saved")
    if args.out is not None:
        print(f"wrote {args.out}/{scenario.name}.png and {len(records)} CSV file(s)")
    return 0


def run_one(scenario: Any, driveline: str, duration: float, controller: str,
            progress: _Progress | None = None) -> RunRecord:
    return run_scenario(scenario, driveline, duration_s=duration, controller=controller,
               progress=progress, wall_clock=time.perf_counter)
