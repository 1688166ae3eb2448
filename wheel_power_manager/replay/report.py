"""The replay report: a printed table, CSV files and PNG plots.

- energy per km and efficiencies with the recorded torques (when the bag has them), with the
  optimal split and with the baselines, and the saving of the optimal split;
- wheel slips (largest, mean, time above the slip-event threshold);
- mobility events (intervals near the limit of mobility, eq. 24–26).

The per-cycle log (:mod:`.cyclelog`) is streamed to ``cycles.csv`` and the plot series is
decimated as it grows, so an hour-long bag costs no more memory than a minute.  Reports of
several bags merge (:func:`merge_reports`) by adding their totals.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core.vehicle import EnergySource, VehicleParams
from .cyclelog import CycleLog as CycleLog
from .cyclelog import SeriesBuffer as SeriesBuffer
from .engine import RECORDED, EngineSummary
from .metrics import EnergyTotals as EnergyTotals
from .metrics import MobilityEvent, SlipSummary


@dataclass(frozen=True)
class ReplayReport:
    """Everything the table, the CSV files and a merged report need (picklable)."""

    name: str
    vehicle: str
    energy: EnergySource
    strategy: str
    demand_source: str
    cycles: int
    duration_s: float
    totals: Mapping[str, EnergyTotals]
    slips: SlipSummary
    mobility_events: tuple[MobilityEvent, ...]
    mobility_event_count: int
    notes: tuple[str, ...] = ()
    stopped_early: str = ""
    files: tuple[str, ...] = field(default=())

    @property
    def unit(self) -> str:
        return "g/km" if self.energy.kind == "fuel" else "Wh/km"

    def consumption(self, strategy: str) -> float:
        t = self.totals.get(strategy)
        return t.consumption_per_km(self.energy) if t is not None else math.nan

    def saving_vs(self, baseline: str, strategy: str = "optimal") -> float:
        """Relative saving of ``strategy`` against ``baseline`` in source energy per unit of
        traction work (0.05 = 5 % less energy for the same traction)."""
        tb, ts = self.totals.get(baseline), self.totals.get(strategy)
        if tb is None or ts is None:
            return math.nan
        b, s = tb.source_per_traction, ts.source_per_traction
        return (b - s) / b if b > 0 and math.isfinite(s) else math.nan


def report_from_engine(name: str, vehicle: VehicleParams, s: EngineSummary,
                       notes: Sequence[str] = (), stopped_early: str = "") -> ReplayReport:
    span = s.last_t_s - s.first_t_s if s.cycles else 0.0
    # Event times from the start of the replay: bag clocks are epoch or boot times.
    t0 = s.first_t_s if s.cycles else 0.0
    events = tuple(replace(e, start_s=e.start_s - t0, end_s=e.end_s - t0)
                   for e in s.mobility_events)
    return ReplayReport(name=name, vehicle=vehicle.name, energy=vehicle.energy,
                        strategy=s.strategy, demand_source=s.demand_source, cycles=s.cycles,
                        duration_s=span, totals=dict(s.totals), slips=s.slips,
                        mobility_events=events,
                        mobility_event_count=s.mobility_event_count,
                        notes=tuple(notes) + s.notes, stopped_early=stopped_early)


def merge_reports(reports: Sequence[ReplayReport], name: str = "merged") -> ReplayReport:
    """One report over several bags: totals add, events and notes are concatenated."""
    if not reports:
        raise ValueError("nothing to merge")
    first = reports[0]
    totals: dict[str, EnergyTotals] = {}
    for r in reports:
        if r.vehicle != first.vehicle:
            raise ValueError(f"cannot merge reports of {first.vehicle} and {r.vehicle}")
        for k, t in r.totals.items():
            totals[k] = totals[k] + t if k in totals else t
    slips = first.slips
    for r in reports[1:]:
        slips = slips + r.slips
    events = tuple(e if e.source else MobilityEvent(e.start_s, e.end_s, e.min_p_x, e.min_p_mu,
                                                    e.max_unallocated_force_n, r.name)
                   for r in reports for e in r.mobility_events)
    notes = tuple(f"{r.name}: {n}" for r in reports for n in r.notes)
    stopped = "; ".join(f"{r.name}: {r.stopped_early}" for r in reports if r.stopped_early)
    return ReplayReport(name=name, vehicle=first.vehicle, energy=first.energy,
                        strategy=first.strategy, demand_source=first.demand_source,
                        cycles=sum(r.cycles for r in reports),
                        duration_s=sum(r.duration_s for r in reports), totals=totals,
                        slips=slips, mobility_events=events,
                        mobility_event_count=sum(r.mobility_event_count for r in reports),
                        notes=notes, stopped_early=stopped)


def _ordered(r: ReplayReport) -> list[str]:
    order = [k for k in (RECORDED, r.strategy, "optimal") if k in r.totals]
    order += [k for k in r.totals if k not in order]
    return list(dict.fromkeys(order))


def _f(x: float, fmt: str = ".1f") -> str:
    return format(x, fmt) if math.isfinite(x) else "-"


def format_table(r: ReplayReport) -> str:
    """The printed report (plain text, fixed width)."""
    lines = [f"replay of {r.name}: {r.duration_s:.1f} s, {r.cycles} cycles, vehicle "
             f"{r.vehicle}, demand from {r.demand_source}"]
    if r.stopped_early:
        lines.append(f"STOPPED EARLY: {r.stopped_early}")
    base = next((k for k in r.totals if k not in (RECORDED, "optimal")), None)
    ref = RECORDED if RECORDED in r.totals else base
    lines.append(f"{'strategy':<18}{'km':>8}{r.unit:>10}{'vs ' + (ref or '-'):>16}"
                 f"{'eta_rg':>8}{'eta_slip':>9}{'eta_drl':>8}{'unmet_kJ':>9}{'sat':>6}"
                 f"{'fallb':>6}{'safe':>6}")
    for k in _ordered(r):
        t = r.totals[k]
        mark = " *" if k == r.strategy else ""
        rel = r.saving_vs(ref, k) if ref is not None and k != ref else math.nan
        rel_s = f"{-rel * 100:+.1f} %" if math.isfinite(rel) else "-"
        lines.append(f"{k + mark:<18}{t.distance_km:8.3f}{_f(r.consumption(k)):>10}"
                     f"{rel_s:>16}{_f(t.running_gear_efficiency, '.3f'):>8}"
                     f"{_f(t.slip_efficiency, '.3f'):>9}{_f(t.driveline_efficiency, '.3f'):>8}"
                     f"{t.unmet_j / 1000:9.1f}{t.saturated_cycles:6d}{t.fallback_cycles:6d}"
                     f"{t.safe_state_cycles:6d}")
    lines.append("(* = strategy whose commands were recorded; vs = change in source energy per "
                 "unit of traction work, the split's cost; eta_rg = useful traction / wheel "
                 "input energy; unmet = demanded traction not delivered: open loop, less "
                 "delivered also costs less per km)")
    s = r.slips
    lines.append(f"{'wheel':<12}{'max|s|':>8}{'mean|s|':>9}{'t>0.2 s':>9}{'events':>8}")
    for i, w in enumerate(s.wheel_names):
        mean = s.mean_abs_slip[i] if i < len(s.mean_abs_slip) else math.nan
        lines.append(f"{w:<12}{s.max_abs_slip[i]:8.3f}{_f(mean, '.3f'):>9}"
                     f"{s.time_over_s[i]:9.2f}{s.events[i]:8d}")
    lines.append(f"mobility events: {r.mobility_event_count}")
    for e in r.mobility_events[:10]:
        src = f" [{e.source}]" if e.source else ""
        lines.append(f"  {e.start_s:.2f} s for {e.duration_s:.2f} s: min p_x "
                     f"{_f(e.min_p_x, '.3f')}, min p_mu {_f(e.min_p_mu, '.3f')}, unallocated "
                     f"{e.max_unallocated_force_n:.0f} N{src}")
    if r.notes:
        lines.append("notes:")
        lines += [f"  - {n}" for n in r.notes]
    return "\n".join(lines)


# --------------------------------------------------------------------------- CSV files


def write_summary_csv(r: ReplayReport, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "summary.csv", out_dir / "wheels.csv", out_dir / "mobility_events.csv"]
    with paths[0].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["strategy", "recorded_commands", "distance_km", "duration_s",
                    f"consumption_{r.unit.replace('/', '_per_')}", "source_energy_j",
                    "wheel_input_j", "output_j", "slip_loss_j", "driveline_loss_j",
                    "running_gear_efficiency", "slip_efficiency", "driveline_efficiency",
                    "source_per_traction", "unmet_traction_j", "cycles", "saturated_cycles",
                    "fallback_cycles", "safe_state_cycles"])
        for k in _ordered(r):
            t = r.totals[k]
            w.writerow([k, int(k == r.strategy), f"{t.distance_km:.6f}", f"{t.duration_s:.3f}",
                        f"{r.consumption(k):.6g}", f"{t.source_j:.6g}", f"{t.wheel_input_j:.6g}",
                        f"{t.output_j:.6g}", f"{t.slip_loss_j:.6g}", f"{t.driveline_loss_j:.6g}",
                        f"{t.running_gear_efficiency:.6g}", f"{t.slip_efficiency:.6g}",
                        f"{t.driveline_efficiency:.6g}", f"{t.source_per_traction:.6g}",
                        f"{t.unmet_j:.6g}", t.cycles,
                        t.saturated_cycles, t.fallback_cycles, t.safe_state_cycles])
    with paths[1].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["wheel", "max_abs_slip", "time_over_threshold_s", "slip_events"])
        s = r.slips
        for i, name in enumerate(s.wheel_names):
            w.writerow([name, f"{s.max_abs_slip[i]:.6g}", f"{s.time_over_s[i]:.3f}",
                        s.events[i]])
    with paths[2].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["source", "start_s", "end_s", "duration_s", "min_p_x", "min_p_mu",
                    "max_unallocated_force_n"])
        for e in r.mobility_events:
            w.writerow([e.source or r.name, f"{e.start_s:.3f}", f"{e.end_s:.3f}",
                        f"{e.duration_s:.3f}", f"{e.min_p_x:.6g}", f"{e.min_p_mu:.6g}",
                        f"{e.max_unallocated_force_n:.6g}"])
    return paths


# --------------------------------------------------------------------------- plots


def write_plots(r: ReplayReport, log: CycleLog, out_dir: Path) -> list[Path]:
    """timeline.png (speed, torques, slips, mobility) and energy.png (per strategy)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = log.series.rows()
    if len(data) < 2:
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    n = log.vehicle.n_wheels
    t = data[:, 0]
    paths = [out_dir / "timeline.png", out_dir / "energy.png"]
    fig, ax = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    ax[0].plot(t, data[:, 1], label="speed (m/s)")
    ax[0].plot(t, data[:, 2], label="demanded accel (m/s²)")
    ax[0].legend(loc="upper right")
    ax[0].set_title(f"{r.name}: {r.strategy} split, {r.vehicle}")
    for i in range(n):
        ax[1].plot(t, data[:, 6 + i], lw=0.8, label=log.names[i])
    ax[1].set_ylabel("torque command (N·m)")
    ax[1].legend(loc="upper right", fontsize=7, ncol=2)
    for i in range(n):
        ax[2].plot(t, data[:, 6 + n + i], lw=0.8, label=log.names[i])
    ax[2].set_ylabel("slip (1)")
    ax[3].plot(t, data[:, 3], label="p_x")
    ax[3].plot(t, data[:, 4], label="p_mu")
    ax[3].axhline(0.0, color="k", lw=0.5)
    ax[3].set_ylim(-0.2, 1.05)
    ax[3].set_ylabel("mobility index")
    ax[3].set_xlabel("time (s)")
    ax[3].legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(paths[0], dpi=80)
    plt.close(fig)

    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4.5))
    km = data[:, 5] / 1000.0
    labels = [*log.strategies, RECORDED]
    for i, name in enumerate(labels):
        cum = data[:, 6 + 2 * n + i]
        if name not in r.totals or not np.any(cum):
            continue
        scale = (r.energy.specific_fuel_consumption_gpkwh / 3.6e6 if r.energy.kind == "fuel"
                 else 1.0 / 3600.0)
        a0.plot(km, cum * scale, label=name)
    a0.set_xlabel("distance (km)")
    a0.set_ylabel("fuel (g)" if r.energy.kind == "fuel" else "energy (Wh)")
    a0.legend()
    names = _ordered(r)
    vals = [r.consumption(k) for k in names]
    a1.bar(names, [v if math.isfinite(v) else 0.0 for v in vals])
    a1.set_ylabel(r.unit)
    a1.set_title("energy per km")
    fig.tight_layout()
    fig.savefig(paths[1], dpi=80)
    plt.close(fig)
    return paths
