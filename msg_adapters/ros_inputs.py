"""ROS input messages → core records.

Every function reads its message by attribute only, so it accepts an rclpy message and a
message decoded by ``rosbags`` alike (same field names; sequences may be ``array.array``,
``numpy.ndarray`` or ``list``).  A malformed message raises :class:`InputError` with the
reason; nothing here returns a non-finite number to the caller.

Frames: IMU and odometry are taken as REP-103 body frame (FLU: x forward, y left, z up), the
frame ``base_link`` has in REP-105.  No transform is applied: a sensor mounted in another
orientation needs a driver that publishes in the body frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wheel_power_manager.core.types import Demand
from wheel_power_manager.core.vehicle import FloatArray
from wheel_power_manager.errors import InputError

IndexArray = NDArray[np.intp]

#: sanity bounds; beyond them a sample is a sensor fault, not a state
MAX_WHEEL_SPEED_RADPS = 1000.0
MAX_WHEEL_TORQUE_NM = 1.0e6
MAX_ACCEL_MPS2 = 200.0
MAX_GYRO_RADPS = 50.0
MAX_GROUND_SPEED_MPS = 150.0
MAX_DEMAND_ACCEL_MPS2 = 30.0
MAX_DEMAND_YAW_ACCEL_RADPS2 = 50.0


def stamp_to_s(stamp: Any) -> float:
    """builtin_interfaces/Time (``sec``, ``nanosec``) → seconds."""
    sec = int(stamp.sec)
    nsec = int(stamp.nanosec)
    if not 0 <= nsec < 1_000_000_000:
        raise InputError(f"header stamp nanosec {nsec} out of range")
    return sec + nsec * 1e-9


def header_time_s(msg: Any) -> float | None:
    """The message's ``header.stamp`` in seconds, or None when the stamp is zero (unset)."""
    stamp = msg.header.stamp
    if int(stamp.sec) == 0 and int(stamp.nanosec) == 0:
        return None
    return stamp_to_s(stamp)


def _finite_vector(values: Any, what: str, bound: float) -> FloatArray:
    """A float64 copy of ``values`` (never a view of the message's buffer)."""
    arr = np.array(values, dtype=np.float64).reshape(-1)
    # One check for both faults (a NaN fails the comparison too); the reason only when bad.
    if arr.size and not np.abs(arr).max() <= bound:
        bad = ~np.isfinite(arr)
        if np.any(bad):
            raise InputError(f"{what}: non-finite value at index "
                             f"{int(np.flatnonzero(bad)[0])}")
        i = int(np.flatnonzero(np.abs(arr) > bound)[0])
        raise InputError(f"{what}[{i}] = {arr[i]:g} beyond the sanity bound {bound:g}")
    return arr


def _finite_scalar(value: Any, what: str, bound: float) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{what} is not finite ({x})")
    if abs(x) > bound:
        raise InputError(f"{what} = {x:g} beyond the sanity bound {bound:g}")
    return x


def _xyz(v: Any) -> FloatArray:
    return np.array([float(v.x), float(v.y), float(v.z)])


# --------------------------------------------------------------------------- wheel states


@dataclass(frozen=True)
class WheelReading:
    """One JointState sample in the vehicle's wheel order."""

    #: header stamp, s (None when the publisher left it zero)
    stamp_s: float | None
    speed_radps: FloatArray
    #: measured torque, N·m; NaN where the message carried no effort
    torque_nm: FloatArray


class JointStateDecoder:
    """sensor_msgs/JointState → per-wheel arrays, by joint name.

    ``joint_names`` are the vehicle's wheel joints in wheel order.  A message is rejected
    (``InputError``) when a wheel joint is missing, a name repeats, the velocity or effort
    array length does not match ``name``, a value is non-finite or absurd, or — unless
    ``ignore_unknown_joints`` — it names a joint that is not a wheel (a typo in the config
    would otherwise silently drop a wheel).
    """

    def __init__(self, joint_names: Sequence[str], *, ignore_unknown_joints: bool = False,
                 max_speed_radps: float = MAX_WHEEL_SPEED_RADPS) -> None:
        if len(set(joint_names)) != len(joint_names) or not joint_names:
            raise InputError(f"wheel joint names must be unique and non-empty: {joint_names}")
        self.joint_names = tuple(joint_names)
        self.ignore_unknown_joints = ignore_unknown_joints
        self.max_speed_radps = max_speed_radps
        self._index = {name: i for i, name in enumerate(self.joint_names)}
        # Publishers send the same name list every time: cache the permutation for it
        # (None when it is the wheel order itself: no reindexing then).
        self._cached_names: tuple[str, ...] | None = None
        self._cached_sel: IndexArray | None = None

    @property
    def n_wheels(self) -> int:
        return len(self.joint_names)

    def _selection(self, names: tuple[str, ...]) -> IndexArray | None:
        """Index into the message arrays for each wheel, in wheel order (None: the message
        is in wheel order already)."""
        if names == self._cached_names:
            return self._cached_sel
        names = tuple(str(n) for n in names)
        if len(set(names)) != len(names):
            raise InputError(f"joint names repeat: {list(names)}")
        unknown = [n for n in names if n not in self._index]
        if unknown and not self.ignore_unknown_joints:
            raise InputError(f"unknown joint names {unknown}; wheel joints are "
                             f"{list(self.joint_names)} (set ignore_unknown_joints to accept "
                             "other joints in the same message)")
        missing = [n for n in self.joint_names if n not in names]
        if missing:
            raise InputError(f"wheel joints missing from the message: {missing}")
        pos = {n: i for i, n in enumerate(names)}
        sel: IndexArray | None = np.array([pos[n] for n in self.joint_names], dtype=np.intp)
        if names == self.joint_names:
            sel = None
        self._cached_names, self._cached_sel = names, sel
        return sel

    def decode(self, msg: Any) -> WheelReading:
        names = tuple(msg.name)
        sel = self._selection(names)
        velocity = msg.velocity
        if len(velocity) != len(names):
            raise InputError(f"velocity has {len(velocity)} values for {len(names)} names")
        speed = _finite_vector(velocity, "velocity", self.max_speed_radps)
        effort = msg.effort
        if len(effort) == 0:
            torque = np.full(self.n_wheels, np.nan)
        elif len(effort) != len(names):
            raise InputError(f"effort has {len(effort)} values for {len(names)} names "
                             "(leave it empty when torque is not measured)")
        else:
            torque = _finite_vector(effort, "effort", MAX_WHEEL_TORQUE_NM)
        if sel is not None:
            speed, torque = speed[sel], (torque[sel] if len(effort) else torque)
        return WheelReading(stamp_s=header_time_s(msg), speed_radps=speed, torque_nm=torque)


# --------------------------------------------------------------------------- IMU, odometry


@dataclass(frozen=True)
class ImuReading:
    """sensor_msgs/Imu in the body frame (FLU); a field is None when its covariance[0] is −1
    (the message convention for "not provided")."""

    stamp_s: float | None
    accel_mps2: FloatArray | None
    gyro_radps: FloatArray | None


def imu_to_reading(msg: Any) -> ImuReading:
    accel: FloatArray | None = None
    gyro: FloatArray | None = None
    if float(msg.linear_acceleration_covariance[0]) != -1.0:
        accel = _finite_vector(_xyz(msg.linear_acceleration), "imu linear_acceleration",
                               MAX_ACCEL_MPS2)
    if float(msg.angular_velocity_covariance[0]) != -1.0:
        gyro = _finite_vector(_xyz(msg.angular_velocity), "imu angular_velocity",
                              MAX_GYRO_RADPS)
    if accel is None and gyro is None:
        raise InputError("imu message provides neither acceleration nor angular velocity")
    return ImuReading(stamp_s=header_time_s(msg), accel_mps2=accel, gyro_radps=gyro)


def odometry_ground_speed_mps(msg: Any) -> tuple[float | None, float]:
    """nav_msgs/Odometry → (stamp s or None, forward ground speed m/s).

    ``twist`` is in ``child_frame_id`` (the body frame), so ``linear.x`` is the speed along
    the vehicle's x axis.
    """
    v = _finite_scalar(msg.twist.twist.linear.x, "odom twist.linear.x", MAX_GROUND_SPEED_MPS)
    return header_time_s(msg), v


# --------------------------------------------------------------------------- demand


def accel_to_demand(msg: Any, t_s: float | None = None) -> Demand:
    """geometry_msgs/AccelStamped → Demand: ``linear.x`` longitudinal acceleration m/s²,
    ``angular.z`` yaw acceleration rad/s².  ``t_s`` overrides the header stamp (nodes pass
    their own clock so demand staleness is judged on one clock)."""
    ax = _finite_scalar(msg.accel.linear.x, "accel demand linear.x", MAX_DEMAND_ACCEL_MPS2)
    yaw = _finite_scalar(msg.accel.angular.z, "accel demand angular.z",
                         MAX_DEMAND_YAW_ACCEL_RADPS2)
    return Demand(t_s=_demand_time(msg, t_s), accel_x_mps2=ax, yaw_accel_radps2=yaw)


def wrench_to_demand(msg: Any, t_s: float | None = None, *,
                     max_force_n: float = 1.0e7, max_moment_nm: float = 1.0e7) -> Demand:
    """geometry_msgs/WrenchStamped → Demand: ``force.x`` total traction force N,
    ``torque.z`` yaw moment N·m."""
    fx = _finite_scalar(msg.wrench.force.x, "wrench demand force.x", max_force_n)
    mz = _finite_scalar(msg.wrench.torque.z, "wrench demand torque.z", max_moment_nm)
    return Demand(t_s=_demand_time(msg, t_s), force_n=fx, yaw_moment_nm=mz)


def _demand_time(msg: Any, t_s: float | None) -> float:
    if t_s is not None:
        return float(t_s)
    stamp = header_time_s(msg)
    if stamp is None:
        raise InputError("demand has no header stamp and no receive time was given")
    return stamp


# --------------------------------------------------------------------------- ordering


class MonotonicStamps:
    """Rejects samples whose header stamp goes backwards (or repeats) per source; zero
    stamps (unset) are not checked.  A jump back larger than ``reset_after_s`` (a bag loop,
    a restarted simulator) is accepted once and restarts the sequence, so a node does not
    stay deaf forever."""

    def __init__(self, reset_after_s: float = 10.0) -> None:
        self.reset_after_s = reset_after_s
        self._last: dict[str, float] = {}

    def check(self, source: str, stamp_s: float | None) -> bool:
        """True when ``stamp_s`` restarted the sequence; raises InputError when it is not
        newer than the previous one from ``source``."""
        if stamp_s is None:
            return False
        last = self._last.get(source)
        if last is not None and stamp_s <= last:
            if last - stamp_s > self.reset_after_s:
                self._last[source] = stamp_s
                return True
            raise InputError(f"{source}: header stamp {stamp_s:.6f} s is not after the "
                             f"previous {last:.6f} s (time going backwards)")
        self._last[source] = stamp_s
        return False

    def reset(self) -> None:
        self._last.clear()
