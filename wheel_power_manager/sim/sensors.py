"""Sensor models: what the product sees of the plant (→ ``core.types.SensorFrame``).

Each channel has its own sample rate, white noise (std), constant bias and a common
latency.  A channel that has no new sample in a cycle reports NaN (arrays) or ``None``
(scalars), as SensorFrame documents.  All noise comes from one seeded generator, drawn in a
fixed order every call, so a run is reproducible bit for bit.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from ..core.types import SensorFrame
from ..core.vehicle import GRAVITY_MPS2, FloatArray
from ..errors import InputError


@dataclass(frozen=True)
class SensorSettings:
    """Noise std / bias / rate per channel; latency applies to every channel."""

    wheel_speed_noise_radps: float = 0.02
    wheel_speed_bias_radps: float = 0.0
    wheel_speed_rate_hz: float = 100.0
    wheel_torque_noise_nm: float = 10.0
    accel_noise_mps2: float = 0.05
    accel_bias_mps2: float = 0.0
    gyro_noise_radps: float = 0.002
    gyro_bias_radps: float = 0.0
    imu_rate_hz: float = 100.0
    ground_speed_noise_mps: float = 0.05
    ground_speed_rate_hz: float = 10.0
    suspension_noise_m: float = 0.0005
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        for name, val in self.__dict__.items():
            if not np.isfinite(val):
                raise InputError(f"SensorSettings.{name} must be finite, got {val}")
            if name.endswith("_hz") and val < 0.0:
                raise InputError(f"SensorSettings.{name} must be >= 0, got {val}")
            if (name.endswith("noise_radps") or name.endswith("noise_nm")
                    or name.endswith("noise_mps2") or name.endswith("noise_mps")
                    or name.endswith("noise_m") or name == "latency_s") and val < 0.0:
                raise InputError(f"SensorSettings.{name} must be >= 0, got {val}")


@dataclass(frozen=True)
class TruthState:
    """The plant's true state at ``t_s`` (what a perfect sensor would read), SI units,
    per-wheel arrays in the vehicle's wheel order."""

    t_s: float
    speed_mps: float
    lateral_speed_mps: float
    yaw_rate_radps: float
    accel_x_mps2: float
    accel_y_mps2: float
    #: REP-103 body angles: pitch about y (nose down +), roll about x (left side up +)
    pitch_rad: float
    roll_rad: float
    pitch_rate_radps: float
    roll_rate_radps: float
    grade_rad: float
    distance_m: float
    wheel_speed_radps: FloatArray
    wheel_torque_nm: FloatArray
    slip: FloatArray
    force_long_n: FloatArray
    normal_load_n: FloatArray
    friction: FloatArray
    rolling_radius_m: FloatArray
    suspension_deflection_m: FloatArray


class SensorModel:
    """Turns successive :class:`TruthState` into :class:`SensorFrame` (one per call)."""

    def __init__(self, n_wheels: int, settings: SensorSettings | None = None,
                 seed: int = 0) -> None:
        self.settings = settings or SensorSettings()
        self.n = n_wheels
        self._rng = np.random.default_rng(seed)
        self._history: collections.deque[TruthState] = collections.deque()
        self._next = {"wheel": -np.inf, "imu": -np.inf, "ground": -np.inf}

    def _due(self, channel: str, rate_hz: float, t_s: float) -> bool:
        if rate_hz <= 0.0:
            return False
        if t_s + 1e-9 >= self._next[channel]:
            period = 1.0 / rate_hz
            nxt = self._next[channel] + period
            self._next[channel] = nxt if nxt > t_s else t_s + period
            return True
        return False

    def measure(self, truth: TruthState) -> SensorFrame:
        """The frame the sensors deliver at ``truth.t_s`` (showing the state ``latency_s``
        earlier)."""
        st = self.settings
        self._history.append(truth)
        while len(self._history) > 1 and self._history[1].t_s <= truth.t_s - st.latency_s + 1e-9:
            self._history.popleft()
        seen = self._history[0]
        t = truth.t_s
        n = self.n
        # Draw every channel every call so the random stream does not depend on the rates.
        # One draw of 3n + 7 normals is the same stream as the six draws it replaces
        # (w, T, accel, gyro, ground speed, suspension, in this order).
        z = self._rng.standard_normal(3 * n + 7)
        z_w, z_t = z[:n], z[n:2 * n]
        z_a, z_g = z[2 * n:2 * n + 3], z[2 * n + 3:2 * n + 6]
        z_v = float(z[2 * n + 6])
        z_s = z[2 * n + 7:]
        nan = np.full(n, np.nan)
        if self._due("wheel", st.wheel_speed_rate_hz, t):
            ws = (seen.wheel_speed_radps + st.wheel_speed_bias_radps
                  + st.wheel_speed_noise_radps * z_w)
            wt = seen.wheel_torque_nm + st.wheel_torque_noise_nm * z_t
            defl = seen.suspension_deflection_m + st.suspension_noise_m * z_s
        else:
            ws, wt, defl = nan, nan.copy(), nan.copy()
        accel: FloatArray | None = None
        gyro: FloatArray | None = None
        if self._due("imu", st.imu_rate_hz, t):
            # specific force: kinematic acceleration minus gravity, in the pitched body frame
            tilt = seen.grade_rad - seen.pitch_rad  # nose-up angle (pitch_rad is REP-103)
            f = np.array([seen.accel_x_mps2 + GRAVITY_MPS2 * math.sin(tilt),
                          seen.accel_y_mps2 + GRAVITY_MPS2 * math.sin(seen.roll_rad),
                          GRAVITY_MPS2 * math.cos(tilt)])
            accel = f + st.accel_bias_mps2 + st.accel_noise_mps2 * z_a
            gyro = (np.array([seen.roll_rate_radps, seen.pitch_rate_radps, seen.yaw_rate_radps])
                    + st.gyro_bias_radps + st.gyro_noise_radps * z_g)
        ground: float | None = None
        if self._due("ground", st.ground_speed_rate_hz, t):
            ground = seen.speed_mps + st.ground_speed_noise_mps * z_v
        return SensorFrame(t_s=t, wheel_speed_radps=ws, wheel_torque_nm=wt, accel_mps2=accel,
                           gyro_radps=gyro, ground_speed_mps=ground,
                           suspension_deflection_m=defl)
