"""The replay engine: recorded samples → the vehicle's control cycle → outputs and totals.

It drives :class:`~wheel_power_manager.pipeline.Pipeline` exactly as the live node does: a
timer at ``control_rate_hz`` on the (bag) clock; every tick the samples received since the
previous tick form one SensorFrame.  Several pipelines see the same samples — the chosen
strategy (its outputs are what a replay records) and the comparison strategies (optimal
split, a baseline) — so "what would the optimal split have done" is one pass.  A comparison
strategy with a baseline allocator runs its cycle in one call on the shared estimate
(compare_step.py), and its records are made only if an observer reads them
(``CycleRecord.outputs``): its books take the kernel's numbers.

Open loop: the recording does not react to the replayed commands, so each strategy is judged
on the motion that was recorded.  The demand is the bag's demand topic (``"recorded"``, what
the vehicle's suite was asked), the total force of the measured wheel torques (``"torques"``:
the same traction as the recorded driveline, split differently — the like-for-like energy
comparison), or the recorded motion (``"motion"``: the estimated acceleration, low-pass
filtered, for passive recordings).

Time comes from the samples only: the same input gives the same output, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import NamedTuple, cast

import numpy as np

from ..compare_step import ComparisonStep, LazyCycle, comparison_step_for
from ..core.efficiency import PowerBalance
from ..core.terrain import TerrainSpec
from ..core.types import AllocationStatus, Demand, Estimate, SensorFrame, new_record
from ..core.vehicle import VehicleParams
from ..errors import InputError, WpmError
from ..pipeline import CycleOutput, Pipeline, PipelineSettings
from ..pipeline_types import CycleOutputs, LazyOutput
from . import kernels as wk
from .events import DemandSample, GroundSpeedSample, ImuSample, InputEvent, WheelSample
from .frames import FrameAssembler
from .kernels import EPS_W as EPS_W
from .kernels import cycle_books, measured_force
from .metrics import (
    EnergyMeter,
    EnergyTotals,
    MobilityEvent,
    MobilityTracker,
    PackedEnergyMeter,
    SlipSummary,
    SlipTracker,
)

DEMAND_MODES = ("auto", "recorded", "torques", "motion")
#: name of the row judging the recorded torques
RECORDED = "recorded"
_OPTIMAL = AllocationStatus.OPTIMAL
_BASELINE = AllocationStatus.BASELINE
_SATURATED = AllocationStatus.SATURATED


def balance_record(b: list[float]) -> PowerBalance:
    """PowerBalance(*b) (kernels.B_* order) without its generated __init__ (the same
    record: test_replay_records); a dict display costs half of dict(zip(...))."""
    return new_record(PowerBalance, {
        "wheel_input_w": b[0], "slip_loss_w": b[1], "rolling_loss_w": b[2], "output_w": b[3],
        "driveline_loss_w": b[4], "transmission_loss_w": b[5], "engine_w": b[6],
        "slip_efficiency": b[7], "driveline_efficiency": b[8]})


@dataclass(frozen=True)
class ReplaySettings:
    #: the strategy whose outputs are recorded (what-if runs change it)
    strategy: str = "optimal"
    #: comparison strategies run alongside (the optimal split is always among them)
    baselines: tuple[str, ...] = ("equal_torque",)
    #: "recorded": demand messages from the bag; "torques": the measured torques' total
    #: force; "motion": the recorded motion; "auto": the caller resolves it
    demand: str = "motion"
    motion_tau_s: float = 0.2
    #: a silence longer than this (s) in the recording restarts the control clock
    max_gap_s: float = 2.0
    #: measured torques older than this (s) are not used for the recorded row
    torque_fresh_s: float = 0.1
    pipeline: PipelineSettings = field(default_factory=PipelineSettings)

    def __post_init__(self) -> None:
        if self.demand not in DEMAND_MODES:
            raise InputError(f"demand must be one of {DEMAND_MODES}, got {self.demand!r}")
        for name in ("motion_tau_s", "max_gap_s", "torque_fresh_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InputError(f"ReplaySettings.{name} must be finite and > 0, got {v}")

    @property
    def strategies(self) -> tuple[str, ...]:
        """The primary strategy first, then the comparisons, without repeats."""
        out = [self.strategy]
        for s in ("optimal", *self.baselines):
            if s not in out:
                out.append(s)
        return tuple(out)


class CycleRecord(NamedTuple):
    """One control cycle of the replay."""

    t_s: float
    dt_s: float
    frame: SensorFrame | None
    demand: Demand | None
    #: the primary strategy's cycle (recorded to the output bag)
    primary: CycleOutput
    #: every strategy's cycle by name (the primary included; a comparison strategy's records
    #: may be made when first read: pipeline_types.CycleOutputs)
    outputs: Mapping[str, CycleOutput]
    #: power balance of the recorded (measured) torques, when fresh ones exist
    recorded: PowerBalance | None


@dataclass(frozen=True)
class EngineSummary:
    strategy: str
    demand_source: str
    first_t_s: float
    last_t_s: float
    cycles: int
    totals: Mapping[str, EnergyTotals]
    slips: SlipSummary
    mobility_events: tuple[MobilityEvent, ...]
    mobility_event_count: int
    notes: tuple[str, ...]


class ReplayEngine:
    """Push samples in time order with :meth:`push`, then call :meth:`finish`."""

    def __init__(self, vehicle: VehicleParams, terrain: TerrainSpec,
                 settings: ReplaySettings | None = None,
                 on_cycle: Callable[[CycleRecord], None] | None = None) -> None:
        self.vehicle = vehicle
        self.terrain = terrain
        self.settings = settings or ReplaySettings()
        if self.settings.demand == "auto":
            raise InputError("resolve demand='auto' to a demand source before replaying")
        self.on_cycle = on_cycle
        ps = self.settings.pipeline
        self.pipelines = {name: Pipeline(vehicle, terrain, replace(ps, strategy=name))
                          for name in self.settings.strategies}
        self.period_s = 1.0 / ps.control_rate_hz
        # Open loop, an estimator sees only the recording (no applied torques): every
        # strategy's estimator would make the same estimate from the same frames, so the
        # first pipeline's estimate is given to the others (bit for bit what they would make).
        self._share_estimate = not ps.closed_loop
        n = vehicle.n_wheels
        e = vehicle.energy
        # The workspace of the per-cycle kernel (kernels.cycle_books): the held torques, the
        # slip statistics and the recorded meter are views of it, the vehicle's constants
        # and the parameters are rows of it, so a cycle hands it over as one argument.
        names = list(self.pipelines)
        k = len(names)
        ws = np.zeros((wk.N_WORKSPACE + k, max(n, wk.N_METER, wk.N_BALANCE, wk.N_PARAMS,
                                               wk.N_METER_ROW * k)))
        for row, values in ((wk.W_RADIUS, vehicle.rolling_radius_m),
                            (wk.W_ROLLING, terrain.rolling_resistance),
                            (wk.W_EFF_POS, vehicle.efficiency_positive),
                            (wk.W_EFF_NEG, vehicle.efficiency_negative)):
            ws[row, :n] = values
        self._eta_source = (e.transmission_efficiency if e.kind == "fuel"
                            else e.drive_efficiency)
        self._ws = ws
        self.frames = FrameAssembler(n, ws[wk.W_HELD, :n])
        #: each strategy's meter; its sums are a workspace row, added by the cycle's kernel
        self.meters: dict[str, EnergyMeter] = {
            name: PackedEnergyMeter(e, ws[wk.W_STRATEGY + i, :wk.N_METER])
            for i, name in enumerate(names)}
        #: a strategy's index in the kernel's input slots, and an empty slot
        self._slot = {name: float(i) for i, name in enumerate(names)}
        self._empty_slot = [-1.0] + [0.0] * (wk.N_METER_ROW - 1)
        self._input = ws[wk.W_INPUT, :wk.N_METER_ROW * k]
        #: the recorded torques' meter: its sums are added by the engine's one kernel call
        self.recorded_meter = PackedEnergyMeter(vehicle.energy, ws[wk.W_METER, :wk.N_METER])
        self.slips = SlipTracker(vehicle.wheel_names,
                                 state=ws[wk.W_SLIP:wk.W_SLIP + wk.N_SLIP_STATE, :n])
        ws[wk.W_PARAMS, :wk.N_PARAMS] = (self.period_s, self._eta_source,
                                         float(e.kind == "electric"), self.slips.threshold, n,
                                         k)
        self._balance = ws[wk.W_BALANCE, :wk.N_BALANCE]
        self.mobility = MobilityTracker()
        self.notes: list[str] = []
        self._errors: dict[str, int] = {}
        self._anchor_s: float | None = None
        self._k = 0
        self._last_event_s = -math.inf
        self._first_cycle_s = math.nan
        self._last_cycle_s = math.nan
        self._cycles = 0
        self._pending_demand: Demand | None = None
        self._motion_accel = 0.0
        self._last_primary: CycleOutput | None = None
        # The open-loop comparison strategies with a baseline allocator: their cycle on the
        # shared estimate in one call, their records made only when an observer reads them
        # (compare_step.ComparisonStep.compare, which declines to the usual calls where
        # they would not take the fast paths).
        self._lazy: dict[str, tuple[ComparisonStep, float]] = {}
        if self._share_estimate:
            for name in names[1:]:  # (the first is the recorded strategy's)
                step = comparison_step_for(self.pipelines[name])
                if step is not None:
                    self._lazy[name] = (step, self._slot[name])

    # -- input -------------------------------------------------------------------------------
    def push(self, event: InputEvent) -> None:
        """Feed one sample (non-decreasing ``t_s``); runs the cycles due before it."""
        t = event.t_s
        if not math.isfinite(t):
            raise InputError(f"sample time is not finite ({t})")
        last = self._last_event_s
        if t < last:
            raise InputError(f"sample at {t:.6f} s is before the previous one at "
                             f"{last:.6f} s")
        if self._anchor_s is None:
            self._anchor_s, self._k = t, 1
        elif t - last > self.settings.max_gap_s:
            self._run_until(last + self.settings.max_gap_s)
            self.notes.append(f"gap of {t - last:.1f} s in the recording at "
                              f"{last:.3f} s: the control clock restarts")
            self._anchor_s, self._k = t, 1
        if self._anchor_s + self._k * self.period_s < t:  # a cycle is due (_run_until's test)
            self._run_until(t)
        self._last_event_s = t
        if isinstance(event, WheelSample):
            self.frames.add_wheels(event)
        elif isinstance(event, ImuSample):
            self.frames.add_imu(event)
        elif isinstance(event, GroundSpeedSample):
            self.frames.add_ground_speed(event)
        elif isinstance(event, DemandSample) and self.settings.demand == "recorded":
            self._pending_demand = event.demand

    def finish(self) -> EngineSummary:
        """Run the cycle due at the last sample and close the open events."""
        if self._anchor_s is not None:
            self._run_until(self._last_event_s + 1e-9)
        self.mobility.finish()
        totals = {name: m.result() for name, m in self.meters.items()}
        rec = self.recorded_meter.result()
        if rec.cycles:
            totals[RECORDED] = rec
        notes = list(self.notes)
        notes += [f"{name}: {n} cycles failed" for name, n in sorted(self._errors.items())]
        return EngineSummary(
            strategy=self.settings.strategy, demand_source=self.settings.demand,
            first_t_s=self._first_cycle_s, last_t_s=self._last_cycle_s, cycles=self._cycles,
            totals=totals, slips=self.slips.result(),
            mobility_events=tuple(self.mobility.events),
            mobility_event_count=self.mobility.count, notes=tuple(notes))

    # -- cycles ------------------------------------------------------------------------------
    def _run_until(self, t_s: float) -> None:
        assert self._anchor_s is not None
        while True:
            t_k = self._anchor_s + self._k * self.period_s
            if t_k >= t_s:
                return
            self._cycle(t_k)
            self._k += 1

    def _demand(self, t_s: float) -> Demand | None:
        if self.settings.demand == "recorded":
            d, self._pending_demand = self._pending_demand, None
            return d
        if self.settings.demand == "torques":
            force = self._measured_force_n(t_s)
            if force is None:
                return None  # no fresh torques: the demand goes stale, as it would live
            return Demand(t_s=t_s, force_n=force)
        prev = self._last_primary
        if prev is not None and math.isfinite(prev.estimate.accel_mps2):
            a = self.period_s / (self.settings.motion_tau_s + self.period_s)
            self._motion_accel += a * (prev.estimate.accel_mps2 - self._motion_accel)
        # Demand(t_s=t_s, accel_x_mps2=...) without its generated __init__ (the same record:
        # test_replay_records)
        return new_record(Demand, {"t_s": t_s, "accel_x_mps2": self._motion_accel,
                                   "yaw_accel_radps2": 0.0, "force_n": None,
                                   "yaw_moment_nm": None})

    def _cycle(self, t_s: float) -> None:
        frame = self.frames.take()
        demand = self._demand(t_s)
        outputs: dict[str, CycleOutput | LazyCycle] = {}
        estimate: Estimate | None = None
        lazy = self._lazy
        for name, p in self.pipelines.items():
            try:
                if estimate is None or frame is None:
                    out = p.step(t_s, frame, demand)
                    if frame is not None and self._share_estimate:
                        estimate = out.estimate
                else:
                    # The same frame, no applied torques: the same estimate, made once.
                    fused = lazy.get(name)
                    if fused is not None:  # the two calls below, the records when read
                        cycle = fused[0].compare(p, t_s, frame.t_s, estimate,
                                                 frame.wheel_speed_radps, demand, fused[1])
                        if cycle is not None:
                            outputs[name] = cycle
                            continue
                    p.supply_estimate(frame.t_s, estimate, frame.wheel_speed_radps)
                    out = p.step(t_s, None, demand)
                outputs[name] = out
            except WpmError as exc:
                n = self._errors.get(name, 0)
                if n == 0:
                    self.notes.append(f"{name}: cycle at {t_s:.3f} s failed: {exc}")
                self._errors[name] = n + 1
        primary = outputs.get(self.settings.strategy)
        if primary is None:
            return
        assert isinstance(primary, CycleOutput)  # (never a lazy one)
        dt = self.period_s
        self._cycles += 1
        if self._cycles == 1:
            self._first_cycle_s = t_s
        self._last_cycle_s = t_s
        # Each strategy is judged on its pipeline's estimate (closed loop its own estimator,
        # which sees its applied torques; open loop the shared one), so a strategy's totals
        # do not depend on which one is recorded; the recorded torques are judged with the
        # optimal pipeline's estimate.
        # (EnergyMeter.add's numbers into the kernel's input slots; the sums are made in
        # cycle_books, the rare cycle counts here)
        x: list[float] = []
        slot = self._slot
        for name, entry in outputs.items():
            if isinstance(entry, LazyCycle):  # (its numbers in the slot's order)
                x += entry.books
                if entry.status is not _BASELINE or entry.safe_state:
                    self.meters[name].count(entry.status, entry.safe_state)
                continue
            b = entry.balance
            alloc = entry.allocation
            x += (slot[name], entry.estimate.speed_mps, b.engine_w, b.wheel_input_w,
                  b.output_w, b.slip_loss_w, b.driveline_loss_w, b.rolling_loss_w,
                  alloc.unallocated_force_n)
            status, safe = alloc.status, entry.command.safe_state
            if (status is not _OPTIMAL and status is not _BASELINE) or safe:
                self.meters[name].count(status, safe)
        if len(outputs) < len(slot):
            x += self._empty_slot * (len(slot) - len(outputs))
        self._input[:] = x
        # The recorded torques (judged with the optimal pipeline's estimate) and the
        # primary's slips: one kernel call for their sums.
        ref = outputs.get("optimal", primary).estimate  # (a lazy one's too: its estimate)
        est = primary.estimate
        recorded = None
        if cycle_books(self._ws, self.vehicle.driven,
                       not t_s - self.frames.held_torque_t_s > self.settings.torque_fresh_s,
                       ref.rolling_radius_m, ref.slip, ref.normal_load_n, ref.speed_mps,
                       est.slip, est.wheel_valid):
            recorded = balance_record(self._balance.tolist())
        self.slips.time_s += dt
        alloc = primary.allocation
        self.mobility.add(t_s, primary.mobility.p_x, primary.mobility.p_mu,
                          alloc.status == _SATURATED, alloc.unallocated_force_n)
        self._last_primary = primary
        if self.on_cycle is not None:
            entries = cast("dict[str, CycleOutput | LazyOutput]", outputs)
            self.on_cycle(CycleRecord(t_s, dt, frame, demand, primary, CycleOutputs(entries),
                                      recorded))

    def _measured_force_n(self, t_s: float) -> float | None:
        """Σ T_i / r_i of the fresh measured torques (nominal radii), N."""
        if t_s - self.frames.held_torque_t_s > self.settings.torque_fresh_s:
            return None
        force = measured_force(self.frames.held_torque_nm, self.vehicle.driven,
                               self.vehicle.rolling_radius_m)
        return None if math.isnan(force) else force
