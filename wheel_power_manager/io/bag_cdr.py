"""CDR (ROS 2 serialization) by hand for the replay's per-cycle messages.

A ``--fast`` replay decodes about two input messages and writes about seven output messages
per control cycle; through rosbags' generic (de)serializers and the rclpy message classes
that costs ~0.5 ms per cycle, more than the whole cycle budget.  The messages are few and
their layouts fixed, so:

- outputs are **templates** (:mod:`.bag_templates`): the bytes of a message serialized once
  by the reference path (the ``msg_adapters.ros_outputs`` encoders, serialized with the
  typestore), with the parts that change per cycle (header stamp, the trailing float64
  data) patched in;
- inputs are parsed with ``struct`` on the **happy path only**: a parser returns ``None`` for
  anything unusual (other byte order, new joint names, a value the adapters would reject, a
  size mismatch) and the caller falls back to rosbags + ``msg_adapters.ros_inputs``, which
  gives the exact result or error message.  What a parser accepts it decodes exactly as the
  adapters do (test_replay_io compares both on every message of the test bags).

Offsets are absolute in the serialized bytes; CDR aligns relative to the end of the 4-byte
encapsulation header, hence the ``- 4`` in the alignment helpers.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable, Sequence

import numpy as np

from msg_adapters.ros_inputs import (
    MAX_ACCEL_MPS2,
    MAX_DEMAND_ACCEL_MPS2,
    MAX_DEMAND_YAW_ACCEL_RADPS2,
    MAX_GROUND_SPEED_MPS,
    MAX_GYRO_RADPS,
    MAX_WHEEL_SPEED_RADPS,
    MAX_WHEEL_TORQUE_NM,
)

from ..core.vehicle import FloatArray

#: little-endian plain CDR, what every ROS 2 middleware writes on x86/ARM
CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_F64 = struct.Struct("<d")
_STAMP = struct.Struct("<iI")
_HEADER = struct.Struct("<iII")  # stamp sec, nanosec, frame_id length (with its NUL)
_IMU = struct.Struct("<37d")  # orientation 4, cov 9, angular velocity 3, cov 9, accel 3, cov 9
#: what garbage bytes raise while parsing
_GARBAGE = (struct.error, ValueError, UnicodeDecodeError, IndexError)
_LINEAR_X_IN_ODOM = 7 + 36  # after pose.pose (7) and pose.covariance (36)
_ODOM_DOUBLES = 7 + 36 + 6 + 36


def _align4(pos: int) -> int:
    return pos + (-(pos - 4) & 3)


def _align8(pos: int) -> int:
    return pos + (-(pos - 4) & 7)


# --------------------------------------------------------------------------- inputs


def _header(data: bytes) -> tuple[float | None, int]:
    """(header stamp s or None when zero, position after frame_id); raises on garbage."""
    sec, nsec, flen = _HEADER.unpack_from(data, 4)
    end = 16 + flen
    if flen == 0 or nsec >= 1_000_000_000 or data[end - 1] != 0:
        raise ValueError("unusual header")
    data[16:end - 1].decode()  # rosbags rejects a frame_id that is not UTF-8
    stamp = None if sec == 0 and nsec == 0 else sec + nsec * 1e-9
    return stamp, end


def _strings_end(data: bytes, pos: int) -> int:
    """The end of a sequence<string> starting at ``pos`` (aligned)."""
    (count,) = _U32.unpack_from(data, pos)
    pos += 4
    for _ in range(count):
        pos = _align4(pos)
        (n,) = _U32.unpack_from(data, pos)
        pos += 4 + n
    if pos > len(data):
        raise ValueError("string sequence beyond the message")
    return pos


def _size_ok(data: bytes, end: int) -> bool:
    # rosbags' check: at most 3 bytes of padding after the last field
    return end <= len(data) <= end + 3


def _within(values: tuple[float, ...], bound: float) -> bool:
    """All finite and within ±bound (the adapters' checks): a NaN or inf makes the sum
    non-finite, and finite values within the bound cannot overflow it."""
    return -bound <= min(values) and max(values) <= bound and math.isfinite(sum(values))


class JointStateParser:
    """sensor_msgs/JointState → (stamp, speed, torque) in wheel order, for a name list that
    :meth:`learn` has seen accepted by ``msg_adapters.ros_inputs.JointStateDecoder``."""

    def __init__(self, joint_names: Sequence[str]) -> None:
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        self._names: bytes | None = None
        self._pick: Callable[[tuple[float, ...]], tuple[float, ...]] = tuple
        self._values: struct.Struct | None = None
        #: (bytes from the frame_id to the position count, where the velocity count, the
        #: velocities and the effort count are) of the last fully parsed message
        self._layout: tuple[bytes, int, int, int, struct.Struct] | None = None
        #: the message's index of each wheel's joint, in wheel order (learnt)
        self.selection: tuple[int, ...] = ()

    def learn(self, data: bytes, names: Sequence[str]) -> None:
        """Remember the name block of an accepted message (its bytes and the wheel order)."""
        try:
            if not data.startswith(CDR_LE[:2]):
                return
            _, pos = _header(data)
            pos = _align4(pos)
            end = _strings_end(data, pos)
        except _GARBAGE:
            return
        index = {n: i for i, n in enumerate(names)}
        sel = [index[j] for j in self.joint_names]
        self._names = data[pos:end]
        self.selection = tuple(sel)
        self._values = struct.Struct(f"<{len(names)}d")
        self._layout = None
        if sel == list(range(len(names))):
            self._pick = tuple
        elif len(sel) == 1:
            self._pick = lambda v: (v[sel[0]],)
        else:
            self._pick = operator.itemgetter(*sel)

    @property
    def layout(self) -> tuple[bytes, int, int, int, struct.Struct] | None:
        """The fixed layout :meth:`parse` tries first (see ``_parse_known``), or None."""
        return self._layout if self._values is not None else None

    def parse(self, data: bytes) -> tuple[float | None, FloatArray, FloatArray] | None:
        layout = self._layout
        if layout is not None and data.startswith(layout[0], 12):
            got = self._parse_known(data, layout)
            if got is not None:
                return got
        return self._parse(data)

    def _parse_known(self, data: bytes, layout: tuple[bytes, int, int, int, struct.Struct]
                     ) -> tuple[float | None, FloatArray, FloatArray] | None:
        """A message whose bytes from the frame_id to the position count equal those of a
        message :meth:`_parse` accepted (same frame_id, names, number of positions): the
        counts and values sit at fixed offsets.  None: let :meth:`_parse` decide."""
        values = self._values
        if values is None or not data.startswith(CDR_LE[:2]):
            return None
        _, vel_count, vel, eff_count, whole = layout
        count = values.size // 8
        try:
            # stamp, velocity count, velocities, effort count, efforts: one unpack
            v = whole.unpack_from(data, 4)
            if v[2] != count or v[3 + count] != count:
                raise ValueError("not a message with efforts")
            sec, nsec = v[0], v[1]
            velocity, effort = v[3:3 + count], v[4 + count:]
            end = eff_count + 8 + values.size
        except _GARBAGE:
            try:
                sec, nsec = _STAMP.unpack_from(data, 4)
                (n_vel,) = _U32.unpack_from(data, vel_count)
                if n_vel != count:
                    return None
                (n_eff,) = _U32.unpack_from(data, eff_count)
                velocity = values.unpack_from(data, vel)
                effort = None
                if n_eff:
                    if n_eff != count:
                        return None
                    end = eff_count + 8 + values.size
                    effort = values.unpack_from(data, eff_count + 8)
                else:
                    end = eff_count + 4
            except _GARBAGE:
                return None
        if (nsec >= 1_000_000_000 or not _size_ok(data, end)
                or not _within(velocity, MAX_WHEEL_SPEED_RADPS)):
            return None
        torque = self._torque(effort)
        if torque is None:
            return None
        stamp = None if sec == 0 and nsec == 0 else sec + nsec * 1e-9
        return stamp, np.array(self._pick(velocity)), torque

    def _torque(self, effort: tuple[float, ...] | None) -> FloatArray | None:
        """The wheels' torques from a message's effort (NaN: none given); None when one is
        beyond the plausible range (the message is rejected)."""
        if effort is None:
            return np.full(self.n, np.nan)
        if _within(effort, MAX_WHEEL_TORQUE_NM):
            return np.array(self._pick(effort))
        return None

    def _parse(self, data: bytes) -> tuple[float | None, FloatArray, FloatArray] | None:
        names, values = self._names, self._values
        if names is None or values is None or not data.startswith(CDR_LE[:2]):
            return None
        count = values.size // 8
        try:
            stamp, pos = _header(data)
            pos = _align4(pos)
            if data[pos:pos + len(names)] != names:
                return None
            pos = _align4(pos + len(names))
            (n,) = _U32.unpack_from(data, pos)  # position: not used
            pos += 4
            prefix_end = pos
            if n:
                pos = _align8(pos) + 8 * n
            pos = _align4(pos)
            vel_count = pos
            (n,) = _U32.unpack_from(data, pos)
            if n != count:
                return None
            pos = _align8(pos + 4)
            vel = pos
            velocity = values.unpack_from(data, pos)
            pos = _align4(pos + 8 * n)
            eff_count = pos
            (n,) = _U32.unpack_from(data, pos)
            pos += 4
            effort = None
            if n:
                if n != count:
                    return None
                pos = _align8(pos)
                effort = values.unpack_from(data, pos)
                pos += 8 * n
        except _GARBAGE:
            return None
        if not _size_ok(data, pos) or not _within(velocity, MAX_WHEEL_SPEED_RADPS):
            return None
        torque = self._torque(effort)
        if torque is None:
            return None
        if effort is None or eff_count + 8 == pos - 8 * count:
            # the layout of this message, for the next ones (the effort after its count and
            # 4 bytes of padding, as _parse_known assumes)
            self._layout = (data[12:prefix_end], vel_count, vel, eff_count, struct.Struct(
                f"<iI{vel_count - 12}xI{vel - vel_count - 4}x{count}dI4x{count}d"))
        return stamp, np.array(self._pick(velocity)), torque


def _vector(a: float, b: float, c: float, bound: float) -> FloatArray | None:
    if abs(a) <= bound and abs(b) <= bound and abs(c) <= bound:
        return np.array([a, b, c])
    return None


def parse_imu(data: bytes) -> tuple[float | None, FloatArray | None, FloatArray | None] | None:
    """sensor_msgs/Imu → (stamp, accel or None, gyro or None) as
    ``msg_adapters.ros_inputs.imu_to_reading`` (None on a covariance[0] of −1)."""
    if not data.startswith(CDR_LE[:2]):
        return None
    try:
        stamp, pos = _header(data)
        pos = _align8(pos)
        v = _IMU.unpack_from(data, pos)
    except _GARBAGE:
        return None
    if not _size_ok(data, pos + _IMU.size):
        return None
    accel = gyro = None
    if v[28] != -1.0:
        accel = _vector(v[25], v[26], v[27], MAX_ACCEL_MPS2)
        if accel is None:
            return None
    if v[16] != -1.0:
        gyro = _vector(v[13], v[14], v[15], MAX_GYRO_RADPS)
        if gyro is None:
            return None
    if accel is None and gyro is None:
        return None
    return stamp, accel, gyro


def _odometry(data: bytes) -> tuple[tuple[float | None, float] | None, int]:
    """(:func:`parse_odometry_speed`'s result, the offset of the speed: 0 when rejected)."""
    if not data.startswith(CDR_LE[:2]):
        return None, 0
    try:
        stamp, pos = _header(data)
        pos = _align4(pos)
        (n,) = _U32.unpack_from(data, pos)  # child_frame_id
        end = pos + 4 + n
        if n == 0 or data[end - 1] != 0:
            return None, 0
        data[pos + 4:end - 1].decode()
        pos = _align8(end)
        at = pos + 8 * _LINEAR_X_IN_ODOM
        (v,) = _F64.unpack_from(data, at)
    except _GARBAGE:
        return None, 0
    if not _size_ok(data, pos + 8 * _ODOM_DOUBLES) or not abs(v) <= MAX_GROUND_SPEED_MPS:
        return None, 0
    return (stamp, v), at


def parse_odometry_speed(data: bytes) -> tuple[float | None, float] | None:
    """nav_msgs/Odometry → (stamp, twist.twist.linear.x) as
    ``msg_adapters.ros_inputs.odometry_ground_speed_mps``."""
    return _odometry(data)[0]


class OdometryParser:
    """:func:`parse_odometry_speed` with the layout of the last message it accepted: a
    message of the same length and the same bytes from the frame_id's length to the end of
    the child_frame_id (so the same frame ids, checks and offsets) only needs its stamp and
    speed read and checked."""

    def __init__(self) -> None:
        #: (the bytes from offset 12 to the end of the child_frame_id, message length,
        #: offset of the speed) of the last accepted message
        self._known: tuple[bytes, int, int] | None = None

    def parse(self, data: bytes) -> tuple[float | None, float] | None:
        known = self._known
        if (known is not None and len(data) == known[1] and data.startswith(known[0], 12)
                and data.startswith(CDR_LE[:2])):
            sec, nsec = _STAMP.unpack_from(data, 4)
            (v,) = _F64.unpack_from(data, known[2])
            # _header's stamp check and the speed's bound (a NaN fails it)
            if nsec >= 1_000_000_000 or not abs(v) <= MAX_GROUND_SPEED_MPS:
                return None
            return (None if sec == 0 and nsec == 0 else sec + nsec * 1e-9), v
        got, at = _odometry(data)
        if got is not None:
            # the head: the frame_id's length to the end of the child_frame_id
            (flen,) = _U32.unpack_from(data, 12)
            pos = _align4(16 + flen)
            (n,) = _U32.unpack_from(data, pos)
            self._known = (data[12:pos + 4 + n], len(data), at)
        return got


_ACCEL = struct.Struct("<6d")


def parse_accel_demand(data: bytes) -> tuple[float | None, float, float] | None:
    """geometry_msgs/AccelStamped → (stamp, linear.x, angular.z) as
    ``msg_adapters.ros_inputs.accel_to_demand`` reads them (None: a value it rejects)."""
    if not data.startswith(CDR_LE[:2]):
        return None
    try:
        stamp, pos = _header(data)
        pos = _align8(pos)
        ax, _, _, _, _, yaw = _ACCEL.unpack_from(data, pos)
    except _GARBAGE:
        return None
    # a NaN fails both comparisons, an infinity the bound
    if (not _size_ok(data, pos + _ACCEL.size) or not abs(ax) <= MAX_DEMAND_ACCEL_MPS2
            or not abs(yaw) <= MAX_DEMAND_YAW_ACCEL_RADPS2):
        return None
    return stamp, ax, yaw
