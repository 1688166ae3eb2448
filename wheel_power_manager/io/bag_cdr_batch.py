"""The read-ahead's JointState and Imu messages parsed together: :meth:`.JointStateParser.parse`
and :func:`.parse_imu` of each, with numpy over the whole batch instead of 5-9 µs of Python
per message.

Messages of the parser's fixed layout (same frame_id, names and position count as the last
message it parsed fully, velocities and efforts of every joint: what a recording is made
of) are checked and read as columns of one array.  The first message that is not accepted
that way, and everything after it, goes through ``parse`` one by one until the layout is
usable again (``parse`` may learn a new layout from it), so the results and the parser's
state are those of calling ``parse`` on each message in order.  test_bag_cdr_batch checks
that on valid, damaged and out-of-range messages.

Imu messages (no state) of one length and header (the frame_id of the first, which
``parse_imu`` checks) are read as columns the same way; any other goes through
``parse_imu``.
"""

from __future__ import annotations

from collections.abc import Sequence
from struct import error as struct_error

import numpy as np

from msg_adapters.ros_inputs import (
    MAX_ACCEL_MPS2,
    MAX_GYRO_RADPS,
    MAX_WHEEL_SPEED_RADPS,
    MAX_WHEEL_TORQUE_NM,
)

from ..core.vehicle import FloatArray
from .bag_cdr import _IMU, JointStateParser, _align8, _header, parse_imu

Parsed = tuple[float | None, FloatArray, FloatArray] | None

#: fewer messages than this are parsed one by one (numpy's fixed costs)
MIN_BATCH = 6


def parse_joint_states(parser: JointStateParser, datas: Sequence[bytes]) -> list[Parsed]:
    """``[parser.parse(d) for d in datas]``, faster."""
    out: list[Parsed] = []
    start = 0
    while start < len(datas):
        done = _known_prefix(parser, datas, start)
        out += done
        start += len(done)
        if start < len(datas):
            # not of the layout (or too few left): this one the usual way, which may learn
            out.append(parser.parse(datas[start]))
            start += 1
    return out


def _column(raw: bytes, rows: int, row_size: int, dtype: str, offset: int,
            width: int = 0) -> np.ndarray:
    """A field of every message (``width`` values, or a scalar) as an array over ``raw``,
    the messages' bytes one after the other, ``row_size`` bytes each."""
    shape = (rows, width) if width else (rows,)
    strides = (row_size, np.dtype(dtype).itemsize) if width else (row_size,)
    return np.ndarray(shape, dtype=dtype, buffer=raw, offset=offset, strides=strides)


def _known_prefix(parser: JointStateParser, datas: Sequence[bytes],
                  start: int) -> list[Parsed]:
    """The results of the longest run of messages from ``start`` that the fixed layout
    accepts (each exactly what ``parse`` returns for it); empty when there is none worth
    doing together."""
    layout = parser.layout
    n_left = len(datas) - start
    if layout is None or n_left < MIN_BATCH:
        return []
    prefix, vel_count, vel, eff_count, whole = layout
    # the layout's struct: stamp to the velocities (vel - 4 bytes), the effort count and
    # its padding (8), then the velocities and the efforts (8 bytes each)
    count = (whole.size - (vel - 4) - 8) // 16
    size = len(datas[start])
    end = eff_count + 8 + 8 * count
    # the known path's size checks: the whole layout present, at most 3 bytes of padding
    if not (end <= size <= end + 3 and size >= 4 + whole.size):
        return []
    run = 0
    for d in datas[start:]:
        if len(d) != size:
            break
        run += 1
    if run < MIN_BATCH:
        return []
    raw = b"".join(datas[start:start + run])

    def column(dtype: str, offset: int, width: int = 0) -> np.ndarray:
        return _column(raw, run, size, dtype, offset, width)

    sec = column("<i4", 4)
    nsec = column("<u4", 8)
    velocity = column("<f8", vel, count)
    effort = column("<f8", eff_count + 8, count)
    ok = ((column("u1", 0) == 0) & (column("u1", 1) == 1)
          & (column("u1", 12, len(prefix)) == np.frombuffer(prefix, np.uint8)).all(axis=1)
          & (column("<u4", vel_count) == count) & (column("<u4", eff_count) == count)
          & (nsec < 1_000_000_000)
          # finite and within the bound (NaN fails the comparison)
          & (np.abs(velocity) <= MAX_WHEEL_SPEED_RADPS).all(axis=1)
          & (np.abs(effort) <= MAX_WHEEL_TORQUE_NM).all(axis=1))
    accepted = run if bool(ok.all()) else int(np.argmin(ok))
    if accepted == 0:
        return []
    sel = list(parser.selection)
    speeds = velocity[:accepted, sel]  # new arrays, in wheel order
    torques = effort[:accepted, sel]
    # (iterating the arrays gives their rows, as speeds[k] does, without the index)
    return [(None if s == 0 and ns == 0 else s + ns * 1e-9, v, t)
            for s, ns, v, t in zip(sec[:accepted].tolist(), nsec[:accepted].tolist(),
                                   speeds, torques, strict=True)]


ImuParsed = tuple[float | None, FloatArray | None, FloatArray | None] | None
#: Imu doubles: angular velocity 13-15 (its covariance from 16), linear acceleration 25-27
#: (its covariance from 28)
_GYRO, _GYRO_COV, _ACCEL, _ACCEL_COV = 13, 16, 25, 28


def parse_imus(datas: Sequence[bytes]) -> list[ImuParsed]:
    """``[parse_imu(d) for d in datas]``, faster."""
    out: list[ImuParsed] = []
    start = 0
    while start < len(datas):
        done = _imu_run(datas, start)
        out += done
        start += len(done)
        if start < len(datas) and not done:
            out.append(parse_imu(datas[start]))
            start += 1
    return out


def _imu_run(datas: Sequence[bytes], start: int) -> list[ImuParsed]:
    """The results of the messages from ``start`` of the first one's length and header
    (frame_id), each exactly what ``parse_imu`` returns for it; empty when too few."""
    first = datas[start]
    size = len(first)
    try:
        _, end = _header(first)  # the frame_id's checks (UTF-8), once for all
    except (ValueError, UnicodeDecodeError, IndexError, struct_error):
        return []
    head = first[12:end]
    run = 0
    for d in datas[start:]:
        if len(d) != size or not d.startswith(head, 12):
            break
        run += 1
    pos = _align8(end)
    if run < MIN_BATCH or not pos + _IMU.size <= size <= pos + _IMU.size + 3:
        return []
    raw = b"".join(datas[start:start + run])
    sec = _column(raw, run, size, "<i4", 4)
    nsec = _column(raw, run, size, "<u4", 8)
    v = _column(raw, run, size, "<f8", pos, 37)
    has_accel = v[:, _ACCEL_COV] != -1.0
    has_gyro = v[:, _GYRO_COV] != -1.0
    accel = v[:, _ACCEL:_ACCEL + 3]  # new arrays below, of the accepted rows
    gyro = v[:, _GYRO:_GYRO + 3]
    ok = ((_column(raw, run, size, "u1", 0) == 0) & (_column(raw, run, size, "u1", 1) == 1)
          & (nsec < 1_000_000_000) & (has_accel | has_gyro)
          # within the bounds where given (NaN fails the comparison)
          & (~has_accel | (np.abs(accel) <= MAX_ACCEL_MPS2).all(axis=1))
          & (~has_gyro | (np.abs(gyro) <= MAX_GYRO_RADPS).all(axis=1)))
    accels, gyros = np.array(accel), np.array(gyro)
    results: list[ImuParsed] = []
    append = results.append
    # (iterating the arrays gives their rows, as accels[k] does, without the index)
    for k, (s, ns, good, a, g, acc, gyr) in enumerate(zip(
            sec.tolist(), nsec.tolist(), ok.tolist(), has_accel.tolist(), has_gyro.tolist(),
            accels, gyros, strict=True)):
        if not good:
            append(parse_imu(datas[start + k]))  # its own verdict
            continue
        append((None if s == 0 and ns == 0 else s + ns * 1e-9, acc if a else None,
                gyr if g else None))
    return results
