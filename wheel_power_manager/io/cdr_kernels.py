"""CDR values written by compiled code into a byte buffer: integers and doubles
little-endian, template parts, and a diagnostic_msgs/DiagnosticStatus whose values are
numbers formatted exactly as Python's ``%.1f``, ``%.4f`` and ``%s`` format them.

Why: the replay records the allocation status at 50 Hz; formatting its thirteen values
and encoding them costs ~20 µs a message in Python
(:meth:`.bag_status.AllocationStatusCdr.encode`, which stays the reference and the
fallback).  The numbers are made as
:mod:`..replay.rowfmt` makes ``%.6f``: scaled by an exact power of ten with an error-free
product and rounded half to even from the exact product, so every digit is Python's; a
number out of that exact range makes the writer decline (-1) and the caller use Python.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
import numpy.typing as npt
from llvmlite import ir  # type: ignore[import-untyped]
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from ..core.jit import kernel
from ..replay.rowfmt import put_digits, put_special, round_half_even, two_product

U8 = npt.NDArray[np.uint8]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B1 = npt.NDArray[np.bool_]

#: the template parts: contiguous (each part is copied as one block)
RO_U8 = "Array(uint8, 1, 'C', readonly=True)"
RO_F8 = "Array(float64, 1, 'A', readonly=True)"
RO_B1 = "Array(boolean, 1, 'A', readonly=True)"
RO_I8 = "Array(int64, 1, 'A', readonly=True)"
#: a Python bytes object, without a numpy view of it
BYTES = "Bytes(uint8, 1, 'C', readonly=True)"

#: 10^0 .. 10^22, every one an exact double
_POW10 = np.array([10.0 ** i for i in range(23)])
#: |x| × 10^d below this: the exact rounding holds (replay.rowfmt)
_TWO52 = 4503599627370496.0
#: the allocation status's values (AllocationEncoder.status_msg, ALLOCATION_KEYS order):
#: how each is written: text from the parts, text from an argument, %.1f, %.4f, an int
(V_STRATEGY, V_STATUS, V_F1, V_SAT, V_INT, V_F4) = range(6)
STATUS_LAYOUT = np.array([V_STRATEGY, V_STATUS, V_F1, V_F1, V_F1, V_F1, V_SAT, V_F1, V_INT,
                          V_F1, V_F1, V_F4, V_F4], dtype=np.int64)
#: a number's longest text here (sign, 15 integer digits, point, 4 decimals)
MAX_NUMBER = 24


def _f64_bits_typer(typingctx: object, x: object) -> object:
    """The IEEE-754 bits of a float64, as a uint64 (a bitcast: no conversion)."""
    def codegen(context: object, builder: ir.IRBuilder, signature: object,
                args: list[ir.Value]) -> ir.Value:
        return builder.bitcast(args[0], ir.IntType(64))

    return types.uint64(types.float64), codegen


_f64_bits: Any = intrinsic(_f64_bits_typer)


def _store_typer(width: int) -> Any:
    """An intrinsic that stores the ``width`` low bits of a uint64 at ``stage[p:]`` in one
    unaligned store (native order: used on little-endian machines only).

    Why: LLVM does not merge the byte stores of a shift loop; written byte by byte a double
    cost ~4.5 ns, and a status cycle writes ~230 of them."""
    def typer(typingctx: object, stage: Any, p: object, value: object) -> object:
        def codegen(context: Any, builder: ir.IRBuilder, signature: Any,
                    args: list[ir.Value]) -> ir.Value:
            arr = context.make_array(signature.args[0])(context, builder, args[0])
            ity = ir.IntType(width)
            v = args[2] if width == 64 else builder.trunc(args[2], ity)
            ptr = builder.bitcast(builder.gep(arr.data, [args[1]]), ity.as_pointer())
            builder.store(v, ptr, align=1)
            return context.get_dummy_value()

        return types.void(stage, types.int64, types.uint64), codegen

    return typer


_store_u64: Any = intrinsic(_store_typer(64))
_store_u32: Any = intrinsic(_store_typer(32))
_store_u16: Any = intrinsic(_store_typer(16))


_raw_memcpy: Any = cgutils.raw_memcpy  # (untyped)


def _copy_typer(typingctx: object, dst: Any, p: object, src: Any, a: object,
                n: object) -> object:
    """``dst[p:p + n] = src[a:a + n]`` as one memcpy (both contiguous uint8 buffers, never
    the same one): a byte loop over a template part cost ~1.5 ns a byte, and a status
    cycle copies ~1.6 kB of them."""
    def codegen(context: Any, builder: ir.IRBuilder, signature: Any,
                args: list[ir.Value]) -> ir.Value:
        d = context.make_array(signature.args[0])(context, builder, args[0])
        s = context.make_array(signature.args[2])(context, builder, args[2])
        _raw_memcpy(builder, builder.gep(d.data, [args[1]]),
                           builder.gep(s.data, [args[3]]), args[4], 1)
        return context.get_dummy_value()

    return types.void(dst, types.int64, src, types.int64, types.int64), codegen


_copy_bytes: Any = intrinsic(_copy_typer)
#: the single stores write native order: little-endian machines only (else byte by byte)
_LITTLE = sys.byteorder == "little"


@kernel("int64(uint8[::1], int64, uint64, int64)")
def put_uint(stage: U8, p: int, value: int | np.unsignedinteger[Any], size: int) -> int:
    """``value``'s ``size`` low bytes, little-endian, at ``p``; the position after them."""
    if _LITTLE and size == 8:
        _store_u64(stage, p, value)
    elif _LITTLE and size == 4:
        _store_u32(stage, p, value)
    elif _LITTLE and size == 2:
        _store_u16(stage, p, value)
    else:
        for j in range(size):
            stage[p + j] = (value >> np.uint64(8 * j)) & np.uint64(0xFF)
    return p + size


@kernel("int64(uint8[::1], int64, float64)")
def put_f8(stage: U8, p: int, x: float) -> int:
    return put_uint(stage, p, _f64_bits(x), 8)


@kernel("int64(uint8[::1], int64, " + RO_F8 + ")")
def put_f8s(stage: U8, p: int, a: F64) -> int:
    for i in range(a.shape[0]):
        p = put_f8(stage, p, a[i])
    return p


@kernel("int64(uint8[::1], int64, " + RO_B1 + ")")
def put_flags(stage: U8, p: int, a: B1) -> int:
    """A bool array as float64 0.0/1.0 (as ``astype(float64)``)."""
    for i in range(a.shape[0]):
        p = put_f8(stage, p, 1.0 if a[i] else 0.0)
    return p


@kernel("int64(uint8[::1], int64, " + RO_U8 + ", " + RO_I8 + ", int64)")
def put_head(stage: U8, p: int, heads: U8, offsets: I64, k: int) -> int:
    """Template part ``k``."""
    a = offsets[k]
    n = int(offsets[k + 1] - a)
    _copy_bytes(stage, p, heads, a, n)
    return p + n


@kernel("int64(" + RO_I8 + ", int64)")
def head_size(offsets: I64, k: int) -> int:
    return int(offsets[k + 1] - offsets[k])


@kernel("int64(uint8[::1], int64, float64, int64)")
def put_fixed(buf: U8, pos: int, x: float, d: int) -> int:
    """``"%.{d}f" % x`` at ``buf[pos:]``; the new position, or -1 out of the exact range."""
    if not math.isfinite(x):
        return put_special(buf, pos, x)
    hi, lo = two_product(abs(x), _POW10[d])
    if not hi < _TWO52:
        return -1
    n = round_half_even(hi, lo)
    if math.copysign(1.0, x) < 0.0:
        buf[pos] = 45  # - (as Python: "-0.0" for a negative that rounds to zero)
        pos += 1
    scale = 1
    for _ in range(d):
        scale *= 10
    pos = put_digits(buf, pos, n // scale, 0)
    if d == 0:
        return pos
    buf[pos] = 46  # .
    return put_digits(buf, pos + 1, n % scale, d)


@kernel("int64(uint8[::1], int64, int64)")
def put_int(buf: U8, pos: int, k: int) -> int:
    """``str(k)``."""
    if k < 0:
        buf[pos] = 45
        pos += 1
        if k == -9223372036854775808:
            return -1  # (its magnitude is not an int64)
        k = -k
    return put_digits(buf, pos, k, 0)


@kernel("int64(uint8[::1], int64, int64, boolean)")
def end_string(buf: U8, start: int, end: int, last: bool) -> int:
    """Close the CDR string whose text is ``buf[start + 4:end]``: its length (with the NUL)
    at ``start``, the NUL, and the padding to 4 unless it ends the message."""
    size = end - (start + 4) + 1
    put_uint(buf, start, np.uint64(size), 4)
    buf[end] = 0
    end += 1
    if not last:
        while size & 3:
            buf[end] = 0
            end += 1
            size += 1
    return end


@kernel("int64(uint8[::1], int64, " + BYTES + ")")
def put_bytes(buf: U8, pos: int, text: bytes) -> int:
    n = len(text)
    _copy_bytes(buf, pos, text, 0, n)
    return pos + n


@kernel("int64(uint8[::1], int64, " + RO_U8 + ", " + RO_I8 + ", int64, int64, " + BYTES + ", "
        + BYTES + ", " + RO_F8 + ", int64, int64)")
def put_status(buf: U8, p: int, heads: U8, offsets: I64, keys: int, strategy: int,
               status: bytes, saturated: bytes, numbers: F64, first: int,
               iterations: int) -> int:
    """The KeyValue sequence of the allocation status (the message's prefix already
    written): the keys are template parts ``keys``..``keys + 12`` (CDR string blocks), the
    strategy's text is part ``strategy``, the numbers are ``numbers[first:]`` in
    STATUS_LAYOUT order; the position after it, or -1 for a number out of range."""
    k_num = first
    last = STATUS_LAYOUT.shape[0] - 1
    for i in range(STATUS_LAYOUT.shape[0]):
        p = put_head(buf, p, heads, offsets, keys + i)
        kind = STATUS_LAYOUT[i]
        q = p + 4
        if kind == V_STRATEGY:
            q = put_head(buf, q, heads, offsets, strategy)
        elif kind == V_STATUS:
            q = put_bytes(buf, q, status)
        elif kind == V_SAT:
            q = put_bytes(buf, q, saturated)
        elif kind == V_INT:
            q = put_int(buf, q, iterations)
        else:
            q = put_fixed(buf, q, numbers[k_num], 1 if kind == V_F1 else 4)
            k_num += 1
        if q < 0:
            return -1
        p = end_string(buf, p, q, i == last)
    return p
