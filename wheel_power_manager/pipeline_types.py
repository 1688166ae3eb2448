"""The records of the control cycle (pipeline.py, which re-exports them): its settings and
what one cycle produces; :func:`float_estimate`, an estimate with the arrays the compiled
stages take; :class:`CycleOutputs`, several strategies' outputs of one cycle."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from .allocation import AllocatorSettings
from .core.dynamics import TractionDemand
from .core.efficiency import MobilityIndices, PowerBalance
from .core.types import AllocationResult, Estimate, TorqueCommand
from .diagnostics import DeferredDiagnostic, Diagnostic, build_diagnostics
from .errors import InputError
from .estimation import EstimatorSettings
from .safety import GateSettings

_F64 = np.dtype(np.float64)
_BOOL = np.dtype(np.bool_)


def float_estimate(e: Estimate) -> Estimate:
    """``e`` itself when its per-wheel arrays are float64 (wheel_valid bool) arrays, else a
    copy with them converted (float32 from a recording, integers, lists)."""
    # (Unrolled, against a dtype made once: the generator and np.float64's conversion to a
    # dtype cost more than the rest of Pipeline.supply_estimate.)
    if not (isinstance(e.slip, np.ndarray) and e.slip.dtype == _F64
            and isinstance(e.normal_load_n, np.ndarray) and e.normal_load_n.dtype == _F64
            and isinstance(e.rolling_radius_m, np.ndarray)
            and e.rolling_radius_m.dtype == _F64
            and isinstance(e.friction_peak, np.ndarray) and e.friction_peak.dtype == _F64
            and isinstance(e.wheel_valid, np.ndarray) and e.wheel_valid.dtype == _BOOL):
        return replace(
            e, slip=np.asarray(e.slip, dtype=float),
            normal_load_n=np.asarray(e.normal_load_n, dtype=float),
            rolling_radius_m=np.asarray(e.rolling_radius_m, dtype=float),
            friction_peak=np.asarray(e.friction_peak, dtype=float),
            wheel_valid=np.asarray(e.wheel_valid, dtype=bool))
    return e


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


class LazyOutput(Protocol):
    """A cycle whose CycleOutput is made when first asked for (compare_step.LazyCycle)."""

    @property
    def engine_w(self) -> float: ...

    def output(self) -> CycleOutput: ...


class CycleOutputs(Mapping[str, CycleOutput]):
    """Strategy name → its CycleOutput, where an entry may be a :class:`LazyOutput`, made
    into its CycleOutput on first read (then kept): the replay's comparison strategies,
    whose records only an observer may read.  A pickle or copy holds the made records."""

    __slots__ = ("_entries",)

    def __init__(self, entries: dict[str, CycleOutput | LazyOutput]) -> None:
        self._entries = entries

    def __getitem__(self, name: str) -> CycleOutput:
        out = self._entries[name]
        if isinstance(out, CycleOutput):
            return out
        made = out.output()
        self._entries[name] = made
        return made

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __repr__(self) -> str:
        return f"CycleOutputs({dict(self.items())!r})"

    def __reduce__(self) -> tuple[type[CycleOutputs], tuple[dict[str, CycleOutput]]]:
        return CycleOutputs, ({name: self[name] for name in self._entries},)

    def engine_ws(self, names: list[str]) -> list[float]:
        """:meth:`engine_w` of each of ``names``, in order (one call for a cycle's row)."""
        entries = self._entries
        nan = math.nan
        return [nan if (out := entries.get(name)) is None
                else out.balance.engine_w if isinstance(out, CycleOutput) else out.engine_w
                for name in names]

    def engine_w(self, name: str) -> float:
        """``self[name].balance.engine_w`` without making a lazy entry's records; NaN
        when ``name`` has no output."""
        out = self._entries.get(name)
        if out is None:
            return math.nan
        if isinstance(out, CycleOutput):
            return out.balance.engine_w
        return out.engine_w
