"""One control cycle: sensors → estimate → inverse dynamics → allocation → safety gate.

This is the whole control path, and it runs in one process with no DDS hop: the ROS nodes,
the simulator, bag replay and the benchmarks all call :meth:`Pipeline.step`.  The clock is
the caller's (``t_s``); nothing here reads time or does I/O.

The split deployment estimates in another process: :meth:`Pipeline.step_from_estimate` (or
:meth:`Pipeline.supply_estimate` followed by ``step(t_s, None, demand)``) runs the same cycle
on an estimate made elsewhere.

Each step has its Python form (``_accept_estimate``, ``_traction``, ``SafetyGate.apply``,
``CycleMonitor.evaluate``) and, for the usual case, a fused compiled form (pipeline_kernels,
cycle_tail.py: the intake with the inverse dynamics, the gate with the monitor); the cycle
after the intake is one call for a baseline allocator (baseline_step.py), and with it for
the optimal one (optimal_step.py).  A fused form that declines (odd types, wrong lengths,
anything not finite where it matters) changes nothing and the Python form runs, deciding
and raising as it always did; test_pipeline_fast compares the two bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .allocation import build_problem, make_allocator
from .baseline_step import baseline_step_for
from .core.dynamics import TractionDemand
from .core.terrain import TerrainSpec
from .core.types import (
    AllocationProblem,
    AllocationResult,
    Demand,
    Estimate,
    SensorFrame,
    TorqueCommand,
)
from .core.vehicle import FloatArray, VehicleParams
from .cycle_tail import (
    CycleTail,
    failed_allocation,
    traction_fast,
    traction_python,
    traction_record,
)
from .diagnostics import (
    ALLOCATION_LEVEL,
    ERROR,
    OK,
    STALE,
    WARN,
    DeferredDiagnostic,
    Diagnostic,
    allocator_diagnostic,
)
from .errors import InputError, WpmError
from .estimation import WheelStateEstimator
from .estimation.fallback import prior_estimate
from .monitor import CycleMonitor
from .optimal_step import OptimalStep, optimal_step_for
from .pipeline_kernels import (
    ACCEPT_BAD_ESTIMATE,
    ACCEPT_BAD_SPEEDS,
    ACCEPT_FRESH,
    accept_and_traction,
    accept_kernel,
    usable_wheel_speeds,
)
from .pipeline_types import CycleOutput, PipelineSettings, float_estimate
from .safety import GateSettings, SafetyGate

__all__ = ["CycleOutput", "Pipeline", "PipelineSettings", "usable_wheel_speeds"]

# The usual cycle's diagnostics are the same every time: one immutable record each.
_ESTIMATOR_OK = Diagnostic("estimator", OK, "all wheels valid")
_GATE_OK = Diagnostic("safety_gate", OK, "torque enabled")
#: stands in for the wheel speeds when none are known (the kernels do not read it then)
_NO_SPEEDS = np.zeros(0)
Allocate = Callable[[AllocationProblem], AllocationResult]
# new_record written out in the cycle (see cycle_tail.py)
_new = object.__new__
_set = object.__setattr__


class Pipeline:
    """The product's control cycle for one vehicle on one (prior) terrain."""

    #: the cycle's fused calls; False runs every step's Python path (_accept_estimate,
    #: _traction, SafetyGate.apply, CycleMonitor.evaluate), which the tests compare them with
    _fast_paths = True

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
        # limits, y, tyre constants), made once by build_problem (29 µs a call): the cycles'
        # problems (frozen, never written into) share these arrays.
        self._problem_base = build_problem(
            vehicle, speed_mps=0.0, required_force_n=0.0,
            normal_load_n=self._prior.normal_load_n, friction=self._prior.friction_peak,
            tire_b=terrain.tire_b, tire_c=terrain.tire_c, tire_e=terrain.tire_e,
            rolling_radius_m=self._prior.rolling_radius_m)
        b = self._problem_base
        self._problem_consts = (b.tire_b, b.tire_c, b.tire_e, b.efficiency_positive,
                                b.efficiency_negative, b.max_torque_nm, b.min_torque_nm,
                                b.max_power_w, b.y_m)
        # Constant per cycle (the settings are fixed: the estimator, the allocator and the
        # gate were built from them), so worked out once, as the cycle did each time.
        st = self.settings
        self._period = 1.0 / st.control_rate_hz
        self._stale_wheel_s = st.stale_wheel_periods * (1.0 / st.control_rate_hz)
        self._stale_demand_s = st.stale_demand_s
        self._closed_loop = st.closed_loop
        self._vehicle_consts = np.array([vehicle.mass_kg, vehicle.rotating_mass_factor,
                                         vehicle.air_density_kgpm3, vehicle.drag_area_m2,
                                         vehicle.yaw_inertia_kgm2], dtype=float)
        self._vehicle_consts.setflags(write=False)
        self._tail = CycleTail(self._monitor, self._n)
        self._step_settings: GateSettings | None = None
        self._step_key: tuple[float, float] | None = None
        #: the one-call cycle for a baseline or the optimal allocator, else None
        self._baseline_step = baseline_step_for(self)
        self._optimal_step = optimal_step_for(self)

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
        last_in = self._last_t_s  # (_take_inputs' usual case written out: nothing to take)
        if demand is None and last_in is not None and last_in <= t_s and math.isfinite(t_s):
            diags: list[Diagnostic | DeferredDiagnostic] = []
            self._last_t_s = t_s
        else:
            diags = self._take_inputs(t_s, demand)
        # the one-call cycle while the allocator is still the one it was made for
        fused = (self._baseline_step or self._optimal_step) if self._fast_paths else None
        if fused is not None and not fused.usable(self.allocator):
            fused = None
        traction = None
        if frame is not None:
            applied = self.gate.last_torque_nm if self._closed_loop else None
            estimate = self.estimator.step(frame, applied_torque_nm=applied)
            speeds = frame.wheel_speed_radps
            if isinstance(fused, OptimalStep):  # the intake too in its call
                out = fused.run(self, t_s, diags, (frame.t_s, estimate, speeds))
                return self._cycle(t_s, diags, None) if out is None else out
            accepted = False
            if self._fast_paths:  # the inverse dynamics in the same call (or in fused's)
                accepted, traction = self._accept_fast(frame.t_s, estimate, speeds,
                                                       fused is None)
            if not accepted:
                self._accept_estimate(frame.t_s, estimate, speeds)
        out = fused.run(self, t_s, diags) if fused is not None else None
        return self._cycle(t_s, diags, traction) if out is None else out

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
        # float64 (and bool) arrays, the usual case, are checked and taken in one kernel
        # call; anything else is converted below first.
        if self._fast_paths and self._accept_fast(t_s, estimate, wheel_speed_radps, False)[0]:
            return
        # The compiled stages take float64 (and bool) arrays only: anything else that came
        # in (float32 from a recording, integers, lists) is converted once here.
        estimate = float_estimate(estimate)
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

    def _cycle(self, t_s: float, diags: list[Diagnostic | DeferredDiagnostic],
               traction: TractionDemand | None, finish: Allocate | None = None) -> CycleOutput:
        """Everything after the estimator: inverse dynamics (``traction`` when already made
        on this cycle's estimate and demand), allocation, gate, monitor."""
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
        wheel_fresh = (t_s - self._wheel_rx_t_s) <= self._stale_wheel_s
        demand_fresh = (t_s - self._demand_rx_t_s) <= self._stale_demand_s

        fast = self._fast_paths
        if traction is None and fast:
            traction = traction_fast(self._f, self._vehicle_consts, self._demand, estimate)
        if traction is None:  # something not finite or not a float: raises as it did
            traction = self._traction(estimate)
        allocation = self._allocate(estimate, traction, diags, finish)
        speeds = self._wheel_speed
        tail = (self._tail.run(self.gate, t_s, allocation.torque_nm, speeds, estimate,
                               traction.resistance_n, wheel_fresh, demand_fresh)
                if fast else None)
        if tail is None:
            command = self.gate.apply(t_s, allocation.torque_nm, wheel_fresh=wheel_fresh,
                                      demand_fresh=demand_fresh, wheel_speed_radps=speeds)
            balance, mobility, consumption = self._monitor.evaluate(
                estimate, command.torque_nm, traction.resistance_n, self.gate.max_torque_view)
        else:
            command, balance, mobility, consumption = tail
        if command.safe_state:
            level = STALE if not (wheel_fresh and demand_fresh) else ERROR
            diags.append(Diagnostic("safety_gate", level, "; ".join(command.reasons)))
        else:
            diags.append(_GATE_OK)
        out = _new(CycleOutput)
        _set(out, "__dict__", {
            "t_s": t_s, "estimate": estimate, "traction": traction, "allocation": allocation,
            "command": command, "balance": balance, "mobility": mobility,
            "consumption_per_km": consumption, "diagnostic_parts": tuple(diags)})
        return out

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

    def _accept_fast(self, rx_t_s: float, estimate: Estimate,
                     wheel_speed_radps: FloatArray | None, with_traction: bool
                     ) -> tuple[bool, TractionDemand | None]:
        """:meth:`_accept_estimate` in one kernel call for float64 (and bool) arrays, with
        the inverse dynamics on it and the current demand when ``with_traction`` (None where
        that declines).  (False, None), with nothing changed, for anything else: the caller
        converts and takes :meth:`_accept_estimate`."""
        e = estimate
        has_speeds = wheel_speed_radps is not None
        speeds = _NO_SPEEDS if wheel_speed_radps is None else wheel_speed_radps
        usable = np.empty(self._n)
        d = self._demand
        try:
            if with_traction:
                v = accept_and_traction(
                    e.slip, e.normal_load_n, e.rolling_radius_m, e.friction_peak,
                    e.wheel_valid, has_speeds, speeds, usable, self._f, e.speed_mps,
                    d.accel_x_mps2 if d is not None else 0.0, e.grade_rad,
                    d.yaw_accel_radps2 if d is not None else 0.0, self._vehicle_consts)
                code = int(v[0])
            else:
                code = accept_kernel(e.slip, e.normal_load_n, e.rolling_radius_m,
                                     e.friction_peak, e.wheel_valid, has_speeds, speeds, usable)
        except TypeError:  # the dispatch refused the types: nothing ran
            return False, None
        if code == ACCEPT_BAD_ESTIMATE:
            raise InputError(f"estimate: per-wheel arrays must have {self._n} values")
        self._estimate = estimate
        self._new_estimate = True
        if code == ACCEPT_FRESH:
            self._wheel_rx_t_s = rx_t_s
            self._wheel_speed = usable
        elif code == ACCEPT_BAD_SPEEDS:
            raise InputError(f"{speeds.shape} wheel speeds for {self._n} wheels")
        return True, traction_record(d, v, 1) if with_traction else None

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
        return traction_python(self.vehicle, self._f, self._demand, estimate)

    def _rate_step(self) -> FloatArray:
        """The gate's rate step for our period as step_up_view makes it, checked by its key."""
        gate = self.gate
        st = gate.settings
        if st is not self._step_settings:
            self._step_settings = st
            self._step_key = (min(max(self._period, 0.0), st.max_dt_s), st.ramp_up_time_s)
        return (gate._step_up if gate._step_up_key == self._step_key
                else gate.step_up_view(self._period))

    def _allocate(self, estimate: Estimate, traction: TractionDemand,
                  diags: list[Diagnostic | DeferredDiagnostic], finish: Allocate | None = None
                  ) -> AllocationResult:
        # (``finish``: in place of the allocator, the end of a cycle run by optimal_step.py)
        d = self._demand
        yaw = None
        if d is not None and (d.yaw_moment_nm is not None or d.yaw_accel_radps2 != 0.0):
            yaw = float(traction.yaw_moment_nm)
        tire_b, tire_c, tire_e, eta_pos, eta_neg, t_max, t_min, p_max, y_m = self._problem_consts
        gate = self.gate
        step = self._rate_step()
        # The estimate's arrays go in as they are (the allocator copies what it stages and
        # writes into none of them; a non-float64 array is converted when staged), and the
        # record is made with new_record: AllocationProblem's __init__ alone costs 6.5 µs.
        # The rate step is the gate's own array (replaced, never written, when it changes).
        problem = _new(AllocationProblem)
        _set(problem, "__dict__", {
            "speed_mps": float(estimate.speed_mps),
            "required_force_n": float(traction.total_force_n),
            "normal_load_n": estimate.normal_load_n, "friction": estimate.friction_peak,
            "tire_b": tire_b, "tire_c": tire_c, "tire_e": tire_e,
            "rolling_radius_m": estimate.rolling_radius_m,
            "efficiency_positive": eta_pos, "efficiency_negative": eta_neg,
            "max_torque_nm": t_max, "min_torque_nm": t_min, "max_power_w": p_max, "y_m": y_m,
            "yaw_moment_nm": yaw, "previous_torque_nm": gate._last.copy(),
            "max_torque_step_nm": step,
            "wheel_speed_radps": self._wheel_speed})
        try:
            result = (self.allocator.allocate if finish is None else finish)(problem)
        except WpmError as exc:
            # The gate gets zeros and ramps down; the status says why.
            diags.append(Diagnostic("allocator", ERROR, f"allocation failed: {exc}"))
            return failed_allocation(self._n, traction.total_force_n, str(exc))
        # Formatted only when read (CycleOutput.diagnostics): the result is frozen, and the
        # saturation pattern is taken now (its array could be written into later).
        key = np.asarray(result.saturated, dtype=bool).tobytes()
        # (A module function and plain data: the output stays picklable.)
        diags.append(DeferredDiagnostic(
            "allocator", ALLOCATION_LEVEL.get(result.status, ERROR), allocator_diagnostic,
            (result, key, self.vehicle.wheel_names, self._saturated_text)))
        return result

