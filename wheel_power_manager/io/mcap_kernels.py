"""MCAP Message records framed by compiled code straight into the bag's staging buffer
(:class:`.bag_journal.McapQueue`): any message's CDR bytes (:func:`stage_raw`), and a replay
cycle's outputs from their values (:func:`stage_commands`, :func:`stage_status`).

Why: a status cycle's outputs are nine messages and ~190 float64 values.  Assembled in
Python (a ``tobytes`` or ``struct.pack`` per array, a join per message, the allocation
status formatted value by value) and framed one record at a time (a ``pack``, the chunk's
index as a list of tuples), they cost ~30 µs of a replay cycle.  Here each value is written
once, as its bytes, into the record it belongs to, and each record is indexed (channel,
time, offset in its chunk) in an int64 table.

The bytes are those of the Python path (:meth:`.bag_outputs.OutputRecorder._fast_bytes`,
framed as rosbags' ``McapWriter.write`` frames a message): the same template heads, the
values in the encoders' order, doubles little-endian, stamps as ``bag_templates.stamp_bytes``
rounds them, the status's numbers as Python's ``%`` formats them (:mod:`.cdr_kernels`).  The
recorder compares its first cycles with the Python path (:mod:`.bag_staged`) and keeps to
that path if they ever differ; test_replay_stage compares whole recordings.

The chunks are rosbags' (a chunk ends right after the record that takes it past
CHUNK_BYTES): the state (ST_*) says where the chunk ends when a put crossed it, and the put
returns SPLIT so the caller closes that chunk.  A put writes nothing into the state unless
it succeeds; otherwise it returns a code: ``BAD_BASE`` (the chunk's offset is to be read
first), ``BAD_SPACE`` (make room: compiled code does not check indices, so a put checks its
room before writing anything), or, for input the Python path refuses or formats its own way,
``BAD_TORQUE`` (shape or a non-finite value), ``BAD_SIZE`` (another size than the first
cycle's), ``BAD_STAMP`` (seconds outside builtin_interfaces/Time's int32), ``BAD_VALUE`` (a
status number out of :func:`.cdr_kernels.put_fixed`'s exact range): the caller then takes
the Python path, which raises or writes as it always did.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.jit import kernel
from .cdr_kernels import (
    B1,
    BYTES,
    F64,
    I64,
    MAX_NUMBER,
    RO_B1,
    RO_F8,
    RO_I8,
    RO_U8,
    STATUS_LAYOUT,
    U8,
    head_size,
    put_bytes,
    put_f8,
    put_f8s,
    put_flags,
    put_head,
    put_status,
    put_uint,
)

BAD_TORQUE = -1
BAD_SIZE = -2
BAD_STAMP = -3
BAD_SPACE = -4
BAD_VALUE = -5
BAD_BASE = -6
#: a put went well and took the chunk past its size: close it (McapQueue.close_split)
SPLIT = 1

#: an MCAP Message record's header: opcode, record length, channel, sequence, two times
RECORD_HEAD = 31
#: the template parts, in ``heads``/``head_offsets`` order (OutputRecorder._heads), then
#: the allocation status's key blocks (H_KEYS, 13) and its strategy's text (H_STRATEGY)
(H_CMD, H_WCMD, H_WCMD_MID, H_EST, H_VEL, H_VEL_MID, H_WHEELS, H_EFF, H_MOB,
 H_TRIP) = range(10)
N_HEADS = 10
H_KEYS = N_HEADS
H_STRATEGY = H_KEYS + len(STATUS_LAYOUT)
N_PARTS = H_STRATEGY + 1
#: the status cycle's scalars: the cycle's time, then the estimate's seven scalars
#: (ESTIMATE_SCALARS: t, speed, speed variance, accel, accel variance, yaw rate, grade), the
#: efficiency's 12 and the mobility's 5 values (efficiency_values, mobility_values), the
#: allocation status's 9 numbers (total, unallocated force, yaw moment, unallocated yaw
#: moment, solve time, slip loss, driveline loss, p_x, p_mu), then the trip's values
S_T = 0
S_EST = 1
S_EFF = S_EST + 7
S_MOB = S_EFF + 12
S_ALLOC = S_MOB + 5
S_TRIP = S_ALLOC + 9
#: the constants of a recorder's staged puts in one int64 array (a kernel argument each
#: cost ~0.1 µs of dispatch): the wheels, the trip's values, the nine topics' channel ids
#: (the commands first), then the template parts' offsets (N_PARTS + 1, ``heads`` order)
P_N = 0
P_TRIP = 1
P_CIDS = 2
P_OFFSETS = P_CIDS + 9
N_PLAN = P_OFFSETS + N_PARTS + 1
#: the velocity's covariance: 36 values, all zero but [0] (the speed variance) and [35]
_VEL_ZEROS = 34
#: rosbags' McapWriter closes a chunk once it is larger than this (storage_mcap.McapWriter)
CHUNK_BYTES = 2**20
#: the stage's state (an int64 array): the end of what is staged, the offset in its chunk
#: of stage[0], the records indexed, where the current chunk ends when a record took it
#: past CHUNK_BYTES (-1: not yet) with the records up to there, and 1 when the offset of
#: stage[0] is to be read from the chunk first (a put returns BAD_BASE then)
ST_POS, ST_BASE, ST_NI, ST_SPLIT_POS, ST_SPLIT_NI, ST_REBASE = range(6)
N_STATE = 6


@kernel("int64(uint8[::1], int64, int64, int64, int64)")
def put_record_head(stage: U8, p: int, cid: int, t_ns: int, n_data: int) -> int:
    """An MCAP Message record's header (``bag_journal.MCAP_MESSAGE``) for ``n_data`` bytes of
    message: opcode 5, record length, channel id, sequence 0, log and publish time."""
    stage[p] = 5
    p = put_uint(stage, p + 1, np.uint64(22 + n_data), 8)
    p = put_uint(stage, p, np.uint64(cid), 2)
    p = put_uint(stage, p, np.uint64(0), 4)
    p = put_uint(stage, p, np.uint64(t_ns), 8)
    return put_uint(stage, p, np.uint64(t_ns), 8)


@kernel("int64(uint8[::1], int64, float64)")
def put_stamp(stage: U8, p: int, t_s: float) -> int:
    """builtin_interfaces/Time as ``bag_templates.stamp_bytes`` makes it (floor seconds,
    nanoseconds rounded half to even and capped; non-finite → zero), or BAD_STAMP for
    seconds outside int32 (where ``struct`` refuses)."""
    sec = 0.0
    ns = 0.0
    if math.isfinite(t_s):
        sec = math.floor(t_s)
        ns = min(np.rint((t_s - sec) * 1e9), 999_999_999.0)
    if not -2147483648.0 <= sec <= 2147483647.0:
        return BAD_STAMP
    p = put_uint(stage, p, np.uint64(np.int64(sec) & 0xFFFFFFFF), 4)
    return put_uint(stage, p, np.uint64(np.int64(ns)), 4)


@kernel("boolean(" + RO_F8 + ", int64)")
def publishable(torque: F64, n: int) -> bool:
    """``OutputRecorder._torque_bytes``'s check: n values whose sum (left to right, as
    Python's ``sum``) is finite."""
    if torque.shape[0] != n:
        return False
    s = 0.0
    for i in range(n):
        s += torque[i]
    return math.isfinite(s)


@kernel("int64(" + RO_I8 + ", int64)")
def commands_size(offsets: I64, n: int) -> int:
    """The bytes :func:`stage_commands` writes for ``n`` wheels."""
    return (2 * RECORD_HEAD + head_size(offsets, H_CMD) + head_size(offsets, H_WCMD) + 8
            + head_size(offsets, H_WCMD_MID) + 16 * n)


@kernel("int64(" + RO_I8 + ", int64, int64, int64)")
def status_size(offsets: I64, n: int, n_trip: int, n_status: int) -> int:
    """At most the bytes :func:`stage_status` writes for ``n`` wheels, ``n_trip`` trip values
    and ``n_status`` bytes of the allocation status's prefix and texts."""
    size = commands_size(offsets, n) + 7 * RECORD_HEAD + n_status
    for h in range(H_EST, N_PARTS):
        size += head_size(offsets, h)
    # each status value: its length, NUL and padding (8), a number at most MAX_NUMBER
    size += len(STATUS_LAYOUT) * (8 + MAX_NUMBER)
    return size + 8 * ((7 + 9 * n) + (1 + 7 + _VEL_ZEROS + 1) + 4 * n + 12 + 5 + n_trip)


@kernel("void(int64[::1], int64[:, ::1], int64, int64, int64, int64)")
def index_record(st: I64, index: I64, cid: int, t_ns: int, p: int, end: int) -> None:
    """Index the record at stage[p:end] (``st``: the stage's state, ST_*): channel, time,
    offset in its chunk.  The record that takes the chunk past CHUNK_BYTES ends the chunk
    (as rosbags' McapWriter closes it right after that message): the records after it are
    offset from its end, and ST_SPLIT_* say where the chunk ends."""
    ni = st[ST_NI]
    index[0, ni] = cid
    index[1, ni] = t_ns
    index[2, ni] = st[ST_BASE] + p
    st[ST_NI] = ni + 1
    if st[ST_BASE] + end > CHUNK_BYTES and st[ST_SPLIT_POS] < 0:
        st[ST_SPLIT_POS] = end
        st[ST_SPLIT_NI] = ni + 1
        st[ST_BASE] = -end


@kernel("int64(uint8[::1], int64[::1], int64[:, ::1], int64, int64, " + RO_U8 + ", " + RO_I8
        + ", int64, int64)")
def open_record(stage: U8, st: I64, index: I64, cid: int, t_ns: int, heads: U8,
                offsets: I64, h: int, n_data: int) -> int:
    """A record of ``n_data`` bytes of message on ``cid`` at the stage's end, indexed, its
    message starting with template part ``h``: the position after that part (the caller
    writes the rest, up to the new ST_POS)."""
    p = st[ST_POS]
    end = p + RECORD_HEAD + n_data
    index_record(st, index, cid, t_ns, p, end)
    st[ST_POS] = end
    return put_head(stage, put_record_head(stage, p, cid, t_ns, n_data), heads, offsets, h)


@kernel("int64(uint8[::1], int64[::1], int64[:, ::1], int64, int64, " + BYTES + ")")
def stage_raw(stage: U8, state: I64, index: I64, cid: int, t_ns: int, data: bytes) -> int:
    """One message of CDR bytes ``data``: 0 or SPLIT, or BAD_BASE / BAD_SPACE (nothing
    staged)."""
    if state[ST_REBASE]:
        return BAD_BASE
    p = state[ST_POS]
    n = len(data)
    end = p + RECORD_HEAD + n
    if end > stage.shape[0] or state[ST_NI] >= index.shape[1]:
        return BAD_SPACE
    put_bytes(stage, put_record_head(stage, p, cid, t_ns, n), data)
    index_record(state, index, cid, t_ns, p, end)
    state[ST_POS] = end
    return SPLIT if state[ST_SPLIT_POS] >= 0 else 0


@kernel("int64(uint8[::1], int64[::1], int64[:, ::1], " + RO_U8 + ", " + RO_I8 + ", " + RO_I8
        + ", int64, float64, " + RO_F8 + ", int64)")
def put_commands(stage: U8, st: I64, index: I64, heads: U8, offsets: I64, cids: I64,
                 t_ns: int, t_s: float, torque: F64, n: int) -> int:
    """The cycle's commands (``torque`` checked): the Float64MultiArray on ``cids[0]``,
    the JointState (stamp ``t_s``) on ``cids[1]``; 0 or BAD_STAMP."""
    p = open_record(stage, st, index, cids[0], t_ns, heads, offsets, H_CMD,
                    head_size(offsets, H_CMD) + 8 * n)
    put_f8s(stage, p, torque)
    size = head_size(offsets, H_WCMD) + 8 + head_size(offsets, H_WCMD_MID) + 8 * n
    p = put_stamp(stage, open_record(stage, st, index, cids[1], t_ns, heads, offsets, H_WCMD,
                                     size), t_s)
    if p < 0:
        return p
    put_f8s(stage, put_head(stage, p, heads, offsets, H_WCMD_MID), torque)
    return 0


@kernel("int64(uint8[::1], int64[::1], int64[:, ::1], " + RO_U8 + ", " + RO_I8
        + ", int64, float64, " + RO_F8 + ")")
def stage_commands(stage: U8, state: I64, index: I64, heads: U8, plan: I64, t_ns: int,
                   t_s: float, torque: F64) -> int:
    """:func:`put_commands` at the stage's end (``plan``: P_*): 0 or SPLIT, or a BAD_* code
    with nothing staged."""
    n = plan[P_N]
    offsets = plan[P_OFFSETS:]
    cids = plan[P_CIDS:P_OFFSETS]
    if not publishable(torque, n):
        return BAD_TORQUE
    if state[ST_REBASE]:
        return BAD_BASE
    if (state[ST_POS] + commands_size(offsets, n) > stage.shape[0]
            or state[ST_NI] + 2 > index.shape[1]):
        return BAD_SPACE
    st = state.copy()  # (committed once every record is written)
    code = put_commands(stage, st, index, heads, offsets, cids, t_ns, t_s, torque, n)
    if code != 0:
        return code
    state[:] = st
    return SPLIT if st[ST_SPLIT_POS] >= 0 else 0


@kernel("int64(uint8[::1], int64[::1], int64[:, ::1], int64, int64, " + RO_U8 + ", "
        + RO_I8 + ", int64, " + RO_F8 + ", int64, int64)")
def put_doubles(stage: U8, st: I64, index: I64, cid: int, t_ns: int, heads: U8,
                offsets: I64, h: int, values: F64, first: int, count: int) -> int:
    """A record on ``cid`` of template part ``h`` and ``values[first:first + count]``."""
    p = open_record(stage, st, index, cid, t_ns, heads, offsets, h,
                    head_size(offsets, h) + 8 * count)
    for i in range(count):
        p = put_f8(stage, p, values[first + i])
    return p


@kernel("int64(uint8[::1], int64[::1], int64[:, ::1], " + RO_U8 + ", " + RO_I8
        + ", int64, " + RO_F8 + ", " + RO_F8 + ", " + ", ".join([RO_F8] * 8)
        + ", " + RO_B1 + ", " + ", ".join([RO_F8] * 3) + ", " + RO_B1 + ", " + BYTES
        + ", " + BYTES + ", " + BYTES + ", int64)")
def stage_status(stage: U8, state: I64, index: I64, heads: U8, plan: I64, t_ns: int,
                 sc: F64, torque: F64, slip: F64, slip_var: F64, load: F64, load_var: F64,
                 radius: F64, utilisation: F64, peak: F64, peak_var: F64, valid: B1,
                 a_torque: F64, a_force: F64, a_slip: F64, a_saturated: B1, prefix: bytes,
                 status: bytes, saturated: bytes, iterations: int) -> int:
    """A status cycle's nine messages on the plan's (P_*) channels at the stage's end: the
    commands, the estimate (scalars ``sc[S_EST:]``, then the wheel table by rows), the
    velocity, the allocation status (``prefix``: its CDR up to the KeyValue sequence; ``status``,
    ``saturated``: the texts of those values; the numbers at ``sc[S_ALLOC:]``), the
    allocation's wheel table, the efficiency, the mobility and the trip (``sc``'s values at
    S_EFF, S_MOB, S_TRIP).  0 or SPLIT, or a BAD_* code with nothing staged."""
    n = plan[P_N]
    n_trip = plan[P_TRIP]
    offsets = plan[P_OFFSETS:]
    cids = plan[P_CIDS:P_OFFSETS]
    if not publishable(torque, n):
        return BAD_TORQUE
    est_n = (slip.shape[0] + slip_var.shape[0] + load.shape[0] + load_var.shape[0]
             + radius.shape[0] + utilisation.shape[0] + peak.shape[0] + peak_var.shape[0]
             + valid.shape[0])
    wheels_n = a_torque.shape[0] + a_force.shape[0] + a_slip.shape[0] + a_saturated.shape[0]
    if est_n != 9 * n or wheels_n != 4 * n:
        return BAD_SIZE
    if state[ST_REBASE]:
        return BAD_BASE
    texts = len(prefix) + len(status) + len(saturated)
    if (state[ST_POS] + status_size(offsets, n, n_trip, texts) > stage.shape[0]
            or state[ST_NI] + 9 > index.shape[1]):
        return BAD_SPACE
    st = state.copy()  # (committed once every record is written)
    code = put_commands(stage, st, index, heads, offsets, cids, t_ns, sc[S_T], torque, n)
    if code != 0:
        return code
    p = open_record(stage, st, index, cids[2], t_ns, heads, offsets, H_EST,
                    head_size(offsets, H_EST) + 8 * (7 + est_n))
    for i in range(7):
        p = put_f8(stage, p, sc[S_EST + i])
    for row in (slip, slip_var, load, load_var, radius, utilisation, peak, peak_var):
        p = put_f8s(stage, p, row)
    put_flags(stage, p, valid)
    size = (head_size(offsets, H_VEL) + 8 + head_size(offsets, H_VEL_MID)
            + 8 * (7 + _VEL_ZEROS + 1))
    p = put_stamp(stage, open_record(stage, st, index, cids[3], t_ns, heads, offsets, H_VEL,
                                     size), sc[S_EST])
    if p < 0:
        return p
    p = put_head(stage, p, heads, offsets, H_VEL_MID)
    var = sc[S_EST + 2]
    # velocity_bytes: the twist (linear.x, four zeros, angular.z), the covariance's [0]
    # (the speed variance or -1), 34 zeros and [35] = -1
    for x in (sc[S_EST + 1], 0.0, 0.0, 0.0, 0.0, sc[S_EST + 5],
              var if math.isfinite(var) else -1.0):
        p = put_f8(stage, p, x)
    for _ in range(_VEL_ZEROS):
        p = put_f8(stage, p, 0.0)
    put_f8(stage, p, -1.0)
    # the allocation status: its record's header once its size is known
    p = st[ST_POS]
    start = p + RECORD_HEAD
    end = put_status(stage, put_bytes(stage, start, prefix), heads, offsets, H_KEYS,
                     H_STRATEGY, status, saturated, sc, S_ALLOC, iterations)
    if end < 0:
        return BAD_VALUE
    put_record_head(stage, p, cids[4], t_ns, end - start)
    index_record(st, index, cids[4], t_ns, p, end)
    st[ST_POS] = end
    p = open_record(stage, st, index, cids[5], t_ns, heads, offsets, H_WHEELS,
                    head_size(offsets, H_WHEELS) + 8 * wheels_n)
    put_flags(stage, put_f8s(stage, put_f8s(stage, put_f8s(stage, p, a_torque), a_force),
                             a_slip), a_saturated)
    put_doubles(stage, st, index, cids[6], t_ns, heads, offsets, H_EFF, sc, S_EFF, 12)
    put_doubles(stage, st, index, cids[7], t_ns, heads, offsets, H_MOB, sc, S_MOB, 5)
    put_doubles(stage, st, index, cids[8], t_ns, heads, offsets, H_TRIP, sc, S_TRIP, n_trip)
    state[:] = st
    return SPLIT if st[ST_SPLIT_POS] >= 0 else 0
