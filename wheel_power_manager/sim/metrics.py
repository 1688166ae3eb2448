"""Efficiencies, consumption and the energy balance of a run (design.md eq. 3–18).

Definitions (energies integrated over the run or a window, J):

- wheel input ``E_in = Σ∫T_i ω_i dt`` (eq. 6);
- slip loss ``E_δ = Σ∫F_x,i (ω_i r_i − u_i) dt`` (+ the side-slip loss when turning);
- rolling loss ``E_f = Σ∫R_x,i u_i dt``;
- useful traction work ``E_out = E_in − E_δ − E_f`` (what went into kinetic and potential
  energy and air drag: the paper's P_out);
- source energy ``E_src`` = what the driveline took in (engine side of the transfer case,
  or the electric bus) = ``E_in`` + branch losses (η⁺ / η⁻ per wheel) + losses inside the
  differentials (LSD friction, lock couplings).

Running-gear efficiency ``η_rg = E_out / E_in`` = slip efficiency ``η_δ = 1 − E_δ/E_in``
× rolling efficiency ``η_f = E_out / (E_in − E_δ)``; driveline efficiency
``η_M = E_in / E_src``; overall traction efficiency ``η_tr = η_M η_δ η_f = E_out / E_src``.
Fuel: ``g_e · E_src / η_transmission`` per km (g/km); electric: ``E_src / η_drive`` (Wh/km).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.efficiency import consumption_per_km
from ..core.vehicle import FloatArray, VehicleParams
from .runner import RunRecord
from .simulation import EnergyLedger

_J_PER_KWH = 3.6e6


@dataclass(frozen=True)
class RunSummary:
    """Energy-weighted means over a run (ratios of integrated energies)."""

    driveline: str
    duration_s: float
    distance_m: float
    mean_speed_mps: float
    running_gear_efficiency: float
    slip_efficiency: float
    rolling_efficiency: float
    driveline_efficiency: float
    overall_efficiency: float
    source_energy_kj: float
    wheel_energy_kj: float
    slip_loss_kj: float
    rolling_loss_kj: float
    driveline_loss_kj: float
    #: energy that flowed back from wheels into the driveline (Σ|∫min(Tω,0)|), kJ
    circulating_kj: float
    #: g/km for a fuel vehicle, Wh/km for an electric one (see ``consumption_unit``)
    consumption_per_km: float
    consumption_unit: str
    min_p_mu: float
    min_p_x: float
    energy_residual_rel: float
    wall_time_s: float


@dataclass(frozen=True)
class Gain:
    """Optimal against a reference, in % (positive = the optimal split is better)."""

    reference: str
    running_gear_pct: float
    slip_efficiency_pct: float
    overall_pct: float
    consumption_saving_pct: float


def energy_residual(ledger: EnergyLedger) -> tuple[float, float]:
    """(residual J, residual / source energy) of energy in = ΔKE + ΔPE + every loss."""
    res = ledger.residual_j
    return res, res / ledger.source_j if ledger.source_j > 0.0 else 0.0


def consumption(vehicle: VehicleParams, source_j: float, distance_m: float,
                duration_s: float = 1.0) -> tuple[float, str]:
    """Fuel g/km or electric Wh/km for ``source_j`` over ``distance_m`` (NaN if no travel):
    core.efficiency.consumption_per_km (eq. 1/8) at the run's mean source power and speed."""
    unit = "g/km" if vehicle.energy.kind == "fuel" else "Wh/km"
    if distance_m <= 1e-6 or duration_s <= 0.0:
        return float("nan"), unit
    e = vehicle.energy
    eta = e.transmission_efficiency if e.kind == "fuel" else e.drive_efficiency
    engine_w = source_j / eta / duration_s if source_j >= 0.0 else source_j * eta / duration_s
    return consumption_per_km(engine_w, distance_m / duration_s, e), unit


def _ratio(num: float, den: float) -> float:
    return num / den if abs(den) > 1e-9 else float("nan")


def summarize(rec: RunRecord, vehicle: VehicleParams, start: int = 0) -> RunSummary:
    """Summary of ``rec`` from sample ``start`` on (0 = the whole run)."""
    def span(a: FloatArray) -> float:
        return float(a[-1] - (a[start - 1] if start > 0 else 0.0))

    e_in = span(rec.wheel_input_j)
    e_sl = span(rec.slip_loss_j)
    e_rl = span(rec.rolling_loss_j)
    e_src = span(rec.source_j)
    e_out = e_in - e_sl - e_rl
    dist = span(rec.distance_m)
    dur = float(rec.t_s[-1] - (rec.t_s[start - 1] if start > 0 else 0.0))
    cons, unit = consumption(vehicle, e_src, dist, dur)
    return RunSummary(
        driveline=rec.driveline, duration_s=dur, distance_m=dist,
        mean_speed_mps=dist / dur if dur > 0 else float("nan"),
        running_gear_efficiency=_ratio(e_out, e_in),
        slip_efficiency=1.0 - _ratio(e_sl, e_in),
        rolling_efficiency=_ratio(e_out, e_in - e_sl),
        driveline_efficiency=_ratio(e_in, e_src),
        overall_efficiency=_ratio(e_out, e_src),
        source_energy_kj=e_src / 1e3, wheel_energy_kj=e_in / 1e3, slip_loss_kj=e_sl / 1e3,
        rolling_loss_kj=e_rl / 1e3,
        driveline_loss_kj=(span(rec.branch_loss_j) + span(rec.internal_loss_j)) / 1e3,
        circulating_kj=float(-np.sum(rec.final.wheel_negative_j)) / 1e3,
        consumption_per_km=cons, consumption_unit=unit,
        min_p_mu=float(np.min(rec.p_mu[start:])), min_p_x=float(np.min(rec.p_x[start:])),
        energy_residual_rel=energy_residual(rec.final)[1], wall_time_s=rec.wall_time_s)


def gain(optimal: RunSummary, reference: RunSummary) -> Gain:
    """How much better ``optimal`` is than ``reference``, in %."""
    def pct(a: float, b: float) -> float:
        return 100.0 * (a / b - 1.0) if b and np.isfinite(b) else float("nan")

    saving = 100.0 * (1.0 - optimal.consumption_per_km / reference.consumption_per_km) \
        if reference.consumption_per_km else float("nan")
    return Gain(reference=reference.driveline,
                running_gear_pct=pct(optimal.running_gear_efficiency,
                                     reference.running_gear_efficiency),
                slip_efficiency_pct=pct(optimal.slip_efficiency, reference.slip_efficiency),
                overall_pct=pct(optimal.overall_efficiency, reference.overall_efficiency),
                consumption_saving_pct=saving)


@dataclass(frozen=True)
class EfficiencySeries:
    """Efficiencies over sliding windows of ``window_s`` (NaN where no power flows)."""

    t_s: FloatArray
    running_gear: FloatArray
    slip: FloatArray
    driveline: FloatArray
    overall: FloatArray
    consumption_per_km: FloatArray


def efficiency_series(rec: RunRecord, vehicle: VehicleParams,
                      window_s: float = 0.5) -> EfficiencySeries:
    """Windowed efficiencies from the cumulative energies (what the paper's Fig. 4 plots)."""
    t = rec.t_s
    dt = float(t[1] - t[0]) if t.shape[0] > 1 else 1.0
    k = max(1, round(window_s / dt))

    def diff(a: FloatArray) -> FloatArray:
        z = np.concatenate(([0.0], a))
        return np.asarray(z[k:] - z[:-k], dtype=float) if a.shape[0] >= k else np.zeros(0)

    e_in, e_sl, e_rl = diff(rec.wheel_input_j), diff(rec.slip_loss_j), diff(rec.rolling_loss_j)
    e_src, ds = diff(rec.source_j), diff(rec.distance_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        ok_in = e_in > 1.0
        rg = np.where(ok_in, (e_in - e_sl - e_rl) / e_in, np.nan)
        sl = np.where(ok_in, 1.0 - e_sl / e_in, np.nan)
        dl = np.where(e_src > 1.0, e_in / e_src, np.nan)
        ov = np.where(e_src > 1.0, (e_in - e_sl - e_rl) / e_src, np.nan)
        e = vehicle.energy
        if e.kind == "fuel":
            cons = e.specific_fuel_consumption_gpkwh * np.maximum(e_src, 0.0) \
                / e.transmission_efficiency / _J_PER_KWH / (ds / 1000.0)
        else:
            cons = e_src / e.drive_efficiency / 3600.0 / (ds / 1000.0)
        cons = np.where(ds > 1e-3, cons, np.nan)
    return EfficiencySeries(t_s=t[k - 1:], running_gear=rg, slip=sl, driveline=dl, overall=ov,
                            consumption_per_km=cons)
