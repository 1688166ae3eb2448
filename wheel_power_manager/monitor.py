"""The control cycle's power monitor: the power balance, mobility indices and consumption of
what is commanded now, with the estimated slips and loads.

The same quantities as :func:`core.efficiency.power_balance`,
:func:`core.efficiency.mobility_indices` and :func:`core.efficiency.consumption_per_km`
(``test_pipeline_kernels`` compares them), with every per-wheel term of one cycle in one compiled
pass: those functions take a dozen numpy calls of 1-4 µs each on a handful of wheels.
Only the order of the sums differs (left to right here, numpy's pairwise there): round-off.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .core.efficiency import MobilityIndices, PowerBalance
from .core.jit import kernel
from .core.types import Estimate, new_record
from .core.vehicle import FloatArray, VehicleParams
from .errors import InputError

#: below this much power (W) an efficiency is 1 (nothing flows): core.efficiency's _EPS_W
_EPS_W = 1e-9
#: the efficiency formulas need s < 1 (a finite theoretical speed)
_MAX_SLIP = 0.99

_IN = "Array(float64, 1, 'A', readonly=True)"


class CycleMonitor:
    """Power balance and mobility for one vehicle on one terrain, one cycle at a time."""

    def __init__(self, vehicle: VehicleParams, rolling_resistance: FloatArray) -> None:
        n = vehicle.n_wheels
        energy = vehicle.energy
        rows = [np.asarray(a, dtype=float) for a in (
            vehicle.rolling_radius_m, rolling_resistance, vehicle.efficiency_positive,
            vehicle.efficiency_negative)]
        if any(r.shape not in ((), (n,)) for r in rows):
            raise InputError(f"CycleMonitor: radius, f and efficiencies need {n} values each")
        # One block of the vehicle's per-wheel constants, rows in the order monitor_kernel
        # reads them (one kernel argument instead of four).
        self._wheel_consts = np.stack([np.broadcast_to(r, (n,)) for r in rows])
        # The source delivers through its own efficiency.
        self._eta_src = (energy.transmission_efficiency if energy.kind == "fuel"
                         else energy.drive_efficiency)
        self._fuel = energy.kind == "fuel"
        self._g_e = energy.specific_fuel_consumption_gpkwh

    def evaluate(self, estimate: Estimate, torque_nm: FloatArray, resistance_n: float,
                 max_torque_nm: FloatArray) -> tuple[PowerBalance, MobilityIndices, float]:
        """Balance, mobility and consumption (g/km or Wh/km; NaN at standstill) of
        ``torque_nm`` (N·m) at the estimate's speed; ``resistance_n`` is F_ψ of eq. 24."""
        resistance = float(resistance_n)
        (p_in, p_slip, p_roll, p_out, p_drl, p_trans, p_engine, eta_slip, eta_drl, p_x, p_mu,
         drive, grip, per_km) = monitor_kernel(
            torque_nm, estimate.rolling_radius_m, estimate.slip, estimate.normal_load_n,
            estimate.friction_peak, max_torque_nm, self._wheel_consts,
            float(estimate.speed_mps), resistance, self._eta_src, self._fuel, self._g_e)
        # new_record: the records' own __init__ would cost more than the kernel.
        balance = new_record(PowerBalance, {
            "wheel_input_w": p_in, "slip_loss_w": p_slip, "rolling_loss_w": p_roll,
            "output_w": p_out, "driveline_loss_w": p_drl, "transmission_loss_w": p_trans,
            "engine_w": p_engine, "slip_efficiency": eta_slip, "driveline_efficiency": eta_drl})
        mobility = new_record(MobilityIndices, {
            "p_x": p_x, "p_mu": p_mu, "max_traction_n": drive, "grip_traction_n": grip,
            "resistance_n": resistance})
        return balance, mobility, per_km


@kernel(f"UniTuple(float64, 6)({_IN}, {_IN}, {_IN}, {_IN}, {_IN}, {_IN}, {_IN}, {_IN}, {_IN}, "
        f"{_IN}, float64)")
def monitor_sums(torque_nm: npt.NDArray[np.float64], radius_m: npt.NDArray[np.float64],
                 default_radius_m: npt.NDArray[np.float64], slip: npt.NDArray[np.float64],
                 normal_load_n: npt.NDArray[np.float64],
                 rolling_resistance: npt.NDArray[np.float64],
                 friction: npt.NDArray[np.float64], max_torque_nm: npt.NDArray[np.float64],
                 efficiency_positive: npt.NDArray[np.float64],
                 efficiency_negative: npt.NDArray[np.float64], speed_mps: float
                 ) -> tuple[float, float, float, float, float, float]:
    """Per wheel: F = T / r (the vehicle's r where the estimate has none), the slip made
    usable (NaN → 0, clipped to ±0.99, 0 where its sign is not the force's: a tyre's slip
    has the sign of its force, so an opposite estimate would book a slip *gain*), the load
    (0 where not finite).  Returns, summed over the wheels:

    - Σ F/(1 − s) and Σ F s/(1 − s) (N; × V they are Σ P_in and Σ P_δ, eq. 6 and 17),
    - the power the driveline takes from its source, W (P/η⁺ where P = F V/(1 − s) ≥ 0,
      P η⁻ where it flows back),
    - Σ f R_z (N), Σ μ R_z (grip, N) and Σ min(T_max / r, μ R_z) (N, eq. 24–26).
    """
    n = torque_nm.shape[0]
    if (radius_m.shape[0] != n or default_radius_m.shape[0] != n or slip.shape[0] != n
            or normal_load_n.shape[0] != n or rolling_resistance.shape[0] != n
            or friction.shape[0] != n or max_torque_nm.shape[0] != n
            or efficiency_positive.shape[0] != n or efficiency_negative.shape[0] != n):
        raise InputError("monitor_sums: every per-wheel array needs one entry per wheel")
    sum_g = 0.0
    sum_gs = 0.0
    source = 0.0
    roll = 0.0
    grip = 0.0
    drive = 0.0
    for i in range(n):
        r = radius_m[i] if np.isfinite(radius_m[i]) else default_radius_m[i]
        force = torque_nm[i] / r
        s = slip[i]
        if np.isnan(s):
            s = 0.0
        s = min(max(s, -_MAX_SLIP), _MAX_SLIP)
        if not s * force >= 0.0:
            s = 0.0
        rz = normal_load_n[i] if np.isfinite(normal_load_n[i]) else 0.0
        g = force / (1.0 - s)
        sum_g += g
        sum_gs += g * s
        p = g * speed_mps
        source += p / efficiency_positive[i] if p >= 0.0 else p * efficiency_negative[i]
        roll += rolling_resistance[i] * rz
        mu_rz = friction[i] * rz
        grip += mu_rz
        cap = max_torque_nm[i] / r
        # np.minimum's rule: NaN if either is NaN (an unknown μ leaves the index unknown).
        drive += np.nan if np.isnan(cap) or np.isnan(mu_rz) else min(cap, mu_rz)
    return sum_g, sum_gs, source, roll, grip, drive


@kernel("float64(float64, float64)")
def _mobility_index(resistance_n: float, capacity_n: float) -> float:
    # core.efficiency.mobility_indices: 1 − F_ψ / capacity; no capacity → −inf (cannot move).
    if capacity_n <= 0.0:
        return 1.0 if resistance_n <= 0.0 else -np.inf
    return 1.0 - resistance_n / capacity_n


@kernel(f"UniTuple(float64, 14)({_IN}, {_IN}, {_IN}, {_IN}, {_IN}, {_IN}, "
        "Array(float64, 2, 'A', readonly=True), float64, float64, float64, boolean, float64)")
def monitor_kernel(torque_nm: npt.NDArray[np.float64], radius_m: npt.NDArray[np.float64],
                   slip: npt.NDArray[np.float64], normal_load_n: npt.NDArray[np.float64],
                   friction: npt.NDArray[np.float64], max_torque_nm: npt.NDArray[np.float64],
                   wheel_consts: npt.NDArray[np.float64], speed_mps: float,
                   resistance_n: float, source_efficiency: float, fuel: bool,
                   fuel_gpkwh: float) -> tuple[float, ...]:
    """The whole monitor of one cycle.  ``wheel_consts`` rows: the vehicle's rolling radius
    (used where the estimate has none), f, η⁺, η⁻.  Returns the PowerBalance fields in
    order (wheel input, slip, rolling, output, driveline, transmission, engine W; η_δ, η_M),
    then p_x, p_μ, F_xΣ^max, F_xΣ^μ (N) and the consumption per km (g/km when ``fuel``,
    else Wh/km; NaN at standstill)."""
    sum_g, sum_gs, source, roll, grip, drive = monitor_sums(
        torque_nm, radius_m, wheel_consts[0], slip, normal_load_n, wheel_consts[1], friction,
        max_torque_nm, wheel_consts[2], wheel_consts[3], speed_mps)
    # core.efficiency.power_balance from here on.
    p_in = sum_g * speed_mps
    p_slip = sum_gs * speed_mps
    p_roll = roll * abs(speed_mps)
    p_engine = source / source_efficiency if source >= 0.0 else source * source_efficiency
    eta_slip = 1.0 if abs(sum_g) < _EPS_W else 1.0 - sum_gs / sum_g
    # η_M = Σ P / P_source, inverted when the wheels absorb power in total.
    if abs(p_in) < _EPS_W:
        eta_drl = 1.0
    elif p_in > 0.0:
        eta_drl = p_in / source if source > 0.0 else 0.0
    else:
        eta_drl = source / p_in if source < 0.0 else 0.0
    # core.efficiency.consumption_per_km: an engine gives no fuel back when braking.
    if abs(speed_mps) < 1e-3:
        per_km = np.nan
    elif fuel:
        per_km = fuel_gpkwh * max(p_engine, 0.0) / (3600.0 * abs(speed_mps))
    else:
        per_km = p_engine / (3.6 * abs(speed_mps))
    return (p_in, p_slip, p_roll, p_in - p_slip - p_roll, source - p_in, p_engine - source,
            p_engine, eta_slip, eta_drl, _mobility_index(resistance_n, drive),
            _mobility_index(resistance_n, grip), drive, grip, per_km)
