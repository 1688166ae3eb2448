"""Diagnostics records: what the suite says about its own health every cycle.

Levels follow diagnostic_msgs/DiagnosticStatus (OK 0, WARN 1, ERROR 2, STALE 3) so the ROS
layer maps them one to one, but nothing here imports ROS.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .core.types import AllocationResult, AllocationStatus
from .errors import InputError

OK = 0
WARN = 1
ERROR = 2
STALE = 3

LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


@dataclass(frozen=True)
class Diagnostic:
    """One named status: ``name`` is the component (``estimator``, ``allocator``,
    ``safety_gate``, ``can_bus`` ...), ``values`` extra key/value pairs as strings."""

    name: str
    level: int
    message: str
    values: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if self.level not in LEVEL_NAMES:
            raise InputError(f"diagnostic level must be one of {sorted(LEVEL_NAMES)}")


class DeferredDiagnostic:
    """A diagnostic whose name and level are known now and whose record (message and values,
    formatted text) is made only when somebody reads it: ``build(*args)`` must return a
    :class:`Diagnostic` with this name and level.

    The control cycle reports its allocator's status every cycle, but most cycles only the
    level is looked at (a bag recorder watching for level changes); formatting the message
    and the solve time each cycle would cost more than the allocation's own bookkeeping.
    """

    __slots__ = ("_args", "_build", "level", "name")

    def __init__(self, name: str, level: int, build: Callable[..., Diagnostic],
                 args: tuple[object, ...]) -> None:
        if level not in LEVEL_NAMES:
            raise InputError(f"diagnostic level must be one of {sorted(LEVEL_NAMES)}")
        self.name = name
        self.level = level
        self._build = build
        self._args = args

    def record(self) -> Diagnostic:
        return self._build(*self._args)


def build_diagnostics(parts: Sequence[Diagnostic | DeferredDiagnostic]
                      ) -> tuple[Diagnostic, ...]:
    """The records of ``parts``, in order (deferred ones built now)."""
    return tuple(p if isinstance(p, Diagnostic) else p.record() for p in parts)


#: the allocator's diagnostic level per result status (anything else, a fallback: ERROR)
ALLOCATION_LEVEL = {AllocationStatus.OPTIMAL: OK, AllocationStatus.BASELINE: OK,
                    AllocationStatus.SATURATED: WARN}


def allocator_diagnostic(result: AllocationResult, saturated_key: bytes,
                         wheel_names: tuple[str, ...], names_cache: dict[bytes, str]
                         ) -> Diagnostic:
    """The allocator's status record of one cycle: ``saturated_key`` is the bool bytes of its
    saturation flags, ``names_cache`` the pipeline's texts of the patterns seen so far."""
    msg = f"{result.status.value}: unallocated {result.unallocated_force_n:.0f} N"
    if result.message:
        msg += f" ({result.message})"
    level = ALLOCATION_LEVEL.get(result.status, ERROR)
    return Diagnostic("allocator", level, msg, (
        ("solve_time_us", f"{result.solve_time_us:.1f}"),
        ("iterations", str(result.iterations)),
        ("saturated_wheels", saturated_names(saturated_key, wheel_names, names_cache))))


def saturated_names(key: bytes, wheel_names: tuple[str, ...],
                    cache: dict[bytes, str]) -> str:
    """"a1_left,a2_left" for the saturation flags whose bool bytes are ``key``."""
    # Few patterns recur cycle after cycle: the text is made once per pattern.
    text = cache.get(key)
    if text is None:
        saturated = np.frombuffer(key, dtype=bool)
        text = ",".join(wheel_names[i] for i in np.flatnonzero(saturated))
        if len(cache) < 1024:  # bounded, whatever the allocator reports
            cache[key] = text
    return text
