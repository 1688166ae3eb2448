"""OSQP's C API, called directly: the solver is set up here with ctypes, and compiled code
(native_kernels.py) then updates and solves it through the function addresses and struct
addresses this module hands out.

Why: the pybind11 calls osqp_workspace.py makes cost more than the C work they start
(argument conversion, a fresh numpy array for every ``solution.x``, the info object), and
each one is a return to the interpreter in the middle of the SQP cycle.  osqp 1.1.x's
extension module exports its whole C API, and the wheel ships the public headers with the
struct layouts, so no source build is needed.  The compiled calls are in osqp_calls.py.

The setup is the one ``osqp.OSQP.setup`` makes through the pybind wrapper: P's upper
triangle and A in CSC with OSQPInt indices, the bounds clipped to ±OSQP_INFTY, the default
settings (``osqp_set_default_settings``) with the given ones written over them.  The same C
calls with the same data then give the same iterates bit for bit (test_osqp_native.py).
Everything is checked at setup (OSQPInt's width, the settings layout against the pybind
defaults, the dimensions); any mismatch (a future osqp) raises NativeUnavailableError and the
allocator keeps the pybind workspace.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, Structure, c_char, c_double, c_int32, c_int64, c_void_p
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from ..core.vehicle import FloatArray
from .osqp_calls import N_POINTERS, P_ITER, P_SOLVE_TIME, P_STATUS, P_UPDATE_TIME, P_X

INFINITY = 1e30  # OSQP_INFTY

_OSQPInt = c_int32  # OSQP_USE_LONG == 0 in this build: asserted in NativeOsqp.__init__


class NativeUnavailableError(RuntimeError):
    """The C API cannot be used as this module expects (missing symbols, other layout)."""


class _Csc(Structure):
    _fields_ = [("m", _OSQPInt), ("n", _OSQPInt), ("p", POINTER(_OSQPInt)),
                ("i", POINTER(_OSQPInt)), ("x", POINTER(c_double)), ("nzmax", _OSQPInt),
                ("nz", _OSQPInt), ("owned", _OSQPInt)]


# osqp_api_types.h's OSQPSettings (not packed); enums are ints.
_SETTINGS_FIELDS: list[tuple[str, Any]] = [
    ("device", _OSQPInt), ("linsys_solver", c_int32), ("allocate_solution", _OSQPInt),
    ("verbose", _OSQPInt), ("profiler_level", _OSQPInt), ("warm_starting", _OSQPInt),
    ("scaling", _OSQPInt), ("polishing", _OSQPInt), ("rho", c_double),
    ("rho_is_vec", _OSQPInt), ("sigma", c_double), ("alpha", c_double),
    ("cg_max_iter", _OSQPInt), ("cg_tol_reduction", _OSQPInt), ("cg_tol_fraction", c_double),
    ("cg_precond", c_int32), ("adaptive_rho", _OSQPInt), ("adaptive_rho_interval", _OSQPInt),
    ("adaptive_rho_fraction", c_double), ("adaptive_rho_tolerance", c_double),
    ("max_iter", _OSQPInt), ("eps_abs", c_double), ("eps_rel", c_double),
    ("eps_prim_inf", c_double), ("eps_dual_inf", c_double), ("scaled_termination", _OSQPInt),
    ("check_termination", _OSQPInt), ("check_dualgap", _OSQPInt), ("time_limit", c_double),
    ("delta", c_double), ("polish_refine_iter", _OSQPInt)]


class _Settings(Structure):
    _fields_ = _SETTINGS_FIELDS


class _Info(Structure):
    _fields_ = [("status", c_char * 32), ("status_val", _OSQPInt),
                ("status_polish", _OSQPInt), ("obj_val", c_double),
                ("dual_obj_val", c_double), ("prim_res", c_double), ("dual_res", c_double),
                ("duality_gap", c_double), ("iter", _OSQPInt), ("rho_updates", _OSQPInt),
                ("rho_estimate", c_double), ("setup_time", c_double),
                ("solve_time", c_double), ("update_time", c_double),
                ("polish_time", c_double), ("run_time", c_double),
                ("primdual_int", c_double), ("rel_kkt_error", c_double)]


class _Solution(Structure):
    _fields_ = [("x", c_void_p), ("y", c_void_p), ("prim_inf_cert", c_void_p),
                ("dual_inf_cert", c_void_p)]


class _Solver(Structure):
    _fields_ = [("settings", POINTER(_Settings)), ("solution", POINTER(_Solution)),
                ("info", POINTER(_Info)), ("work", c_void_p)]


def _library() -> ctypes.CDLL:
    ext = getattr(osqp, "ext_builtin", None)
    if ext is None:
        import importlib
        ext = importlib.import_module("osqp.ext_builtin")
    if getattr(ext, "OSQP_USE_LONG", None) != 0 or getattr(ext, "OSQP_USE_FLOAT", None) != 0:
        raise NativeUnavailableError("OSQP built with long integers or single floats")
    try:
        lib = ctypes.CDLL(ext.__file__)
        for name in ("osqp_setup", "osqp_solve", "osqp_update_data_vec",
                     "osqp_update_data_mat", "osqp_warm_start", "osqp_cleanup",
                     "osqp_set_default_settings", "osqp_get_dimensions"):
            getattr(lib, name)
    except (OSError, AttributeError) as exc:
        raise NativeUnavailableError(f"OSQP's C API is not exported: {exc}") from exc
    return lib


def _csc(mat: sp.csc_matrix, keep: list[Any]) -> _Csc:
    """The CSC struct over int32/float64 copies of ``mat``'s arrays (kept alive in ``keep``:
    OSQP copies them at setup, but they stay valid as long as the solver does anyway)."""
    p = np.ascontiguousarray(mat.indptr, dtype=np.int32)
    i = np.ascontiguousarray(mat.indices, dtype=np.int32)
    x = np.ascontiguousarray(mat.data, dtype=np.float64)
    keep += [p, i, x]
    return _Csc(mat.shape[0], mat.shape[1], p.ctypes.data_as(POINTER(_OSQPInt)),
                i.ctypes.data_as(POINTER(_OSQPInt)), x.ctypes.data_as(POINTER(c_double)),
                mat.nnz, -1, 0)


def _check_settings_layout(lib: ctypes.CDLL) -> None:
    """osqp_set_default_settings into this module's struct must give the defaults the
    pybind wrapper (which knows the real layout) reads: else the layout differs."""
    ext = osqp.ext_builtin
    ours = _Settings()
    lib.osqp_set_default_settings(ctypes.byref(ours))
    theirs = ext.OSQPSettings()
    ext.osqp_set_default_settings(theirs)
    for name, _ in _SETTINGS_FIELDS:
        if not hasattr(theirs, name):  # allocate_solution, profiler_level: not bound
            continue
        value = getattr(theirs, name)
        value = int(value) if name in ("linsys_solver", "cg_precond") else value
        if float(getattr(ours, name)) != float(value):
            raise NativeUnavailableError(f"OSQPSettings layout differs at {name}")


class NativeOsqp:
    """One OSQP solver set up through the C API, with OsqpWorkspace's interface (for the
    allocator's Python path) and the addresses compiled code calls (:attr:`pointers`)."""

    def __init__(self, P: sp.csc_matrix, q: FloatArray, A: sp.csc_matrix, lower: FloatArray,
                 upper: FloatArray, **settings: Any) -> None:
        lib = _library()
        _check_settings_layout(lib)
        self._lib = lib
        self._keep: list[Any] = []
        if sp.tril(P, -1).nnz > 0:  # what OSQP.setup does: the upper triangle only
            P = sp.triu(P, format="csc")
        P = sp.csc_matrix(P)
        A = sp.csc_matrix(A)
        P.sort_indices()
        A.sort_indices()
        m, n = A.shape
        self.n_vars, self.n_rows, self.a_nnz = int(n), int(m), int(A.nnz)
        vecs = [np.ascontiguousarray(v, dtype=np.float64) for v in (
            q, np.maximum(lower, -INFINITY), np.minimum(upper, INFINITY))]
        self._keep += vecs
        p_csc, a_csc = _csc(P, self._keep), _csc(A, self._keep)
        self._keep += [p_csc, a_csc]
        st = _Settings()
        lib.osqp_set_default_settings(ctypes.byref(st))
        for key, value in settings.items():
            if key not in st.__class__.__dict__:
                raise ValueError(f"Unrecognized setting {key}")
            setattr(st, key, type(getattr(st, key))(value))
        self._settings = st
        solver = POINTER(_Solver)()
        dp = POINTER(c_double)
        lib.osqp_setup.restype = _OSQPInt
        code = lib.osqp_setup(ctypes.byref(solver), ctypes.byref(p_csc),
                              vecs[0].ctypes.data_as(dp), ctypes.byref(a_csc),
                              vecs[1].ctypes.data_as(dp), vecs[2].ctypes.data_as(dp),
                              _OSQPInt(m), _OSQPInt(n), ctypes.byref(st))
        if code != 0 or not solver:
            raise ValueError(f"OSQP setup error {code}")
        self._solver: Any = solver
        self._check_int_width(m, n)
        ptr = ctypes.cast(solver, c_void_p).value
        sol = solver.contents.solution.contents
        info_addr = ctypes.cast(solver.contents.info, c_void_p).value
        if not ptr or not sol.x or not info_addr:
            raise NativeUnavailableError("OSQP allocated no solution")
        self._x_view = np.ctypeslib.as_array((c_double * n).from_address(sol.x))
        self._y_view = np.ctypeslib.as_array((c_double * m).from_address(sol.y))
        self._info_struct = _Info.from_address(info_addr)
        fns = [ctypes.cast(getattr(lib, name), c_void_p).value for name in (
            "osqp_update_data_vec", "osqp_update_data_mat", "osqp_warm_start", "osqp_solve")]
        # the order of osqp_calls.P_*
        self.pointers = np.array(
            [ptr, *fns, sol.x] + [info_addr + getattr(_Info, f).offset for f in (
                "status_val", "iter", "solve_time", "update_time")], dtype=np.int64)
        assert self.pointers.shape == (N_POINTERS,)
        assert self.pointers[P_X] == sol.x and self.pointers[P_STATUS] < self.pointers[
            P_ITER] < self.pointers[P_SOLVE_TIME] < self.pointers[P_UPDATE_TIME]
        for fn in (lib.osqp_update_data_vec, lib.osqp_update_data_mat,
                   lib.osqp_warm_start, lib.osqp_solve):
            fn.restype = _OSQPInt
        self._status_names: dict[int, str] = {
            int(s.value): s.name.removeprefix("OSQP_").lower().replace("_", " ")
            for s in osqp.SolverStatus}

    def _check_int_width(self, m: int, n: int) -> None:
        """OSQPInt is 32 bits: osqp_get_dimensions writes only the low half of 64-bit
        cells filled with ones."""
        mm, nn = c_int64(-1), c_int64(-1)
        self._lib.osqp_get_dimensions(self._solver, ctypes.byref(mm), ctypes.byref(nn))
        high = -1 << 32
        if (mm.value & 0xFFFFFFFF, nn.value & 0xFFFFFFFF) != (m, n) or \
                (mm.value & high, nn.value & high) != (high, high):
            self.close()
            raise NativeUnavailableError("OSQPInt is not a 32-bit int in this build")

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        solver, self._solver = getattr(self, "_solver", None), None
        if solver:
            self._lib.osqp_cleanup(solver)

    def __del__(self) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        """False after :meth:`close`: the solver's memory is freed, and neither compiled code
        (through :attr:`pointers`) nor the methods below may touch it again."""
        return bool(getattr(self, "_solver", None))

    def _open_solver(self) -> Any:
        if not self.is_open:
            raise RuntimeError("OSQP solver used after close()")
        return self._solver

    # ------------------------------------------------------------------ OsqpWorkspace's API
    @property
    def fast_path(self) -> bool:
        return True

    def status_name(self, status_val: int) -> str:
        return self._status_names.get(status_val, str(status_val))

    @staticmethod
    def _ptr(v: FloatArray | None) -> int | None:
        if v is None:
            return None
        if not (v.dtype == np.float64 and v.flags.c_contiguous):
            raise TypeError("OSQP data must be contiguous float64 arrays")
        return int(v.ctypes.data)

    def update(self, *, q: FloatArray | None = None, lower: FloatArray | None = None,
               upper: FloatArray | None = None, Px: FloatArray | None = None,
               Ax: FloatArray | None = None) -> None:
        """The pybind solver's ``update_data_vec`` / ``update_data_mat`` (no clipping:
        OsqpWorkspace's fast path does none either; the allocator's bounds are within
        ±OSQP_INFTY)."""
        keep = [v if v is None else np.ascontiguousarray(v, dtype=np.float64)
                for v in (q, lower, upper, Px, Ax)]
        q, lower, upper, Px, Ax = keep
        if q is not None or lower is not None or upper is not None:
            self._lib.osqp_update_data_vec(self._open_solver(), c_void_p(self._ptr(q)),
                                           c_void_p(self._ptr(lower)),
                                           c_void_p(self._ptr(upper)))
        if Px is not None or Ax is not None:
            self._lib.osqp_update_data_mat(
                self._open_solver(), c_void_p(self._ptr(Px)), None,
                _OSQPInt(0 if Px is None else Px.size), c_void_p(self._ptr(Ax)), None,
                _OSQPInt(0 if Ax is None else Ax.size))

    def update_qp(self, q: FloatArray, lower: FloatArray, upper: FloatArray,
                  Px: FloatArray) -> None:
        self.update(q=q, lower=lower, upper=upper, Px=Px)

    def warm_start(self, x: FloatArray, y: FloatArray) -> None:
        xs, ys = np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=float)
        self._lib.osqp_warm_start(self._open_solver(), c_void_p(self._ptr(xs)),
                                  c_void_p(self._ptr(ys)))

    def solve(self) -> tuple[int, int, float]:
        self._lib.osqp_solve(self._open_solver())
        info = self._info_struct
        return int(info.status_val), int(info.iter), float(info.solve_time + info.update_time)

    @property
    def x(self) -> FloatArray:
        """A fresh copy of the solver's iterate (as the pybind ``solution.x`` is)."""
        self._open_solver()  # the view is of the solver's memory
        return np.array(self._x_view)

    # The names OsqpWorkspace's compiled-solver handles go by (``_fast.info``,
    # ``_fast.solution.x``, ``_info``), so code that inspects a workspace works on both.
    @property
    def info(self) -> Any:
        self._open_solver()
        return self._info_struct

    @property
    def solution(self) -> NativeOsqp:
        return self

    @property
    def _fast(self) -> NativeOsqp:
        return self

    @property
    def _info(self) -> Any:
        return self._info_struct
