"""One control cycle: sensors → estimate → inverse dynamics → allocation → safety gate.

This is the whole control path, and it runs in one process with no DDS hop: the ROS nodes,
the simulator, bag replay and the benchmarks all call :meth:`Pipeline.step`.  The clock is
the caller's (``t_s``); nothing here reads time or does I/O.

The split deployment estimates in another process: :meth:`Pipeline.step_from_estimate` (or
:meth:`Pipeline.supply_estimate` followed by ``step(t_s, None, demand)``) runs the same cycle
on an estimate made elsewhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from .allocation import AllocatorSettings, build_problem, make_allocator
from .core.dynamics import TractionDemand, cycle_traction
from .core.efficiency import MobilityIndices, PowerBalance
from .core.jit import kernel
from .core.terrain import TerrainSpec
from .core.types import (
    AllocationProblem,
    AllocationResult,
    AllocationStatus,
    Demand,
    Estimate,
    SensorFrame,
    TorqueCommand,
    new_record,
)
from .core.vehicle import FloatArray, VehicleParams
from .diagnostics import (
    ALLOCATION_LEVEL,
    ERROR,
    OK,
    STALE,
    WARN,
    DeferredDiagnostic,
    Diagnostic,
    allocator_diagnostic,
    build_diagnostics,
)
from .errors import InputError, WpmError
from .estimation import EstimatorSettings, WheelStateEstimator
from .estimation.fallback import prior_estimate
from .monitor import CycleMonitor
from .safety import GateSettings, SafetyGate

# The usual cycle's diagnostics are the same every time: one immutable record each.
_ESTIMATOR_OK = Diagnostic("estimator", OK, "all wheels valid")
_GATE_OK = Diagnostic("safety_gate", OK, "torque enabled")
_F64 = np.dtype(np.float64)
_BOOL = np.dtype(np.bool_)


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
    #: the cycle's diagnostics as made (some not formatted yet): read :attr:`diagnostics`
    #: or :attr:`diagnostic_levels`
    diagnostic_parts: tuple[Diagnostic | DeferredDiagnostic, ...] = field(
        default=(), repr=False, compare=False)

    @property
    def diagnostics(self) -> tuple[Diagnostic, ...]:
        """The cycle's statuses, in the order they arose (built on first read, then kept)."""
        built: tuple[Diagnostic, ...] | None = self.__dict__.get("_diagnostics")
        if built is None:
            built = build_diagnostics(self.diagnostic_parts)
            object.__setattr__(self, "_diagnostics", built)  # a cache, not a field
        return built

    @property
    def diagnostic_levels(self) -> tuple[tuple[str, int], ...]:
        """(name, level) of each of :attr:`diagnostics`, in order, without formatting any
        message: what a recorder watching for level changes needs every cycle."""
        return tuple([(p.name, p.level) for p in self.diagnostic_parts])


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
        self._n = vehicle.n_wheels
        self._f = np.array(terrain.rolling_resistance, dtype=float)
        self._monitor = CycleMonitor(vehicle, self._f)
        self._demand: Demand | None = None
        self._demand_rx_t_s = -np.inf
        self._wheel_rx_t_s = -np.inf
        self._last_t_s: float | None = None
        self._estimate: Estimate | None = None
        #: an estimate arrived since the last cycle (its diagnostic goes out with the next)
        self._new_estimate = False
        self._prior = prior_estimate(vehicle, terrain, ())
        self._wheel_speed: FloatArray | None = None
        #: "a1_left,a2_left" for each pattern of saturated wheels seen so far
        self._saturated_text: dict[bytes, str] = {}
        # The vehicle's and the terrain's part of every allocation problem (efficiencies,
        # limits masked to the driven wheels, y, tyre constants), made once by build_problem
        # (29 µs a call for 8 wheels); each cycle puts copies of the estimate's arrays next to
        # it.  The problem is a frozen record that nothing downstream writes into, so the
        # cycles share the constant arrays.
        self._problem_base = build_problem(
            vehicle, speed_mps=0.0, required_force_n=0.0,
            normal_load_n=self._prior.normal_load_n, friction=self._prior.friction_peak,
            tire_b=terrain.tire_b, tire_c=terrain.tire_c, tire_e=terrain.tire_e,
            rolling_radius_m=self._prior.rolling_radius_m)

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
        """Run one control cycle at ``t_s`` (s, caller's clock).  ``frame`` None: no new
        sensor data (the watchdog); the cycle runs on the newest estimate."""
        diags = self._take_inputs(t_s, demand)
        if frame is not None:
            applied = self.gate.last_torque_nm if self.settings.closed_loop else None
            estimate = self.estimator.step(frame, applied_torque_nm=applied)
            self._accept_estimate(frame.t_s, estimate, frame.wheel_speed_radps)
        return self._cycle(t_s, diags)

    def supply_estimate(self, t_s: float, estimate: Estimate,
                        wheel_speed_radps: FloatArray | None = None) -> None:
        """Take an estimate made elsewhere (the split deployment's estimator node) in place
        of this pipeline's estimator; the next :meth:`step` runs on it.

        ``t_s``: when it arrived (s, this pipeline's clock).  ``wheel_speed_radps``: the
        newest measured wheel speeds (rad/s, NaN where stale; None: none): as a frame's
        speeds do in :meth:`step`, they make the wheel states fresh (where the estimate also
        holds the wheel valid) and set the gate's power limit.  Raises InputError on a
        non-finite ``t_s`` or arrays that are not one value per wheel.
        """
        if not math.isfinite(t_s):
            raise InputError(f"Pipeline.supply_estimate: t_s is not finite ({t_s})")
        # The compiled stages take float64 (and bool) arrays only: anything else that came
        # in (float32 from a recording, integers, lists) is converted once here.
        e = estimate
        # (Unrolled, against a dtype made once: the generator and np.float64's conversion to a
        # dtype cost more than the rest of this method.)
        if not (isinstance(e.slip, np.ndarray) and e.slip.dtype == _F64
                and isinstance(e.normal_load_n, np.ndarray) and e.normal_load_n.dtype == _F64
                and isinstance(e.rolling_radius_m, np.ndarray)
                and e.rolling_radius_m.dtype == _F64
                and isinstance(e.friction_peak, np.ndarray) and e.friction_peak.dtype == _F64
                and isinstance(e.wheel_valid, np.ndarray) and e.wheel_valid.dtype == _BOOL):
            estimate = replace(
                e, slip=np.asarray(e.slip, dtype=float),
                normal_load_n=np.asarray(e.normal_load_n, dtype=float),
                rolling_radius_m=np.asarray(e.rolling_radius_m, dtype=float),
                friction_peak=np.asarray(e.friction_peak, dtype=float),
                wheel_valid=np.asarray(e.wheel_valid, dtype=bool))
        self._accept_estimate(t_s, estimate, wheel_speed_radps)

    def step_from_estimate(self, t_s: float, estimate: Estimate, demand: Demand | None, *,
                           wheel_speed_radps: FloatArray | None = None) -> CycleOutput:
        """One control cycle on an estimate made elsewhere: :meth:`supply_estimate`, then
        the same cycle as :meth:`step` from the inverse dynamics on."""
        self.supply_estimate(t_s, estimate, wheel_speed_radps)
        return self.step(t_s, None, demand)

    # -- pieces of the cycle -------------------------------------------------------------------
    def _take_inputs(self, t_s: float, demand: Demand | None
                     ) -> list[Diagnostic | DeferredDiagnostic]:
        diags: list[Diagnostic | DeferredDiagnostic] = []
        if not math.isfinite(t_s):
            raise InputError(f"Pipeline.step: t_s is not finite ({t_s})")
        if self._last_t_s is not None and t_s < self._last_t_s:
            diags.append(Diagnostic("inputs", WARN, f"time went backwards by "
                                    f"{self._last_t_s - t_s:.6f} s"))
        self._last_t_s = t_s if self._last_t_s is None else max(t_s, self._last_t_s)
        if demand is not None:
            self._take_demand(t_s, demand, diags)
        return diags

    def _cycle(self, t_s: float, diags: list[Diagnostic | DeferredDiagnostic]) -> CycleOutput:
        """Everything after the estimator: inverse dynamics, allocation, gate, monitor."""
        estimate = self._estimate
        if estimate is None:
            # Nothing heard yet: the prior (standstill, static loads, no wheel valid).  The
            # estimator is not stepped with an empty frame, which would make it start from
            # nothing and then distrust the first real wheel speeds.
            estimate = self._prior
        if self._new_estimate:
            self._new_estimate = False
            diags.append(Diagnostic("estimator", WARN, "; ".join(estimate.warnings))
                         if estimate.warnings else _ESTIMATOR_OK)
        settings = self.settings
        # (period_s inline: the same 1 / rate)
        wheel_fresh = (t_s - self._wheel_rx_t_s
                       <= settings.stale_wheel_periods * (1.0 / settings.control_rate_hz))
        demand_fresh = (t_s - self._demand_rx_t_s) <= settings.stale_demand_s

        traction = self._traction(estimate)
        allocation = self._allocate(estimate, traction, diags)
        command = self.gate.apply(t_s, allocation.torque_nm, wheel_fresh=wheel_fresh,
                                  demand_fresh=demand_fresh, wheel_speed_radps=self._wheel_speed)
        if command.safe_state:
            level = STALE if not (wheel_fresh and demand_fresh) else ERROR
            diags.append(Diagnostic("safety_gate", level, "; ".join(command.reasons)))
        else:
            diags.append(_GATE_OK)
        balance, mobility, consumption = self._monitor.evaluate(
            estimate, command.torque_nm, traction.resistance_n, self.gate.max_torque_view)
        return new_record(CycleOutput, {
            "t_s": t_s, "estimate": estimate, "traction": traction, "allocation": allocation,
            "command": command, "balance": balance, "mobility": mobility,
            "consumption_per_km": consumption, "diagnostic_parts": tuple(diags)})

    def _take_demand(self, t_s: float, demand: Demand,
                     diags: list[Diagnostic | DeferredDiagnostic]) -> None:
        force, yaw = demand.force_n, demand.yaw_moment_nm
        if not (math.isfinite(demand.accel_x_mps2) and math.isfinite(demand.yaw_accel_radps2)
                and (force is None or math.isfinite(force))
                and (yaw is None or math.isfinite(yaw))):
            diags.append(Diagnostic("demand", ERROR, "demand rejected: not finite"))
            return
        self._demand = demand
        # Freshness is judged on arrival time, on our clock: the sender's stamp may come
        # from another clock.
        self._demand_rx_t_s = t_s

    def _accept_estimate(self, rx_t_s: float, estimate: Estimate,
                         wheel_speed_radps: FloatArray | None) -> None:
        n = self._n
        # The compiled stages index these without bounds checks.
        if not (estimate.slip.shape == estimate.normal_load_n.shape
                == estimate.rolling_radius_m.shape == estimate.friction_peak.shape
                == estimate.wheel_valid.shape == (n,)):
            raise InputError(f"estimate: per-wheel arrays must have {n} values")
        self._estimate = estimate
        self._new_estimate = True
        if wheel_speed_radps is None:
            return
        speeds = np.asarray(wheel_speed_radps, dtype=float)
        if speeds.shape != (n,):
            raise InputError(f"{speeds.shape} wheel speeds for {n} wheels")
        usable = np.empty(n)
        if usable_wheel_speeds(speeds, estimate.wheel_valid, usable):
            self._wheel_rx_t_s = rx_t_s
            self._wheel_speed = usable

    def _traction(self, estimate: Estimate) -> TractionDemand:
        d = self._demand
        accel = d.accel_x_mps2 if d is not None else 0.0
        yaw_acc = d.yaw_accel_radps2 if d is not None else 0.0
        # A wheel without a finite load estimate carries no rolling resistance.
        traction = cycle_traction(self.vehicle, self._f, estimate.normal_load_n,
                                  estimate.speed_mps, accel, estimate.grade_rad, yaw_acc)
        if d is not None and d.force_n is not None:
            yaw = d.yaw_moment_nm if d.yaw_moment_nm is not None else 0.0
            traction = new_record(TractionDemand, {
                "total_force_n": d.force_n, "inertia_force_n": d.force_n - traction.resistance_n,
                "grade_force_n": traction.grade_force_n,
                "rolling_resistance_n": traction.rolling_resistance_n,
                "air_drag_n": traction.air_drag_n, "yaw_moment_nm": yaw})
        return traction

    def _allocate(self, estimate: Estimate, traction: TractionDemand,
                  diags: list[Diagnostic | DeferredDiagnostic]) -> AllocationResult:
        d = self._demand
        yaw = None
        if d is not None and (d.yaw_moment_nm is not None or d.yaw_accel_radps2 != 0.0):
            yaw = float(traction.yaw_moment_nm)
        base = self._problem_base
        # The estimate's arrays go in as they are (the allocator copies what it stages and
        # writes into none of them; a non-float64 array is converted when staged), and the
        # record is made with new_record: AllocationProblem's __init__ alone costs 6.5 µs.
        problem = new_record(AllocationProblem, {
            "speed_mps": float(estimate.speed_mps),
            "required_force_n": float(traction.total_force_n),
            "normal_load_n": estimate.normal_load_n, "friction": estimate.friction_peak,
            "tire_b": base.tire_b, "tire_c": base.tire_c, "tire_e": base.tire_e,
            "rolling_radius_m": estimate.rolling_radius_m,
            "efficiency_positive": base.efficiency_positive,
            "efficiency_negative": base.efficiency_negative,
            "max_torque_nm": base.max_torque_nm, "min_torque_nm": base.min_torque_nm,
            "max_power_w": base.max_power_w, "y_m": base.y_m, "yaw_moment_nm": yaw,
            "previous_torque_nm": self.gate.last_torque_nm,
            "max_torque_step_nm": self.gate.max_step_up_nm(self.period_s),
            "wheel_speed_radps": self._wheel_speed})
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
        # Formatted only when read (CycleOutput.diagnostics): the result is frozen, and the
        # saturation pattern is taken now (its array could be written into later).
        key = np.asarray(result.saturated, dtype=bool).tobytes()
        # (A module function and plain data: the output stays picklable.)
        diags.append(DeferredDiagnostic(
            "allocator", ALLOCATION_LEVEL.get(result.status, ERROR), allocator_diagnostic,
            (result, key, self.vehicle.wheel_names, self._saturated_text)))
        return result


_IN = "Array(float64, 1, 'A', readonly=True)"


@kernel(f"boolean({_IN}, Array(boolean, 1, 'A', readonly=True), float64[:])")
def usable_wheel_speeds(speed_radps: npt.NDArray[np.float64], valid: npt.NDArray[np.bool_],
                        out_radps: npt.NDArray[np.float64]) -> bool:
    """``out_radps`` = the speeds with 0 where not finite (what the gate and the allocator
    get); True when at least one wheel has a finite speed and a valid state, i.e. when the
    wheel states count as fresh."""
    n = out_radps.shape[0]
    if speed_radps.shape[0] != n or valid.shape[0] != n:
        raise InputError("usable_wheel_speeds: one speed and one flag per wheel needed")
    any_usable = False
    for i in range(n):
        w = speed_radps[i]
        finite = np.isfinite(w)
        out_radps[i] = w if finite else 0.0
        any_usable = any_usable or (finite and valid[i])
    return any_usable
