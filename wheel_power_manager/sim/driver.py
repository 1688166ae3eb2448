"""Driver model: demands a longitudinal acceleration (up to a limit, jerk-limited, then a
speed hold), a steering angle, and — when the scenario asks to hold the heading — a yaw
demand that cancels the yaw rate."""

from __future__ import annotations

import math

import numpy as np

from ..core.types import Demand
from .scenario import DriverProfile

#: yaw-rate feedback of the heading hold: demanded yaw acceleration −k r, 1/s
YAW_HOLD_GAIN_PER_S = 4.0
#: steering correction of the heading hold, rad of axle-1 angle per rad/s of yaw rate
STEER_HOLD_GAIN_S = 0.5
_MAX_STEER_RAD = math.radians(35.0)


def _interp(profile: tuple[tuple[float, float], ...], t_s: float) -> float:
    xs = [p[0] for p in profile]
    ys = [p[1] for p in profile]
    return float(np.interp(t_s, xs, ys))


class Driver:
    """Call :meth:`step` once per control period with the (measured) speed and yaw rate."""

    def __init__(self, profile: DriverProfile) -> None:
        self.profile = profile
        self.accel_mps2 = 0.0
        self._last_t_s: float | None = None

    def target_speed_mps(self, t_s: float) -> float:
        p = self.profile
        return _interp(p.speed_profile, t_s) if p.speed_profile else p.target_speed_mps

    def step(self, t_s: float, speed_mps: float, yaw_rate_radps: float) -> tuple[Demand, float]:
        """The demand and the axle-1 steering angle (rad) at ``t_s``."""
        p = self.profile
        dt = 0.0 if self._last_t_s is None else max(t_s - self._last_t_s, 0.0)
        self._last_t_s = t_s
        want = p.speed_gain_per_s * (self.target_speed_mps(t_s) - speed_mps)
        want = min(max(want, -p.decel_limit_mps2), p.accel_limit_mps2)
        step = p.jerk_mps3 * dt
        self.accel_mps2 += min(max(want - self.accel_mps2, -step), step)
        steer = _interp(p.steer_profile, t_s) if p.steer_profile else 0.0
        yaw_acc = 0.0
        if p.hold_heading:
            yaw_acc = -YAW_HOLD_GAIN_PER_S * yaw_rate_radps
            steer -= STEER_HOLD_GAIN_S * yaw_rate_radps
        steer = min(max(steer, -_MAX_STEER_RAD), _MAX_STEER_RAD)
        return Demand(t_s=t_s, accel_x_mps2=self.accel_mps2, yaw_accel_radps2=yaw_acc), steer
