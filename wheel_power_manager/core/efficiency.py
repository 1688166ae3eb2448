"""Power losses, efficiencies, fuel and mobility (design.md eq. 1–18, 24–26).

Per-wheel quantities are arrays in the package's wheel order.  Slip ``s_i`` follows the
driving definition ``s = 1 − V_x / (ω r_d)``, so ``V_t = V_x / (1 − s)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .vehicle import EnergySource, FloatArray

_EPS_W = 1e-9


def wheel_input_power_w(force_n: ArrayLike, slip: ArrayLike, speed_mps: float) -> FloatArray:
    """Eq. 6: ``P_in,i = F_x,i V_t,i = F_x,i V_x / (1 − s_i)``."""
    f = np.asarray(force_n, dtype=float)
    return np.asarray(f * speed_mps / (1.0 - np.asarray(slip, dtype=float)), dtype=float)


def slip_power_loss_w(force_n: ArrayLike, slip: ArrayLike, speed_mps: float) -> FloatArray:
    """Eq. 17: ``P_δ,i = F_x,i V_t,i s_i = F_x,i V_x s_i / (1 − s_i)`` (≥ 0 when force and
    slip have the same sign, which the tyre guarantees)."""
    s = np.asarray(slip, dtype=float)
    return np.asarray(np.asarray(force_n, dtype=float) * speed_mps * s / (1.0 - s), dtype=float)


def slip_efficiency(force_n: ArrayLike, slip: ArrayLike) -> float:
    """Eq. 17/18: ``η_δ = 1 − Σ F s/(1−s) / Σ F/(1−s)``; 1 when no power flows."""
    f = np.asarray(force_n, dtype=float)
    s = np.asarray(slip, dtype=float)
    p_in = float(np.sum(f / (1.0 - s)))
    if abs(p_in) < _EPS_W:
        return 1.0
    return 1.0 - float(np.sum(f * s / (1.0 - s))) / p_in


def driveline_source_power_w(wheel_power_w: ArrayLike, efficiency_positive: ArrayLike,
                             efficiency_negative: ArrayLike) -> float:
    """Power the driveline must take from its source so the wheels get ``wheel_power_w``.

    A branch delivering power (P_i > 0) costs ``P_i / η⁺_i``; a branch where power flows back
    from the wheel (P_i < 0: circulating power or regeneration) returns only ``|P_i| η⁻_i``.
    """
    p = np.asarray(wheel_power_w, dtype=float)
    ep = np.asarray(efficiency_positive, dtype=float)
    en = np.asarray(efficiency_negative, dtype=float)
    return float(np.sum(np.where(p >= 0.0, p / ep, p * en)))


def driveline_efficiency(wheel_power_w: ArrayLike, efficiency_positive: ArrayLike,
                         efficiency_negative: ArrayLike) -> float:
    """Eq. 9: ``1/η_M = Σ_pos q_i/η⁺_i + Σ_neg q_i η⁻_i`` with ``q_i = P_i / Σ P``.

    When the wheels absorb power in total (braking, Σ P < 0) the ratio is inverted so the
    result stays in (0, 1]: energy returned to the source over energy absorbed at the wheels.
    Returns 1 when no power flows.
    """
    p = np.asarray(wheel_power_w, dtype=float)
    total = float(p.sum())
    source = driveline_source_power_w(p, efficiency_positive, efficiency_negative)
    return _driveline_efficiency(total, source)


def power_fractions(wheel_power_w: ArrayLike) -> FloatArray:
    """Eq. 10–11: ``q_i = P_in,i / Σ P_in`` (Σ q = 1); zeros when no power flows."""
    p = np.asarray(wheel_power_w, dtype=float)
    total = float(np.sum(p))
    if abs(total) < _EPS_W:
        return np.zeros_like(p)
    return np.asarray(p / total, dtype=float)


@dataclass(frozen=True)
class PowerBalance:
    """Eq. 3/7 for one instant, all in W.

    ``engine_w = transmission_loss_w + driveline_loss_w + slip_loss_w + rolling_loss_w
    + output_w``; ``output_w`` is the useful traction power (Σ F_x − Σ R_x) V_x that goes
    into acceleration, grade and air drag.
    """

    wheel_input_w: float
    slip_loss_w: float
    rolling_loss_w: float
    output_w: float
    driveline_loss_w: float
    transmission_loss_w: float
    engine_w: float
    slip_efficiency: float
    driveline_efficiency: float

    @property
    def running_gear_efficiency(self) -> float:
        """Useful traction power over wheel input power: η_δ × η_f (README defines it)."""
        return self.output_w / self.wheel_input_w if self.wheel_input_w > _EPS_W else 1.0

    @property
    def overall_efficiency(self) -> float:
        """Useful traction power over the power the source delivers."""
        return self.output_w / self.engine_w if self.engine_w > _EPS_W else 1.0


class PowerFlows(NamedTuple):
    """The sums every efficiency figure of one instant is made of, from one pass over the
    wheels (a control cycle needs all of them; the separate functions above would recompute
    the same per-wheel terms several times)."""

    #: per-wheel input power P_in,i, W
    wheel_power_w: FloatArray
    #: Σ P_in,i, W
    input_w: float
    #: Σ P_δ,i, W
    slip_loss_w: float
    #: power taken from the driveline's source, W (see :func:`driveline_source_power_w`)
    source_w: float
    #: η_δ of eq. 17/18
    slip_efficiency: float
    #: η_M of eq. 9
    driveline_efficiency: float


def power_flows(force_n: ArrayLike, slip: ArrayLike, speed_mps: float,
                efficiency_positive: ArrayLike, efficiency_negative: ArrayLike) -> PowerFlows:
    """Eq. 6, 9, 17, 18 at once: the same numbers as :func:`wheel_input_power_w`,
    :func:`slip_power_loss_w`, :func:`driveline_source_power_w`, :func:`slip_efficiency` and
    :func:`driveline_efficiency`, up to the rounding of the sums."""
    f = np.asarray(force_n, dtype=float)
    s = np.asarray(slip, dtype=float)
    g = f / (1.0 - s)  # F V_t / V
    sum_g = float(g.sum())
    sum_gs = float((g * s).sum())
    p = g * speed_mps
    p_in = sum_g * speed_mps
    source = float(np.where(p >= 0.0, p / np.asarray(efficiency_positive, dtype=float),
                            p * np.asarray(efficiency_negative, dtype=float)).sum())
    eta_slip = 1.0 if abs(sum_g) < _EPS_W else 1.0 - sum_gs / sum_g
    return PowerFlows(wheel_power_w=p, input_w=p_in, slip_loss_w=sum_gs * speed_mps,
                      source_w=source, slip_efficiency=eta_slip,
                      driveline_efficiency=_driveline_efficiency(p_in, source))


def _driveline_efficiency(total_w: float, source_w: float) -> float:
    if abs(total_w) < _EPS_W:
        return 1.0
    if total_w > 0.0:
        return total_w / source_w if source_w > 0.0 else 0.0
    return source_w / total_w if source_w < 0.0 else 0.0


def power_balance(force_n: ArrayLike, slip: ArrayLike, speed_mps: float,
                  rolling_resistance_n: ArrayLike, efficiency_positive: ArrayLike,
                  efficiency_negative: ArrayLike, energy: EnergySource) -> PowerBalance:
    """Eq. 3–7: split the engine (or battery) power into its losses and the useful output.

    ``rolling_resistance_n``: per-wheel R_x,i = f_i R_z,i (positive numbers).
    """
    flows = power_flows(force_n, slip, speed_mps, efficiency_positive, efficiency_negative)
    p_in = flows.input_w
    p_slip = flows.slip_loss_w
    p_roll = float(np.asarray(rolling_resistance_n, dtype=float).sum()) * abs(speed_mps)
    p_out = p_in - p_slip - p_roll
    p_drl_in = flows.source_w
    p_drl = p_drl_in - p_in
    eta_src = energy.transmission_efficiency if energy.kind == "fuel" else energy.drive_efficiency
    # The source delivers through its own efficiency; in braking it receives less than the
    # driveline returns.
    p_engine = p_drl_in / eta_src if p_drl_in >= 0.0 else p_drl_in * eta_src
    return PowerBalance(
        wheel_input_w=p_in,
        slip_loss_w=p_slip,
        rolling_loss_w=p_roll,
        output_w=p_out,
        driveline_loss_w=p_drl,
        transmission_loss_w=p_engine - p_drl_in,
        engine_w=p_engine,
        slip_efficiency=flows.slip_efficiency,
        driveline_efficiency=flows.driveline_efficiency,
    )


def consumption_per_km(engine_power_w: float, speed_mps: float, energy: EnergySource) -> float:
    """Eq. 1/8: fuel in g/km (``Q_s = g_e P_e / V_x``) or electric energy in Wh/km.

    g/km = g_e [g/kWh] · P_e [kW] / V [km/h] = g_e · P_e[W] / (3600 · V[m/s]);
    Wh/km = P_e [W] / V [m/s] · 1000 m/km / 3600 J/Wh = P_e / (3.6 V).
    Returns NaN at standstill, where a per-distance figure has no meaning.
    """
    if abs(speed_mps) < 1e-3:
        return float("nan")
    if energy.kind == "fuel":
        # An engine does not give fuel back when the wheels brake.
        return energy.specific_fuel_consumption_gpkwh * max(engine_power_w, 0.0) / (
            3600.0 * abs(speed_mps))
    return engine_power_w / (3.6 * abs(speed_mps))


@dataclass(frozen=True)
class MobilityIndices:
    """Eq. 24–26.  ``p_x = 1 − F_ψ / F_xΣ^max``, ``p_μ = 1 − F_ψ / F_xΣ^μ``; the vehicle can
    move when both are ≥ 0 (0 is the limit of mobility)."""

    p_x: float
    p_mu: float
    max_traction_n: float
    grip_traction_n: float
    resistance_n: float

    @property
    def can_move(self) -> bool:
        return self.p_x >= 0.0 and self.p_mu >= 0.0


def mobility_indices(resistance_n: float, normal_load_n: ArrayLike, friction: ArrayLike,
                     max_torque_nm: ArrayLike, rolling_radius_m: ArrayLike) -> MobilityIndices:
    """``F_xΣ^μ = Σ μ_i R_z,i`` (grip); ``F_xΣ^max = Σ min(T_max,i / r_i, μ_i R_z,i)`` (what the
    driveline can actually put down).  A zero capacity gives −inf indices (cannot move)."""
    rz = np.asarray(normal_load_n, dtype=float)
    mu = np.asarray(friction, dtype=float)
    mu_rz = mu * rz
    grip = float(mu_rz.sum())
    drive = float(np.minimum(np.asarray(max_torque_nm, dtype=float)
                             / np.asarray(rolling_radius_m, dtype=float), mu_rz).sum())

    def index(capacity: float) -> float:
        if capacity <= 0.0:
            return 1.0 if resistance_n <= 0.0 else float("-inf")
        return 1.0 - resistance_n / capacity

    return MobilityIndices(p_x=index(drive), p_mu=index(grip), max_traction_n=drive,
                           grip_traction_n=grip, resistance_n=float(resistance_n))
