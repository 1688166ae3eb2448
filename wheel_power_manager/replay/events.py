"""The recorded inputs of a replay, as core-level samples.

The I/O layer turns bag messages (JointState, Imu, Odometry, AccelStamped/WrenchStamped,
CAN frames) into these; the replay engine only sees them, so it imports nothing from ROS.
``t_s`` is the receive time on the bag's clock (what a live node would see on its clock);
``stamp_s`` the sender's header stamp when it set one.
"""

from __future__ import annotations

from typing import NamedTuple

from ..core.types import Demand
from ..core.vehicle import FloatArray


class WheelSample(NamedTuple):
    """Wheel speeds (rad/s) and measured torques (N·m) in the vehicle's wheel order; NaN for
    a wheel this sample does not carry (a CAN frame may carry only some wheels)."""

    t_s: float
    speed_radps: FloatArray
    torque_nm: FloatArray
    stamp_s: float | None = None


class ImuSample(NamedTuple):
    """Body-frame (FLU) specific force, m/s², and angular rate, rad/s; None = not provided."""

    t_s: float
    accel_mps2: FloatArray | None
    gyro_radps: FloatArray | None
    stamp_s: float | None = None


class GroundSpeedSample(NamedTuple):
    """An independent forward ground speed (odometry, GNSS, the vehicle's speed signal), m/s."""

    t_s: float
    speed_mps: float
    stamp_s: float | None = None


class DemandSample(NamedTuple):
    """A recorded demand (acceleration or force), received at ``t_s``."""

    t_s: float
    demand: Demand
    stamp_s: float | None = None


InputEvent = WheelSample | ImuSample | GroundSpeedSample | DemandSample
