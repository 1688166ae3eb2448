"""Reproduction of the paper's Fig. 4 claim, and where the gain comes from.

Runs ``paper_fig4`` with the optimal split and several mechanical drivelines, on the
nominal vehicle and on variants with tyre-radius, load-dependent-radius, load and surface
differences, and tabulates the gain of the optimal split per variant.  Run it with
``python -m wheel_power_manager.sim.reproduction [--controller truth|pipeline]
[--duration S] [--markdown]``; doc/simulator.md quotes its output.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config import load_surfaces
from ..core.terrain import TerrainSpec
from .metrics import RunSummary, gain, summarize
from .runner import run
from .scenario import Scenario, load_scenario
from .terrain import TerrainSegment


@dataclass(frozen=True)
class Variant:
    key: str
    description: str
    build: Callable[[Scenario], Scenario]
    mechanical: tuple[str, ...]


def _with_surfaces(sc: Scenario, names: list[str]) -> Scenario:
    s = load_surfaces()
    t = sc.terrain
    spec = TerrainSpec(surfaces=tuple(s[n] for n in names),
                       friction_variation=t.friction_variation,
                       rolling_resistance_variation=t.rolling_resistance_variation,
                       grade_rad=t.grade_rad, roughness_class=t.roughness_class)
    return sc.with_changes(terrain=spec, segments=(TerrainSegment(0.0, spec),))


def _radius(dev: list[float]) -> Callable[[Scenario], Scenario]:
    return lambda sc: sc.with_changes(radius_scale=1.0 + np.asarray(dev, dtype=float))


ALL_MECH = ("standard", "open", "locked_axles", "locked")
VARIANTS: tuple[Variant, ...] = (
    Variant("nominal", "equal tyres, uniform concrete (the paper's case as far as given)",
            lambda sc: sc, ALL_MECH),
    Variant("radius_axle1_+2%", "axle 1 tyres 2 % larger (new fronts, worn rears)",
            _radius([0.02, 0.02, 0, 0, 0, 0, 0, 0]), ALL_MECH),
    Variant("radius_wheel_+2%", "one tyre (a1_left) 2 % larger (under-inflated neighbours)",
            _radius([0.02, 0, 0, 0, 0, 0, 0, 0]), ALL_MECH),
    Variant("radius_rear_-1%", "axles 3–4 tyres 1 % smaller",
            _radius([0, 0, 0, 0, -0.01, -0.01, -0.01, -0.01]), ALL_MECH),
    Variant("radius_load", "rolling radius falls with load, 3e-7 m/N (front 28 kN, rear 10 kN)",
            lambda sc: sc.with_changes(radius_load_sensitivity_mpn=3e-7), ALL_MECH),
    Variant("axles_wet_dry", "axles 1–2 on wet asphalt, 3–4 on concrete",
            lambda sc: _with_surfaces(sc, ["wet_asphalt"] * 4 + ["concrete"] * 4), ALL_MECH),
    Variant("left_right_gravel", "left wheels on concrete, right wheels on gravel",
            lambda sc: _with_surfaces(sc, ["concrete", "gravel"] * 4), ALL_MECH),
)


@dataclass(frozen=True)
class Row:
    variant: str
    description: str
    optimal: RunSummary
    reference: RunSummary
    running_gear_gain_pct: float
    overall_gain_pct: float
    consumption_saving_pct: float


def reproduce(controller: str = "truth", duration_s: float | None = None,
              variants: tuple[Variant, ...] = VARIANTS,
              log: Callable[[str], None] | None = None) -> list[Row]:
    """Every variant: the optimal split against each of its mechanical drivelines."""
    base = load_scenario("paper_fig4")
    rows: list[Row] = []
    for var in variants:
        sc = var.build(base)
        t0 = time.perf_counter()
        opt = summarize(run(sc, "optimal", duration_s=duration_s, controller=controller),
                        sc.vehicle)
        for mech in var.mechanical:
            ref = summarize(run(sc, mech, duration_s=duration_s), sc.vehicle)
            g = gain(opt, ref)
            rows.append(Row(var.key, var.description, opt, ref, g.running_gear_pct,
                            g.overall_pct, g.consumption_saving_pct))
        if log is not None:
            log(f"{var.key}: {time.perf_counter() - t0:.0f} s")
    return rows


def format_table(rows: list[Row], markdown: bool = False) -> str:
    head = ["variant", "reference driveline", "η_rg opt", "η_rg ref", "η_δ opt", "η_δ ref",
            "η_M ref",
            "circulating kJ", "gain η_rg %", "gain η_tr %", "fuel saved %"]
    lines = []
    if markdown:
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
    else:
        lines.append(f"{head[0]:<20} {head[1]:<30} " + " ".join(f"{h:>13}" for h in head[2:]))
    for r in rows:
        vals = [r.variant, r.reference.driveline, f"{r.optimal.running_gear_efficiency:.4f}",
                f"{r.reference.running_gear_efficiency:.4f}",
                f"{r.optimal.slip_efficiency:.4f}", f"{r.reference.slip_efficiency:.4f}",
                f"{r.reference.driveline_efficiency:.4f}",
                f"{r.reference.circulating_kj:.1f}", f"{r.running_gear_gain_pct:+.2f}",
                f"{r.overall_gain_pct:+.2f}", f"{r.consumption_saving_pct:+.2f}"]
        if markdown:
            lines.append("| " + " | ".join(vals) + " |")
        else:
            lines.append(f"{vals[0]:<20} {vals[1]:<30} " + " ".join(f"{v:>13}" for v in vals[2:]))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", choices=("truth", "pipeline"), default="truth")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--only", action="append", help="variant key(s) to run")
    args = ap.parse_args(argv)
    chosen = tuple(v for v in VARIANTS if not args.only or v.key in args.only)
    rows = reproduce(args.controller, args.duration, chosen,
                     log=lambda m: print(m, file=sys.stderr, flush=True))
    print(format_table(rows, args.markdown))
    return 0


if __name__ == "__main__":
    sys.exit(main())
