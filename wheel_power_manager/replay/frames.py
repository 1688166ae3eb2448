"""Collect the samples that arrive between two control cycles into one SensorFrame, as the
live node does between two timer ticks."""

from __future__ import annotations

import numpy as np

from ..core.types import SensorFrame, new_record
from ..core.vehicle import FloatArray
from .events import GroundSpeedSample, ImuSample, WheelSample
from .kernels import merge_wheels


class FrameAssembler:
    """The newest value of every channel since the last :meth:`take`.

    A wheel that got no sample since the last cycle is NaN in the frame (no fresh sample);
    the measured torque is also kept, with its time, for judging the recorded behaviour.
    """

    def __init__(self, n_wheels: int, held_torque_nm: FloatArray | None = None) -> None:
        self.n = n_wheels
        self._nan = np.full(n_wheels, np.nan)  # copied: cheaper than np.full every cycle
        self._speed = np.full(n_wheels, np.nan)
        self._torque = np.full(n_wheels, np.nan)
        self._accel: FloatArray | None = None
        self._gyro: FloatArray | None = None
        self._ground: float | None = None
        self._t_s: float | None = None
        self._fresh = False
        #: last measured torque per wheel (held between samples) and when it came (in
        #: ``held_torque_nm`` when given: the engine's workspace row)
        self.held_torque_nm = (np.empty(n_wheels) if held_torque_nm is None
                               else held_torque_nm)
        self.held_torque_nm[:] = np.nan
        self.held_torque_t_s = -np.inf

    # _touch inlined in the add_* methods (one sample per call, thousands per second):
    # ``t > newest`` is max(newest, t) without the call
    def add_wheels(self, s: WheelSample) -> None:
        t = s.t_s
        if merge_wheels(s.speed_radps, s.torque_nm, self._speed, self._torque,
                        self.held_torque_nm):
            self.held_torque_t_s = t
        newest = self._t_s
        if newest is None or t > newest:
            self._t_s = t
        self._fresh = True

    def add_imu(self, s: ImuSample) -> None:
        if s.accel_mps2 is not None:
            self._accel = s.accel_mps2
        if s.gyro_radps is not None:
            self._gyro = s.gyro_radps
        t = s.t_s
        newest = self._t_s
        if newest is None or t > newest:
            self._t_s = t
        self._fresh = True

    def add_ground_speed(self, s: GroundSpeedSample) -> None:
        self._ground = s.speed_mps
        self._touch(s.t_s)

    def _touch(self, t_s: float) -> None:
        self._t_s = t_s if self._t_s is None else max(self._t_s, t_s)
        self._fresh = True

    def take(self) -> SensorFrame | None:
        """The frame of everything received since the last call, or None if nothing came."""
        if not self._fresh or self._t_s is None:
            return None
        # SensorFrame(...) without its generated __init__ (the same record:
        # test_replay_records)
        frame = new_record(SensorFrame, {
            "t_s": self._t_s, "wheel_speed_radps": self._speed,
            "wheel_torque_nm": self._torque, "accel_mps2": self._accel,
            "gyro_radps": self._gyro, "ground_speed_mps": self._ground,
            "suspension_deflection_m": None})
        self._speed = self._nan.copy()
        self._torque = self._nan.copy()
        self._accel = self._gyro = None
        self._ground = None
        self._fresh = False
        return frame
