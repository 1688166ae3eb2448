"""One OSQP workspace with a fixed sparsity pattern, updated and solved every cycle.

osqp 1.x's Python ``update()``/``solve()`` spend ~100 µs per call here on argument handling
and on copying every info field into a fresh namespace — three times the solve itself.  The
hot path therefore calls the compiled solver object that ``OSQP.setup`` created
(``update_data_vec``, ``update_data_mat``, ``solve``, ``solution``, ``info``: the same calls
the wrapper makes) and falls back to the public wrapper when that object is not there (a
future osqp).  Either way only updates and ``solve`` run per cycle.

What the calls cost here (8 wheels, CPU): ``update_data_vec`` 3 µs; ``update_data_mat`` with a
new ``P_x`` 20 µs, because OSQP then rescales the data and refactors the KKT matrix; one
ADMM iteration ~1.2 µs.  So the allocator updates ``P`` only when the curvatures moved
enough to matter (qp.py).

When the installed osqp exports its C API, the allocator uses osqp_native.NativeOsqp
instead (the same C calls, made from compiled code); this workspace remains the path for
``use_native=False`` and for an osqp whose C API is not usable that way.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from ..core.vehicle import FloatArray

INFINITY = 1e30  # OSQP_INFTY: bounds beyond it are treated as infinite


class OsqpWorkspace:
    """Set up once with the full pattern (explicit zeros kept); then only updates."""

    def __init__(self, P: sp.csc_matrix, q: FloatArray, A: sp.csc_matrix, lower: FloatArray,
                 upper: FloatArray, *, use_fast_path: bool = True, **settings: Any) -> None:
        self._prob = osqp.OSQP()
        self._prob.setup(P, q, A, lower, upper, **settings)
        inner = getattr(self._prob, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "solve", "solution", "info")
        self._fast = inner if use_fast_path and all(hasattr(inner, a) for a in needed) else None
        # The compiled solver hands out the same info and solution objects every time (views
        # of its own structs, refreshed by each solve): fetched once.
        self._info: Any = self._fast.info if self._fast is not None else None
        self._solution: Any = self._fast.solution if self._fast is not None else None
        self._status_names: dict[int, str] = {
            int(s.value): s.name.removeprefix("OSQP_").lower().replace("_", " ")
            for s in osqp.SolverStatus}
        self._x: FloatArray | None = None

    @property
    def fast_path(self) -> bool:
        return self._fast is not None

    def status_name(self, status_val: int) -> str:
        return self._status_names.get(status_val, str(status_val))

    def update(self, *, q: FloatArray | None = None, lower: FloatArray | None = None,
               upper: FloatArray | None = None, Px: FloatArray | None = None,
               Ax: FloatArray | None = None) -> None:
        """Replace any of the vectors and matrix values (same sparsity)."""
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

    def update_qp(self, q: FloatArray, lower: FloatArray, upper: FloatArray,
                  Px: FloatArray) -> None:
        """:meth:`update` of q, the bounds and P's values, the form the SQP loop uses every
        QP: positional arguments (the compiled solver parses keywords slowly, 1.6 µs of a
        4.4 µs update)."""
        fast = self._fast
        if fast is None:
            self.update(q=q, lower=lower, upper=upper, Px=Px)
            return
        fast.update_data_vec(q, lower, upper)
        fast.update_data_mat(Px, None, None, None)

    def warm_start(self, x: FloatArray, y: FloatArray) -> None:
        """Start the next solve from the primal-dual point (x, y)."""
        if self._fast is None:
            self._prob.warm_start(x=x, y=y)
        else:
            self._fast.warm_start(x, y)

    def solve(self) -> tuple[int, int, float]:
        """Solve from the current iterate: (status value, ADMM iterations, OSQP's update +
        solve time in s).  The iterate is then :attr:`x` (None when OSQP gave none)."""
        if self._fast is None:
            res = self._prob.solve(raise_error=False)
            info = res.info
            x = res.x
            self._x = None if x is None else np.asarray(x, dtype=float)
        else:
            self._fast.solve()
            info = self._info
            self._x = self._solution.x  # a fresh array on every access
        return int(info.status_val), int(info.iter), float(info.solve_time + info.update_time)

    @property
    def x(self) -> FloatArray | None:
        return self._x
