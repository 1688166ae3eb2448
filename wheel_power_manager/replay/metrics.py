"""What a replay adds up: energy per distance and efficiencies per strategy, wheel slips and
mobility events.  Sums only (no per-cycle storage), so memory stays flat over long drives,
and the totals of several bags add up into one merged report.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field, fields

import numpy as np

from ..core.efficiency import PowerBalance
from ..core.types import AllocationStatus
from ..core.vehicle import BoolArray, EnergySource, FloatArray
from .kernels import (
    N_BALANCE,
    N_METER,
    N_METER_ROW,
    N_SLIP_STATE,
    S_EVENTS,
    S_MAX,
    S_OVER_S,
    S_SUM,
    meter_add,
    meter_rows,
    track_slips,
)

#: a mobility index below this is reported as an event (0 = limit of mobility)
MOBILITY_MARGIN = 0.1
#: a wheel slipping more than this is a slip event
SLIP_EVENT = 0.2
#: events kept in a report; more are only counted
MAX_EVENTS = 200
_OPTIMAL = AllocationStatus.OPTIMAL
_SATURATED = AllocationStatus.SATURATED
_FALLBACK = AllocationStatus.FALLBACK


@dataclass(frozen=True)
class EnergyTotals:
    """Time integrals of one strategy's power balance (J, m, s) and cycle counts."""

    duration_s: float = 0.0
    distance_m: float = 0.0
    #: energy the source (engine or battery) delivers; traction only for a fuel source
    source_j: float = 0.0
    wheel_input_j: float = 0.0
    output_j: float = 0.0
    slip_loss_j: float = 0.0
    driveline_loss_j: float = 0.0
    rolling_loss_j: float = 0.0
    #: traction the strategy did not deliver, |unallocated force| × speed, integrated
    unmet_j: float = 0.0
    cycles: int = 0
    saturated_cycles: int = 0
    fallback_cycles: int = 0
    safe_state_cycles: int = 0

    def __add__(self, other: EnergyTotals) -> EnergyTotals:
        return EnergyTotals(*(getattr(self, f.name) + getattr(other, f.name)
                              for f in fields(self)))

    @property
    def distance_km(self) -> float:
        return self.distance_m / 1000.0

    def consumption_per_km(self, energy: EnergySource) -> float:
        """g/km for a fuel source (g_e × energy), Wh/km for electric; NaN without distance."""
        if self.distance_m < 1.0:
            return float("nan")
        if energy.kind == "fuel":
            grams = energy.specific_fuel_consumption_gpkwh * self.source_j / 3.6e6
            return grams / self.distance_km
        return self.source_j / 3600.0 / self.distance_km

    @property
    def traction_j(self) -> float:
        """Σ F_x V_x integrated: the traction work done on the vehicle (traction phases)."""
        return self.wheel_input_j - self.slip_loss_j

    @property
    def source_per_traction(self) -> float:
        """Source energy per unit of traction work: what the split costs, independent of how
        much traction a strategy delivered (lower is better)."""
        return self.source_j / self.traction_j if self.traction_j > 0.0 else float("nan")

    @property
    def running_gear_efficiency(self) -> float:
        """Useful traction energy over wheel input energy (traction phases)."""
        return self.output_j / self.wheel_input_j if self.wheel_input_j > 0.0 else float("nan")

    @property
    def slip_efficiency(self) -> float:
        return (1.0 - self.slip_loss_j / self.wheel_input_j if self.wheel_input_j > 0.0
                else float("nan"))

    @property
    def driveline_efficiency(self) -> float:
        total = self.wheel_input_j + self.driveline_loss_j
        return self.wheel_input_j / total if total > 0.0 else float("nan")


class EnergyMeter:
    """Integrates one strategy's :class:`PowerBalance` over the cycles of a replay.

    A cycle's numbers are appended to a flat buffer (one C call) and summed by a kernel
    (kernels.meter_rows: the Python form's operations, in cycle order) every
    :attr:`CHUNK` cycles and when the result is read."""

    #: cycles buffered before they are summed (bounded memory: 18 kB)
    CHUNK = 256

    def __init__(self, energy: EnergySource) -> None:
        self.energy = energy
        self.totals = EnergyTotals()
        self._electric = energy.kind == "electric"
        #: the nine integrals (EnergyTotals' order) and the cycle count: kernels.N_METER
        self.sums = np.zeros(N_METER)
        self._pending = array("d")
        self._limit = self.CHUNK * N_METER_ROW
        #: cycles saturated, fell back, in the safe state (index 0 unused)
        self._counts = [0, 0, 0, 0]

    def add(self, dt_s: float, speed_mps: float, b: PowerBalance,
            status: AllocationStatus | None = None, safe_state: bool = False,
            unmet_force_n: float = 0.0) -> None:
        p = self._pending
        # the kernels.meter_rows row
        p.extend((dt_s, speed_mps, b.engine_w, b.wheel_input_w, b.output_w, b.slip_loss_w,
                  b.driveline_loss_w, b.rolling_loss_w, unmet_force_n))
        if len(p) >= self._limit:
            self.flush()
        self.count(status, safe_state)

    def count(self, status: AllocationStatus | None, safe_state: bool) -> None:
        """The cycle counts of one cycle (its sums added elsewhere, e.g. by the engine's
        kernel into :attr:`sums`)."""
        if status is not None and status is not _OPTIMAL:
            c = self._counts
            if status == _SATURATED:
                c[1] += 1
            elif status == _FALLBACK:
                c[2] += 1
        if safe_state:
            self._counts[3] += 1

    def flush(self) -> None:
        """Sum the buffered cycles."""
        p = self._pending
        if p:
            rows = np.frombuffer(p, dtype=np.float64)
            meter_rows(self.sums, self._electric, rows)
            del rows  # the buffer's export, before the array shrinks
            del p[:]

    def result(self) -> EnergyTotals:
        self.flush()
        a, c = self.sums.tolist(), self._counts
        return EnergyTotals(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], int(a[9]),
                            c[1], c[2], c[3])


class PackedEnergyMeter(EnergyMeter):
    """An :class:`EnergyMeter` that sums each cycle at once, into :attr:`sums` (a view the
    caller may give, e.g. of the engine's workspace, so that a kernel adds to it)."""

    def __init__(self, energy: EnergySource, sums: FloatArray | None = None) -> None:
        super().__init__(energy)
        if sums is not None:
            sums[:] = 0.0
            self.sums = sums
        self._b = np.empty(N_BALANCE)

    def add(self, dt_s: float, speed_mps: float, b: PowerBalance,
            status: AllocationStatus | None = None, safe_state: bool = False,
            unmet_force_n: float = 0.0) -> None:
        self._b[:] = astuple_balance(b)
        meter_add(self.sums, self._electric, dt_s, speed_mps, self._b, unmet_force_n)
        self.count(status, safe_state)


def astuple_balance(b: PowerBalance) -> tuple[float, ...]:
    """The balance's fields in their order (kernels.B_*)."""
    return (b.wheel_input_w, b.slip_loss_w, b.rolling_loss_w, b.output_w, b.driveline_loss_w,
            b.transmission_loss_w, b.engine_w, b.slip_efficiency, b.driveline_efficiency)


@dataclass(frozen=True)
class MobilityEvent:
    """An interval where the vehicle was near (or past) the limit of its mobility."""

    start_s: float
    end_s: float
    min_p_x: float
    min_p_mu: float
    max_unallocated_force_n: float
    source: str = ""

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


class MobilityTracker:
    """Opens an event when p_x or p_μ drops below :data:`MOBILITY_MARGIN` or the allocator
    saturates, closes it when all recover."""

    def __init__(self, margin: float = MOBILITY_MARGIN) -> None:
        self.margin = margin
        self.events: list[MobilityEvent] = []
        self.count = 0
        #: the open event's start_s, end_s, min_p_x, min_p_mu, max_unallocated_force_n
        self._open: list[float] | None = None

    def add(self, t_s: float, p_x: float, p_mu: float, saturated: bool,
            unallocated_force_n: float) -> None:
        px = p_x if math.isfinite(p_x) else 1.0
        pm = p_mu if math.isfinite(p_mu) else 1.0
        active = px < self.margin or pm < self.margin or saturated
        ev = self._open
        if active:
            unalloc = abs(unallocated_force_n) if math.isfinite(unallocated_force_n) else 0.0
            if ev is None:
                self._open = [t_s, t_s, px, pm, unalloc]
            else:
                # (a list while open: an event lasts many cycles, and dataclasses.replace
                # of the frozen record every cycle cost ≈ 10 µs)
                ev[1] = t_s
                ev[2] = min(ev[2], px)
                ev[3] = min(ev[3], pm)
                ev[4] = max(ev[4], unalloc)
        elif ev is not None:
            self._close()

    def _close(self) -> None:
        ev = self._open
        if ev is not None:
            self.count += 1
            if len(self.events) < MAX_EVENTS:
                self.events.append(MobilityEvent(ev[0], ev[1], ev[2], ev[3], ev[4]))
            self._open = None

    def finish(self) -> None:
        self._close()


@dataclass(frozen=True)
class SlipSummary:
    """Per wheel (vehicle order): largest |slip|, time above :data:`SLIP_EVENT`, events."""

    wheel_names: tuple[str, ...]
    max_abs_slip: tuple[float, ...]
    time_over_s: tuple[float, ...]
    events: tuple[int, ...]
    mean_abs_slip: tuple[float, ...] = field(default=())

    def __add__(self, other: SlipSummary) -> SlipSummary:
        if other.wheel_names != self.wheel_names:
            raise ValueError("slip summaries of different vehicles cannot be merged")
        return SlipSummary(
            self.wheel_names,
            tuple(np.fmax(self.max_abs_slip, other.max_abs_slip).tolist()),
            tuple(np.add(self.time_over_s, other.time_over_s).tolist()),
            tuple(int(x) for x in np.add(self.events, other.events)),
            (),
        )


class SlipTracker:
    def __init__(self, wheel_names: tuple[str, ...], threshold: float = SLIP_EVENT,
                 state: FloatArray | None = None) -> None:
        n = len(wheel_names)
        self.names = wheel_names
        self.threshold = threshold
        #: the kernel's state, rows kernels.S_* (largest |s|, time over, events, over now,
        #: time integral): one array (``state``, e.g. a view of the engine's workspace, when
        #: given), so the engine's one-call bookkeeping updates it
        self.state = np.zeros((N_SLIP_STATE, n)) if state is None else state
        self.state[:] = 0.0
        #: the time the statistics cover, s
        self.time_s = 0.0

    def add(self, dt_s: float, slip: FloatArray, valid: BoolArray) -> None:
        track_slips(dt_s, slip, valid, self.threshold, self.state)
        self.time_s += dt_s

    def result(self) -> SlipSummary:
        st = self.state
        total = st[S_SUM]
        mean = total / self.time_s if self.time_s > 0 else total
        return SlipSummary(self.names, tuple(st[S_MAX].tolist()),
                           tuple(st[S_OVER_S].tolist()),
                           tuple(int(x) for x in st[S_EVENTS].tolist()), tuple(mean.tolist()))
