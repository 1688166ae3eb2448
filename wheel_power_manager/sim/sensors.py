"""Sensor models: what the product sees of the plant (→ ``core.types.SensorFrame``).

Each channel has its own sample rate, white noise (std), constant bias and a common
latency.  A channel that has no new sample in a cycle reports NaN (arrays) or ``None``
(scalars), as SensorFrame documents.  All noise comes from one seeded generator, drawn in a
fixed order every call, so a run is reproducible bit for bit.  The arithmetic of a frame is
one compiled call (:func:`_readings`): on 8-element arrays the dozen numpy operations it
replaces cost ~30 µs.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from ..core.jit import kernel
from ..core.types import SensorFrame
from ..core.vehicle import GRAVITY_MPS2, FloatArray
from ..errors import InputError

# gains of _readings: wheel speed bias, noise; torque noise; deflection noise; accel bias,
# noise; gyro bias, noise; gravity
_N_GAINS = 9


_RO = 'Array(float64, 1, "A", readonly=True)'  # a TruthState's arrays may be read-only


@kernel(f"void({_RO}, {_RO}, {_RO}, float64[:], float64[:], float64[:], float64[:, :])")
def _readings(w: FloatArray, torque: FloatArray, defl: FloatArray, imu: FloatArray,
              z: FloatArray, gains: FloatArray, out: FloatArray) -> None:
    """Noisy readings of every channel into ``out``: rows 0–2 wheel speed, torque and
    suspension deflection per wheel, rows 3–4 (first 3 columns) specific force and rate of
    the IMU.  ``imu`` = [a_x, a_y, nose-up tilt, roll, roll rate, pitch rate, yaw rate];
    ``z`` the frame's normals (wheel speeds, torques, accel, gyro, ground speed,
    deflections)."""
    n = w.shape[0]
    for i in range(n):
        out[0, i] = w[i] + gains[0] + gains[1] * z[i]
        out[1, i] = torque[i] + gains[2] * z[n + i]
        out[2, i] = defl[i] + gains[3] * z[2 * n + 7 + i]
    # specific force: kinematic acceleration minus gravity, in the pitched body frame
    g = gains[8]
    f = (imu[0] + g * math.sin(imu[2]), imu[1] + g * math.sin(imu[3]), g * math.cos(imu[2]))
    for j in range(3):
        out[3, j] = f[j] + gains[4] + gains[5] * z[2 * n + j]
        out[4, j] = imu[4 + j] + gains[6] + gains[7] * z[2 * n + 3 + j]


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
        self.settings = st = settings or SensorSettings()
        self.n = n_wheels
        self._rng = np.random.default_rng(seed)
        self._history: collections.deque[TruthState] = collections.deque()
        # per channel (wheel, imu, ground): the rate and the time of the next sample
        self._rates = (st.wheel_speed_rate_hz, st.imu_rate_hz, st.ground_speed_rate_hz)
        self._next = [-math.inf, -math.inf, -math.inf]
        self._gains = np.array([st.wheel_speed_bias_radps, st.wheel_speed_noise_radps,
                                st.wheel_torque_noise_nm, st.suspension_noise_m,
                                st.accel_bias_mps2, st.accel_noise_mps2, st.gyro_bias_radps,
                                st.gyro_noise_radps, GRAVITY_MPS2])
        self._width = max(n_wheels, 3)

    def _due(self, channel: int, t_s: float) -> bool:
        rate_hz = self._rates[channel]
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
        hist = self._history
        hist.append(truth)
        while len(hist) > 1 and hist[1].t_s <= truth.t_s - st.latency_s + 1e-9:
            hist.popleft()
        seen = hist[0]
        t = truth.t_s
        n = self.n
        # Draw every channel every call so the random stream does not depend on the rates.
        z = self._rng.standard_normal(3 * n + 7)
        out = np.empty((5, self._width))
        imu = np.array([seen.accel_x_mps2, seen.accel_y_mps2,
                        seen.grade_rad - seen.pitch_rad,  # nose-up (pitch_rad is REP-103)
                        seen.roll_rad, seen.roll_rate_radps, seen.pitch_rate_radps,
                        seen.yaw_rate_radps])
        _readings(seen.wheel_speed_radps, seen.wheel_torque_nm, seen.suspension_deflection_m,
                  imu, z, self._gains, out)
        if self._due(0, t):
            ws, wt, defl = out[0, :n], out[1, :n], out[2, :n]
        else:
            ws = np.full(n, np.nan)
            wt, defl = ws.copy(), ws.copy()
        imu_due = self._due(1, t)
        ground: float | None = None
        if self._due(2, t):
            ground = seen.speed_mps + st.ground_speed_noise_mps * float(z[2 * n + 6])
        return SensorFrame(t_s=t, wheel_speed_radps=ws, wheel_torque_nm=wt,
                           accel_mps2=out[3, :3] if imu_due else None,
                           gyro_radps=out[4, :3] if imu_due else None,
                           ground_speed_mps=ground, suspension_deflection_m=defl)
