"""OSQP's C API called from compiled code: the addresses' layout in
osqp_native.NativeOsqp.pointers, small intrinsics (``inttoptr`` and a call, a load) and the
kernels native_kernels.native_cycle calls for one QP.

The calls go through addresses passed at run time, not through ctypes objects: numba
refuses to cache a function that uses a ctypes function as a global ("dynamic globals"),
and the addresses change from run to run anyway.  The C signatures are those of
osqp_api_functions.h with OSQPInt a 32-bit int (osqp_native asserts it at setup).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from llvmlite import ir  # type: ignore[import-untyped]
from numba import types
from numba.extending import intrinsic

from ..core.jit import kernel

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

#: NativeOsqp.pointers: where each address sits (the solver, four functions, the solution's
#: x, and the info fields status_val, iter, solve_time, update_time)
(P_SOLVER, P_UPDATE_VEC, P_UPDATE_MAT, P_WARM_START, P_SOLVE, P_X, P_STATUS, P_ITER,
 P_SOLVE_TIME, P_UPDATE_TIME) = range(10)
N_POINTERS = 10

_VP = ir.IntType(8).as_pointer()
_I32 = ir.IntType(32)


def _c_call(builder: ir.IRBuilder, fn: ir.Value, args: list[ir.Value],
            kinds: str) -> ir.Value:
    """Call the C function at address ``fn`` with int64 ``args`` passed as pointers ('p')
    or OSQPInt ('i'); its OSQPInt result sign-extended to int64."""
    arg_types = [_VP if k == "p" else _I32 for k in kinds]
    conv = [builder.inttoptr(a, _VP) if k == "p" else builder.trunc(a, _I32)
            for a, k in zip(args, kinds, strict=True)]
    fptr = builder.inttoptr(fn, ir.FunctionType(_I32, arg_types).as_pointer())
    return builder.sext(builder.call(fptr, conv), ir.IntType(64))


def _call_sig(kinds: str) -> tuple[object, object]:
    """The signature (every argument int64) and code generator of a call with ``kinds``."""
    def codegen(context: object, builder: ir.IRBuilder, signature: object,
                llargs: list[ir.Value]) -> ir.Value:
        return _c_call(builder, llargs[0], list(llargs[1:]), kinds)

    return types.int64(types.int64, *([types.int64] * len(kinds))), codegen


# One intrinsic per C signature (numba's intrinsics take no *args).
def _call_p_typer(typingctx: object, fn: object, a: object) -> object:
    """osqp_solve(solver)"""
    return _call_sig("p")


_call_p: Any = intrinsic(_call_p_typer)


def _call_ppp_typer(typingctx: object, fn: object, a: object, b: object, c: object) -> object:
    """osqp_warm_start(solver, x, y)"""
    return _call_sig("ppp")


_call_ppp: Any = intrinsic(_call_ppp_typer)


def _call_pppp_typer(typingctx: object, fn: object, a: object, b: object, c: object,
                     d: object) -> object:
    """osqp_update_data_vec(solver, q, l, u)"""
    return _call_sig("pppp")


_call_pppp: Any = intrinsic(_call_pppp_typer)


def _call_mat_typer(typingctx: object, fn: object, a: object, b: object, c: object,
                    d: object, e: object, f: object, g: object) -> object:
    """osqp_update_data_mat(solver, Px, Px_idx, P_n, Ax, Ax_idx, A_n)"""
    return _call_sig("pppippi")


_call_mat: Any = intrinsic(_call_mat_typer)


def _load_f64_typer(typingctx: object, addr: object) -> object:
    def codegen(context: object, builder: ir.IRBuilder, signature: object,
                args: list[ir.Value]) -> ir.Value:
        return builder.load(builder.inttoptr(args[0], ir.DoubleType().as_pointer()))

    return types.float64(types.int64), codegen


_load_f64: Any = intrinsic(_load_f64_typer)


def _load_i32_typer(typingctx: object, addr: object) -> object:
    def codegen(context: object, builder: ir.IRBuilder, signature: object,
                args: list[ir.Value]) -> ir.Value:
        return builder.sext(builder.load(builder.inttoptr(args[0], _I32.as_pointer())),
                            ir.IntType(64))

    return types.int64(types.int64), codegen


_load_i32: Any = intrinsic(_load_i32_typer)


@kernel("UniTuple(float64, 3)(int64[:], float64[:], float64[:], float64[:], float64[:], "
        "boolean, float64[:], float64[:], float64[:])")
def osqp_solve_qp(ptrs: I64, q: F64, lower: F64, upper: F64, px: F64, start: bool, x0: F64,
                  y0: F64, x: F64) -> tuple[float, float, float]:
    """One QP as OsqpWorkspace.update_qp, warm_start (when ``start``) and solve make it:
    ``update_data_vec(q, l, u)``, ``update_data_mat(P_x)``, ``warm_start(x0, y0)``,
    ``solve``; the iterate copied into ``x``.  Returns (status value, ADMM iterations,
    update + solve time in s).  Every array contiguous (their data pointers are passed)."""
    solver = ptrs[P_SOLVER]
    _call_pppp(ptrs[P_UPDATE_VEC], solver, q.ctypes.data, lower.ctypes.data,
               upper.ctypes.data)
    _call_mat(ptrs[P_UPDATE_MAT], solver, px.ctypes.data, 0, px.shape[0], 0, 0, 0)
    if start:
        _call_ppp(ptrs[P_WARM_START], solver, x0.ctypes.data, y0.ctypes.data)
    _call_p(ptrs[P_SOLVE], solver)
    for j in range(x.shape[0]):
        x[j] = _load_f64(ptrs[P_X] + 8 * j)
    return (float(_load_i32(ptrs[P_STATUS])), float(_load_i32(ptrs[P_ITER])),
            _load_f64(ptrs[P_SOLVE_TIME]) + _load_f64(ptrs[P_UPDATE_TIME]))


@kernel("void(int64[:], float64[:])")
def osqp_set_a(ptrs: I64, a_data: F64) -> None:
    """``update_data_mat(A_x)``: all of A's values (same pattern)."""
    _call_mat(ptrs[P_UPDATE_MAT], ptrs[P_SOLVER], 0, 0, 0, a_data.ctypes.data, 0,
              a_data.shape[0])
