"""Torque allocation: the energy-optimal split (OSQP) and the baselines, one interface.

``make_allocator(strategy, n_wheels)`` gives an object with ``allocate(problem)`` and
``reset()``; ``build_problem(vehicle, ...)`` fills a problem from a vehicle description.
"""

from __future__ import annotations

from typing import Protocol

from ..core.types import AllocationProblem, AllocationResult
from ..errors import InputError
from .baselines import EqualTorqueAllocator, LoadProportionalAllocator, LockedAllocator
from .problem import build_problem
from .qp import OptimalAllocator
from .settings import AllocatorSettings

STRATEGIES: tuple[str, ...] = ("optimal", "equal_torque", "load_proportional", "locked")


class Allocator(Protocol):
    name: str

    def allocate(self, problem: AllocationProblem) -> AllocationResult: ...

    def reset(self) -> None: ...


def make_allocator(strategy: str, n_wheels: int,
                   settings: AllocatorSettings | None = None) -> Allocator:
    """An allocator for ``n_wheels`` wheels; ``strategy`` is one of :data:`STRATEGIES`."""
    if n_wheels < 1:
        raise InputError(f"n_wheels must be ≥ 1, got {n_wheels}")
    if strategy == "optimal":
        return OptimalAllocator(n_wheels, settings)
    if strategy == "equal_torque":
        return EqualTorqueAllocator(n_wheels, settings)
    if strategy == "load_proportional":
        return LoadProportionalAllocator(n_wheels, settings)
    if strategy == "locked":
        return LockedAllocator(n_wheels, settings)
    raise InputError(f"unknown strategy {strategy!r}; expected one of {STRATEGIES}")


__all__ = ["STRATEGIES", "Allocator", "AllocatorSettings", "build_problem", "make_allocator"]
