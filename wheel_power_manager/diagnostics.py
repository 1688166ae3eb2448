"""Diagnostics records: what the suite says about its own health every cycle.

Levels follow diagnostic_msgs/DiagnosticStatus (OK 0, WARN 1, ERROR 2, STALE 3) so the ROS
layer maps them one to one, but nothing here imports ROS.
"""

from __future__ import annotations

from dataclasses import dataclass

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
