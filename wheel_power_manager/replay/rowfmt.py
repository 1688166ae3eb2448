"""The cycles.csv row formatted by a compiled kernel, byte for byte what Python's
``"%.6f"`` / ``"%.6g"`` give.

Why: the row has 3 + 2n + k + 6 numbers (31 for an 8-wheel vehicle and two strategies);
Python formats each in ~0.3 µs, so the row cost ~10 µs of a replay cycle.  Here the digits
are made in machine code.

How it stays exact: a number is scaled by an exact power of ten (10^0..10^22 are exact
doubles) with an error-free product (Dekker's two-product, no FMA: ``hi + lo`` is the exact
product), and the integer it rounds to (half to even, as Python's correctly rounded
conversion does) is decided from ``hi`` and ``lo`` exactly.  A number outside the range where
this holds (|x| ≥ 1e6 or < 1e-17 for ``%.6g``, |x| ≥ 4.5e9 for ``%.6f``) makes the kernel
give up on the row (-1), and the caller formats that row with Python's ``%`` as before.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel

U8 = npt.NDArray[np.uint8]
F64 = npt.NDArray[np.float64]

#: 10^0 .. 10^22, every one an exact double
_POW10 = np.array([10.0 ** i for i in range(23)])
_LOG10_2 = math.log10(2.0)
#: Dekker's splitting constant 2^27 + 1
_SPLIT = 134217729.0
#: |x| × 10^k below this: hi is at most 2^52, so its fraction is a multiple of its ulp
_TWO52 = 4503599627370496.0
#: longest field the kernel writes (``-1.23457e-17``, ``-4503599627.370496``) plus comma
MAX_FIELD = 20
_IN = "Array(float64, 1, 'A', readonly=True)"
_IN_U8 = "Array(uint8, 1, 'A', readonly=True)"


@kernel("UniTuple(float64, 2)(float64, float64)")
def two_product(a: float, b: float) -> tuple[float, float]:
    """(hi, lo) with hi = fl(a b) and hi + lo = a b exactly (no overflow assumed)."""
    p = a * b
    c = _SPLIT * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLIT * b
    bh = c - (c - b)
    bl = b - bh
    lo = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return p, lo


@kernel("int64(float64, float64)")
def round_half_even(hi: float, lo: float) -> int:
    """hi + lo (exact, 0 ≤ hi < 2^52, |lo| ≤ ulp(hi)/2) rounded to an integer, ties to even.

    The fraction of hi is a multiple of ulp(hi) (exact: hi - floor(hi) by Sterbenz), so a
    fraction other than 1/2 is at least ulp(hi) away from 1/2 and lo cannot change the side;
    at exactly 1/2, lo's sign decides, and lo = 0 is a true tie."""
    n = math.floor(hi)
    frac = hi - n
    if frac > 0.5:
        return n + 1
    if frac < 0.5:
        return n
    if lo > 0.0:
        return n + 1
    if lo < 0.0:
        return n
    return n + (n & 1)


@kernel("int64(uint8[:], int64, int64, int64)")
def put_digits(buf: U8, pos: int, n: int, width: int) -> int:
    """The decimal digits of n ≥ 0, zero-padded to ``width`` (0: as many as needed)."""
    k = 1
    m = n // 10
    while m > 0:
        k += 1
        m //= 10
    if k < width:
        k = width
    for i in range(k - 1, -1, -1):
        buf[pos + i] = 48 + n % 10
        n //= 10
    return pos + k


@kernel("void(uint8[:], int64, int64)")
def put_six(buf: U8, pos: int, n: int) -> None:
    """The six digits of 0 ≤ n < 10^6 at buf[pos:pos + 6] (divisions by the constant 10:
    multiplications in machine code)."""
    for i in range(5, -1, -1):
        buf[pos + i] = 48 + n % 10
        n //= 10


@kernel("int64(uint8[:], int64, float64)")
def put_special(buf: U8, pos: int, x: float) -> int:
    """nan, inf, -inf as Python writes them; -1 for a finite x."""
    if math.isnan(x):
        buf[pos] = 110  # n
        buf[pos + 1] = 97  # a
        buf[pos + 2] = 110  # n
        return pos + 3
    if math.isinf(x):
        if x < 0.0:
            buf[pos] = 45  # -
            pos += 1
        buf[pos] = 105  # i
        buf[pos + 1] = 110  # n
        buf[pos + 2] = 102  # f
        return pos + 3
    return -1


@kernel("int64(uint8[:], int64, float64)")
def put_f6(buf: U8, pos: int, x: float) -> int:
    """``"%.6f" % x`` at buf[pos:]; the new position, or -1 when out of the exact range."""
    if not math.isfinite(x):
        return put_special(buf, pos, x)
    a = abs(x)
    hi, lo = two_product(a, 1e6)
    if not hi < _TWO52:
        return -1
    n = round_half_even(hi, lo)
    if math.copysign(1.0, x) < 0.0:
        buf[pos] = 45
        pos += 1
    pos = put_digits(buf, pos, n // 1000000, 0)
    buf[pos] = 46  # .
    return put_digits(buf, pos + 1, n % 1000000, 6)


@kernel("int64(uint8[:], int64, float64)")
def put_g6(buf: U8, pos: int, x: float) -> int:
    """``"%.6g" % x`` at buf[pos:]; the new position, or -1 when out of the exact range."""
    if not math.isfinite(x):
        return put_special(buf, pos, x)
    if math.copysign(1.0, x) < 0.0:
        buf[pos] = 45
        pos += 1
    if x == 0.0:
        buf[pos] = 48
        return pos + 1
    a = abs(x)
    # the exponent of the first digit, e with a × 10^(5 - e) in [1e5, 1e6): from the
    # binary exponent (a in [2^(b-1), 2^b): e is floor((b - 1) log10 2) or one more),
    # corrected by the exact test below
    e = math.floor((math.frexp(a)[1] - 1) * _LOG10_2)
    # (into the exact range: outside it the test below moves e out again and gives up)
    e = min(max(e, -17), 5)
    hi = lo = 0.0
    found = False
    for _ in range(3):
        k = 5 - e
        if k < 0 or k > 22:
            return -1
        hi, lo = two_product(a, _POW10[k])
        if hi < 1e5 or (hi == 1e5 and lo < 0.0):
            e -= 1
        elif hi > 1e6 or (hi == 1e6 and lo >= 0.0):
            e += 1
        else:
            found = True
            break
    if not found:
        return -1
    n = round_half_even(hi, lo)
    if n == 1000000:
        n = 100000
        e += 1
    # how many of the six digits are left after stripping trailing zeros
    last = 5
    m = n
    while m % 10 == 0:
        m //= 10
        last -= 1
    if -4 <= e < 6:
        if e >= 0:
            # the digits one place right, then the integer part moved left over the point
            put_six(buf, pos + 1, n)
            for i in range(e + 1):
                buf[pos + i] = buf[pos + i + 1]
            if last > e:
                buf[pos + e + 1] = 46  # .
                return pos + last + 2
            return pos + e + 1
        buf[pos] = 48
        buf[pos + 1] = 46
        pos += 2
        for _ in range(-e - 1):
            buf[pos] = 48
            pos += 1
        put_six(buf, pos, n)
        return pos + last + 1
    put_six(buf, pos + 1, n)
    buf[pos] = buf[pos + 1]
    if last > 0:
        buf[pos + 1] = 46
        pos += last + 2
    else:
        pos += 1
    buf[pos] = 101  # e
    buf[pos + 1] = 45 if e < 0 else 43
    return put_digits(buf, pos + 2, abs(e), 2)


@kernel(f"int64(uint8[:], int64, {_IN})")
def put_g6_all(buf: U8, pos: int, xs: F64) -> int:
    """``",%.6g"`` for every x in xs; -1 when one is out of the exact range."""
    for i in range(xs.shape[0]):
        buf[pos] = 44
        pos = put_g6(buf, pos + 1, xs[i])
        if pos < 0:
            return -1
    return pos


#: :func:`format_cycle_row`'s ``vals``: these first, then the engine powers
(V_T, V_SPEED, V_DEMAND, V_FORCE, V_P_X, V_P_MU, V_PER_KM, V_SAFE) = range(8)
N_VALS = 8


@kernel(f"int64(uint8[:], int64, {_IN}, {_IN_U8}, {_IN}, {_IN})")
def format_cycle_row(buf: U8, pos: int, vals: F64, status: U8, torque: F64,
                     slip: F64) -> int:
    """One cycles.csv row (CycleLog's ``_row_format``, ``\r\n`` included) at buf[pos:]:
    ``vals`` V_* then the engine powers, the status name's bytes, the torques and slips.
    The new position, or -1 (nothing usable written) when a number is out of the exact
    range.  The caller keeps MAX_FIELD bytes per number free."""
    pos = put_f6(buf, pos, vals[V_T])
    if pos < 0:
        return -1
    for i in (V_SPEED, V_DEMAND, V_FORCE):
        buf[pos] = 44
        pos = put_g6(buf, pos + 1, vals[i])
        if pos < 0:
            return -1
    buf[pos] = 44
    pos += 1
    for i in range(status.shape[0]):
        buf[pos] = status[i]
        pos += 1
    buf[pos] = 44
    buf[pos + 1] = 48 if vals[V_SAFE] == 0.0 else 49
    pos += 2
    for i in (V_P_X, V_P_MU, V_PER_KM):
        buf[pos] = 44
        pos = put_g6(buf, pos + 1, vals[i])
        if pos < 0:
            return -1
    pos = put_g6_all(buf, pos, torque)
    if pos < 0:
        return -1
    pos = put_g6_all(buf, pos, slip)
    if pos < 0:
        return -1
    pos = put_g6_all(buf, pos, vals[N_VALS:])
    if pos < 0:
        return -1
    buf[pos] = 13
    buf[pos + 1] = 10
    return pos + 2


@kernel(f"UniTuple(int64, 2)(uint8[:], int64, float64[:, ::1], int64, {_IN_U8}, int64, int64)")
def format_cycle_rows(buf: U8, pos: int, rows: F64, count: int, status: U8, n_vals: int,
                      n: int) -> tuple[int, int]:
    """:func:`format_cycle_row` of ``rows[:count]`` one after another at buf[pos:], each
    row its ``n_vals`` values (V_* then the engine powers), then the ``n`` torques and the
    ``n`` slips: (the new position, the rows written), fewer than ``count`` when a row is
    declined (that one is not written).  The caller keeps MAX_FIELD bytes per number free.

    Why: one call for a batch of cycles' rows (a call each cost ~1 µs of dispatch, and the
    formatting code is cold again by the next cycle)."""
    for j in range(count):
        r = rows[j]
        p = format_cycle_row(buf, pos, r[:n_vals], status, r[n_vals:n_vals + n],
                             r[n_vals + n:n_vals + 2 * n])
        if p < 0:
            return pos, j
        pos = p
    return pos, count
