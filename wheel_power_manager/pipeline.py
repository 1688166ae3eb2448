"""One control cycle: sensors → estimate → inverse dynamics → allocation → safety gate.

This is the whole control path, and it runs in one process with no DDS hop: the ROS nodes,
the simulator, bag replay and the benchmarks all call :meth:`Pipeline.step`.  The clock is
the caller's (``t_s``); nothing here reads time or does I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .allocation import AllocatorSettings, build_problem, make_allocator
from .core.dynamics import TractionDemand, required_traction
from .core.efficiency import (
    MobilityIndices,
    PowerBalance,
    consumption_per_km,
    mobility_indices,
    power_balance,
)
from .core.terrain import TerrainSpec
from .core.types import (
    AllocationResult,
    AllocationStatus,
    Demand,
    Estimate,
    SensorFrame,
    TorqueCommand,
)
from .core.vehicle import FloatArray, VehicleParams
from .diagnostics import ERROR, OK, STALE, WARN, Diagnostic
from .errors import InputError, WpmError
from .estimation import EstimatorSettings, WheelStateEstimator
from .estimation.fallback import prior_estimate
from .safety import GateSettings, SafetyGate


@dataclass(frozen=True)
class PipelineSettings:
    strategy: str = "optimal"
    control_rate_hz: float = 100.0
    #: wheel states older than this many control periods are stale
    stale_wheel_periods: float = 5.0
    #: a demand older than this is stale, s
    stale_demand_s: float = 0.5
    #: True when the commands reach the wheels (vehicle, simulator): the last command is
    #: then the estimator's applied torque where nothing is measured.  False for open-loop
    #: replay, where the recorded wheels never saw our commands: only measured torques count.
    closed_loop: bool = True
    estimator: EstimatorSettings | None = None
    allocator: AllocatorSettings | None = None
    gate: GateSettings | None = None

    def __post_init__(self) -> None:
        for name in ("control_rate_hz", "stale_wheel_periods", "stale_demand_s"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0.0):
                raise InputError(f"PipelineSettings.{name} must be finite and > 0, got {val}")


@dataclass(frozen=True)
class CycleOutput:
    t_s: float
    estimate: Estimate
    traction: TractionDemand
    allocation: AllocationResult
    command: TorqueCommand
    #: power balance of what is commanded now, with the estimated slips
    balance: PowerBalance
    mobility: MobilityIndices
    #: g/km (fuel) or Wh/km (electric); NaN at standstill
    consumption_per_km: float
    diagnostics: tuple[Diagnostic, ...]


class Pipeline:
    """The product's control cycle for one vehicle on one (prior) terrain."""

    def __init__(self, vehicle: VehicleParams, terrain: TerrainSpec,
                 settings: PipelineSettings | None = None) -> None:
        if len(terrain.surfaces) != vehicle.n_wheels:
            raise InputError(f"terrain has {len(terrain.surfaces)} wheel surfaces, vehicle "
                             f"{vehicle.n_wheels} wheels")
        self.vehicle = vehicle
        self.terrain = terrain
        self.settings = settings or PipelineSettings()
        self.estimator = WheelStateEstimator(vehicle, terrain, self.settings.estimator)
        self.allocator = make_allocator(self.settings.strategy, vehicle.n_wheels,
                                        self.settings.allocator)
        self.gate = SafetyGate(vehicle, self.settings.gate)
        self._f = terrain.rolling_resistance
        self._tire = (terrain.tire_b, terrain.tire_c, terrain.tire_e)
        self._demand: Demand | None = None
        self._demand_rx_t_s = -np.inf
        self._wheel_rx_t_s = -np.inf
        self._last_t_s: float | None = None
        self._estimate: Estimate | None = None
        self._prior = prior_estimate(vehicle, terrain, ())
        self._wheel_speed: FloatArray | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.settings.control_rate_hz

    def set_emergency_stop(self, active: bool, reason: str = "") -> None:
        self.gate.set_emergency_stop(active, reason)

    def zero_command(self, t_s: float) -> TorqueCommand:
        """A zero-torque command for shutdown paths (no rate limit: the drives ramp)."""
        return TorqueCommand(t_s=t_s, torque_nm=np.zeros(self.vehicle.n_wheels),
                             safe_state=True, reasons=("shutdown",))

    def step(self, t_s: float, frame: SensorFrame | None, demand: Demand | None) -> CycleOutput:
        """Run one control cycle at ``t_s`` (s, caller's clock)."""
        diags: list[Diagnostic] = []
        if not np.isfinite(t_s):
            raise InputError(f"Pipeline.step: t_s is not finite ({t_s})")
        if self._last_t_s is not None and t_s < self._last_t_s:
            diags.append(Diagnostic("inputs", WARN, f"time went backwards by "
                                    f"{self._last_t_s - t_s:.6f} s"))
        self._last_t_s = t_s if self._last_t_s is None else max(t_s, self._last_t_s)
        if demand is not None:
            self._take_demand(t_s, demand, diags)
        if frame is not None:
            self._take_frame(frame, diags)
        estimate = self._estimate
        if estimate is None:
            # Nothing heard yet: the prior (standstill, static loads, no wheel valid).  The
            # estimator is not stepped with an empty frame, which would make it start from
            # nothing and then distrust the first real wheel speeds.
            estimate = self._prior
        wheel_age_s = t_s - self._wheel_rx_t_s
        wheel_fresh = wheel_age_s <= self.settings.stale_wheel_periods * self.period_s
        demand_fresh = (t_s - self._demand_rx_t_s) <= self.settings.stale_demand_s

        traction = self._traction(estimate)
        allocation = self._allocate(estimate, traction, diags)
        command = self.gate.apply(t_s, allocation.torque_nm, wheel_fresh=wheel_fresh,
                                  demand_fresh=demand_fresh, wheel_speed_radps=self._wheel_speed)
        if command.safe_state:
            level = STALE if not (wheel_fresh and demand_fresh) else ERROR
            diags.append(Diagnostic("safety_gate", level, "; ".join(command.reasons)))
        else:
            diags.append(Diagnostic("safety_gate", OK, "torque enabled"))
        balance, mobility, consumption = self._monitor(estimate, traction, command)
        return CycleOutput(t_s=t_s, estimate=estimate, traction=traction, allocation=allocation,
                           command=command, balance=balance, mobility=mobility,
                           consumption_per_km=consumption, diagnostics=tuple(diags))

    # -- pieces of the cycle -------------------------------------------------------------------
    def _take_demand(self, t_s: float, demand: Demand, diags: list[Diagnostic]) -> None:
        vals = [demand.accel_x_mps2, demand.yaw_accel_radps2]
        vals += [v for v in (demand.force_n, demand.yaw_moment_nm) if v is not None]
        if not all(np.isfinite(v) for v in vals):
            diags.append(Diagnostic("demand", ERROR, "demand rejected: not finite"))
            return
        self._demand = demand
        # Freshness is judged on arrival time, on our clock: the sender's stamp may come
        # from another clock.
        self._demand_rx_t_s = t_s

    def _take_frame(self, frame: SensorFrame, diags: list[Diagnostic]) -> None:
        applied = self.gate.last_torque_nm if self.settings.closed_loop else None
        estimate = self.estimator.step(frame, applied_torque_nm=applied)
        self._estimate = estimate
        speeds = np.asarray(frame.wheel_speed_radps, dtype=float)
        if np.any(np.isfinite(speeds) & estimate.wheel_valid):
            self._wheel_rx_t_s = frame.t_s
            finite = np.isfinite(speeds)
            self._wheel_speed = (speeds.copy() if bool(finite.all())
                                 else np.where(finite, speeds, 0.0))
        if estimate.warnings:
            diags.append(Diagnostic("estimator", WARN, "; ".join(estimate.warnings)))
        else:
            diags.append(Diagnostic("estimator", OK, "all wheels valid"))

    def _traction(self, estimate: Estimate) -> TractionDemand:
        d = self._demand
        accel = d.accel_x_mps2 if d is not None else 0.0
        yaw_acc = d.yaw_accel_radps2 if d is not None else 0.0
        loads = np.where(np.isfinite(estimate.normal_load_n), estimate.normal_load_n, 0.0)
        traction = required_traction(self.vehicle, estimate.speed_mps, accel, loads, self._f,
                                     grade_rad=estimate.grade_rad, yaw_accel_radps2=yaw_acc)
        if d is not None and d.force_n is not None:
            yaw = d.yaw_moment_nm if d.yaw_moment_nm is not None else 0.0
            traction = TractionDemand(total_force_n=d.force_n, inertia_force_n=d.force_n
                                      - traction.resistance_n, grade_force_n=traction.grade_force_n,
                                      rolling_resistance_n=traction.rolling_resistance_n,
                                      air_drag_n=traction.air_drag_n, yaw_moment_nm=yaw)
        return traction

    def _allocate(self, estimate: Estimate, traction: TractionDemand,
                  diags: list[Diagnostic]) -> AllocationResult:
        d = self._demand
        yaw = None
        if d is not None and (d.yaw_moment_nm is not None or d.yaw_accel_radps2 != 0.0):
            yaw = traction.yaw_moment_nm
        problem = build_problem(
            self.vehicle, speed_mps=estimate.speed_mps, required_force_n=traction.total_force_n,
            normal_load_n=estimate.normal_load_n, friction=estimate.friction_peak,
            tire_b=self._tire[0], tire_c=self._tire[1], tire_e=self._tire[2],
            rolling_radius_m=estimate.rolling_radius_m, yaw_moment_nm=yaw,
            previous_torque_nm=self.gate.last_torque_nm,
            max_torque_step_nm=self.gate.max_step_up_nm(self.period_s),
            wheel_speed_radps=self._wheel_speed)
        try:
            result = self.allocator.allocate(problem)
        except WpmError as exc:
            # The gate gets zeros and ramps down; the status says why.
            n = self.vehicle.n_wheels
            diags.append(Diagnostic("allocator", ERROR, f"allocation failed: {exc}"))
            zeros = np.zeros(n)
            return AllocationResult(
                status=AllocationStatus.FALLBACK, torque_nm=zeros, force_n=zeros, slip=zeros,
                total_force_n=0.0, yaw_moment_nm=0.0,
                unallocated_force_n=traction.total_force_n, unallocated_yaw_moment_nm=0.0,
                saturated=np.zeros(n, dtype=bool), slip_loss_w=0.0, driveline_loss_w=0.0,
                slip_efficiency=1.0, driveline_efficiency=1.0, solve_time_us=0.0,
                iterations=0, p_x=float("nan"), p_mu=float("nan"), message=str(exc))
        level = {AllocationStatus.OPTIMAL: OK, AllocationStatus.BASELINE: OK,
                 AllocationStatus.SATURATED: WARN}.get(result.status, ERROR)
        msg = f"{result.status.value}: unallocated {result.unallocated_force_n:.0f} N"
        if result.message:
            msg += f" ({result.message})"
        diags.append(Diagnostic("allocator", level, msg, (
            ("solve_time_us", f"{result.solve_time_us:.1f}"),
            ("iterations", str(result.iterations)),
            ("saturated_wheels", ",".join(self.vehicle.wheel_names[i]
                                          for i in np.flatnonzero(result.saturated))))))
        return result

    def _monitor(self, estimate: Estimate, traction: TractionDemand, command: TorqueCommand
                 ) -> tuple[PowerBalance, MobilityIndices, float]:
        v = self.vehicle
        r = np.where(np.isfinite(estimate.rolling_radius_m), estimate.rolling_radius_m,
                     v.rolling_radius_m)
        force = command.torque_nm / r
        # The slip estimate can be anything on a spinning or locked wheel; the efficiency
        # formulas need s < 1 (finite theoretical speed).
        slip = estimate.slip
        if not np.isfinite(slip).all():
            slip = np.nan_to_num(slip, nan=0.0)
        slip = np.minimum(np.maximum(slip, -0.99), 0.99)
        # A tyre's slip always has the sign of its force, so its slip loss F V s/(1 − s) is
        # never negative; an estimated slip of the other sign (noise, a radius error) would
        # book a slip *gain* and push η_δ above 1.  Such a wheel is booked with zero slip.
        slip = np.where(slip * force >= 0.0, slip, 0.0)
        loads = np.where(np.isfinite(estimate.normal_load_n), estimate.normal_load_n, 0.0)
        balance = power_balance(force, slip, estimate.speed_mps, self._f * loads,
                                v.efficiency_positive, v.efficiency_negative, v.energy)
        mobility = mobility_indices(traction.resistance_n, loads, estimate.friction_peak,
                                    self.gate.max_torque_nm, r)
        return balance, mobility, consumption_per_km(balance.engine_w, estimate.speed_mps,
                                                     v.energy)
