"""Run outputs: a CSV time series per run and a PNG report comparing runs (matplotlib Agg).

The PNG puts every run on the same axes, as the paper's Fig. 4 does for the optimal split
and the standard-production driveline: running-gear efficiency and its parts, speed,
wheel torques, slips, normal loads, consumption per km and the mobility indices.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..core.vehicle import VehicleParams
from ..errors import InputError
from .metrics import efficiency_series
from .runner import RunRecord


def write_csv(rec: RunRecord, vehicle: VehicleParams, path: Path) -> Path:
    """One row per control period; per-wheel columns are named ``<quantity>_<wheel>``."""
    names = vehicle.wheel_names
    scalar_cols = [
        ("t_s", rec.t_s), ("speed_mps", rec.speed_mps), ("target_speed_mps", rec.target_speed_mps),
        ("accel_demand_mps2", rec.accel_demand_mps2), ("yaw_rate_radps", rec.yaw_rate_radps),
        ("distance_m", rec.distance_m), ("p_x", rec.p_x), ("p_mu", rec.p_mu),
        ("source_j", rec.source_j), ("wheel_input_j", rec.wheel_input_j),
        ("branch_loss_j", rec.branch_loss_j), ("internal_loss_j", rec.internal_loss_j),
        ("slip_loss_j", rec.slip_loss_j), ("rolling_loss_j", rec.rolling_loss_j),
        ("drag_loss_j", rec.drag_loss_j), ("kinetic_j", rec.kinetic_j),
        ("potential_j", rec.potential_j)]
    wheel_cols = [("torque_nm", rec.wheel_torque_nm), ("omega_radps", rec.wheel_speed_radps),
                  ("slip", rec.slip), ("force_n", rec.force_long_n),
                  ("normal_load_n", rec.normal_load_n), ("friction", rec.friction)]
    header = [c for c, _ in scalar_cols] + [f"{q}_{w}" for q, _ in wheel_cols for w in names]
    data = np.column_stack([a for _, a in scalar_cols] + [a for _, a in wheel_cols])
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in data:
            w.writerow([f"{x:.9g}" for x in row])
    return path


def write_png(records: Sequence[RunRecord], vehicle: VehicleParams, path: Path,
              title: str = "") -> Path:
    """The comparison figure (one colour per run)."""
    if not records:
        raise InputError("write_png: no runs to plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 2, figsize=(14, 15), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ax = axes.ravel()
    for i, rec in enumerate(records):
        c = colours[i % len(colours)]
        es = efficiency_series(rec, vehicle)
        lbl = rec.driveline
        ax[0].plot(es.t_s, es.running_gear, color=c, label=lbl)
        ax[1].plot(es.t_s, es.slip, color=c, label=f"{lbl} η_δ")
        ax[1].plot(es.t_s, es.driveline, color=c, ls="--", label=f"{lbl} η_M")
        ax[2].plot(rec.t_s, rec.speed_mps, color=c, label=lbl)
        ax[3].plot(es.t_s, es.consumption_per_km, color=c, label=lbl)
        style = "-" if i == 0 else ":"
        for j in range(rec.wheel_torque_nm.shape[1]):
            kw = {"label": lbl} if j == 0 else {}
            ax[4].plot(rec.t_s, rec.wheel_torque_nm[:, j], color=c, ls=style, lw=0.8, **kw)
            ax[5].plot(rec.t_s, rec.slip[:, j], color=c, ls=style, lw=0.8, **kw)
            ax[6].plot(rec.t_s, rec.normal_load_n[:, j] / 1e3, color=c, ls=style, lw=0.8, **kw)
        ax[7].plot(rec.t_s, rec.p_mu, color=c, label=f"{lbl} p_μ")
        ax[7].plot(rec.t_s, rec.p_x, color=c, ls="--", label=f"{lbl} p_x")
    ax[2].plot(records[0].t_s, records[0].target_speed_mps, color="k", lw=0.6, ls=":",
               label="target")
    titles = ["running-gear efficiency η_rg = E_out / E_in (0.5 s windows; cf. paper Fig. 4)",
              "slip efficiency η_δ (solid) and driveline efficiency η_M (dashed)",
              "speed, m/s", f"consumption per km ({_unit(vehicle)}, 0.5 s windows)",
              "wheel torques, N·m (all wheels)", "longitudinal slips (all wheels)",
              "normal loads, kN (all wheels)", "mobility indices p_μ (solid), p_x (dashed)"]
    for a, ttl in zip(ax, titles, strict=True):
        a.set_title(ttl, fontsize=9)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="best")
    for a in axes[-1]:
        a.set_xlabel("t, s")
    ax[0].set_ylim(0.0, 1.0)
    fig.suptitle(title or records[0].scenario)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _unit(vehicle: VehicleParams) -> str:
    return "g/km" if vehicle.energy.kind == "fuel" else "Wh/km"
