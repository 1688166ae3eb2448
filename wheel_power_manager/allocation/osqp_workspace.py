"""One OSQP workspace with a fixed sparsity pattern, updated and solved every cycle.

osqp 1.x's Python ``update()``/``solve()`` spend ~100 µs per call here on argument handling
and on copying every info field into a fresh namespace — three times the solve itself.  The
hot path therefore calls the compiled solver object that ``OSQP.setup`` created
(``update_data_vec``, ``update_data_mat``, ``solve``, ``solution``, ``info``: the same calls
the wrapper makes) and falls back to the public wrapper when that object is not there (a
future osqp).  Either way only ``update`` and ``solve`` run per cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from ..core.vehicle import FloatArray

INFINITY = 1e30  # OSQP_INFTY: bounds beyond it are treated as infinite


@dataclass(frozen=True)
class SolveOutcome:
    """What one solve gave: the raw iterate (None when unusable) and the solver's report."""

    x: FloatArray | None
    status: str
    status_val: int
    iterations: int
    solve_time_s: float
    update_time_s: float


class OsqpWorkspace:
    """Set up once with the full pattern (explicit zeros kept); then only updates."""

    def __init__(self, P: sp.csc_matrix, q: FloatArray, A: sp.csc_matrix, lower: FloatArray,
                 upper: FloatArray, *, use_fast_path: bool = True, **settings: Any) -> None:
        self._prob = osqp.OSQP()
        self._prob.setup(P, q, A, lower, upper, **settings)
        inner = getattr(self._prob, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "solve", "solution", "info")
        self._fast = inner if use_fast_path and all(hasattr(inner, a) for a in needed) else None
        self._status_names = {int(s.value): s.name.removeprefix("OSQP_").lower().replace(
            "_", " ") for s in osqp.SolverStatus}

    @property
    def fast_path(self) -> bool:
        return self._fast is not None

    def update(self, *, q: FloatArray | None = None, lower: FloatArray | None = None,
               upper: FloatArray | None = None, Px: FloatArray | None = None,
               Ax: FloatArray | None = None) -> None:
        if self._fast is None:
            kwargs: dict[str, FloatArray] = {}
            for key, val in (("q", q), ("l", lower), ("u", upper), ("Px", Px), ("Ax", Ax)):
                if val is not None:
                    kwargs[key] = val
            self._prob.update(**kwargs)
            return
        if q is not None or lower is not None or upper is not None:
            self._fast.update_data_vec(q=q, l=lower, u=upper)
        if Px is not None or Ax is not None:
            self._fast.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)

    def solve(self) -> SolveOutcome:
        if self._fast is None:
            res = self._prob.solve(raise_error=False)
            info = res.info
            x = res.x
        else:
            self._fast.solve()
            info = self._fast.info
            x = self._fast.solution.x
        val = int(info.status_val)
        xa = None if x is None else np.array(x, dtype=float)
        return SolveOutcome(x=xa, status=self._status_names.get(val, str(val)), status_val=val,
                            iterations=int(info.iter), solve_time_s=float(info.solve_time),
                            update_time_s=float(info.update_time))
