"""Compiled per-wheel kernels: one typed wrapper around ``numba.njit``.

Why compiled code: the control cycle works on 4-32 wheels.  On these arrays one numpy call
costs 1-4 µs of fixed overhead and a Python float operation ~50 ns, so a cycle written either
way spends most of its time in the interpreter (1.5 ms for 8 wheels, against a budget of a
few hundred µs).  A numba kernel runs the same per-wheel loop as machine code; calling it
costs under 1 µs.

Rules every kernel follows (they are what makes the compiled form safe to swap in):

- Eager compilation from an explicit signature, cached on disk (``cache=True``): the
  compile happens at import (a few seconds the first time, then ~50 ms per kernel from the
  cache), never inside a control cycle.
- ``fastmath`` stays off: it lets LLVM assume there is no NaN or inf, and the callers rely on
  NaN propagating so that their finiteness checks catch bad input.
- ``error_model="numpy"``: a division by zero gives inf/NaN (as numpy does) instead of raising
  inside compiled code; the callers check finiteness of every result they use.
- Array arguments are ``float64[:]`` (any stride), so a slice or a column can be passed.

``NUMBA_DISABLE_JIT=1`` runs every kernel as the plain Python it is written in (slow, but
debuggable and visible to coverage).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., object])


def kernel(signature: str) -> Callable[[F], F]:
    """Compile ``fn`` for ``signature`` (numba's string form) at import, cached on disk."""

    def wrap(fn: F) -> F:
        compiled = numba.njit(signature, cache=True, nogil=True, error_model="numpy")(fn)
        return cast(F, compiled)

    return wrap
