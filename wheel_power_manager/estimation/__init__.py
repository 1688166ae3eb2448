"""State estimation (filterpy): vehicle speed and acceleration, grade, per-wheel slip,
normal load, rolling radius and friction, from wheel speeds, IMU, ground speed and torques."""

from .estimator import WheelStateEstimator
from .settings import EstimatorSettings

__all__ = ["EstimatorSettings", "WheelStateEstimator"]
