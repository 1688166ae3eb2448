"""The suite's input side: subscriptions to wheel states, IMU, odometry and the demand,
decoded by msg_adapters, checked for ordering, merged into SensorFrames.

A rejected message never reaches the pipeline; it is counted and its reason kept for
/diagnostics.  Times are the node clock at arrival (one clock for staleness and for the
estimator's dt); header stamps only guard the ordering per source.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import AccelStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from msg_adapters.ros_inputs import (
    JointStateDecoder,
    MonotonicStamps,
    WheelReading,
    accel_to_demand,
    header_time_s,
    imu_to_reading,
    odometry_ground_speed_mps,
    wrench_to_demand,
)

from ..core.types import Demand, SensorFrame
from ..core.vehicle import FloatArray, VehicleParams
from ..diagnostics import OK, WARN, Diagnostic
from ..errors import InputError
from . import topics
from .qos import demand_qos, sensor_qos, subscription_events

#: distinct rejection reasons kept per source between two diagnostics reports
_MAX_REASONS = 8


@dataclass
class _SourceStats:
    accepted: int = 0
    rejected: int = 0
    last_reason: str = ""
    #: rejections since the last diagnostics report, by reason (a few distinct ones kept)
    recent: dict[str, int] = field(default_factory=dict)

    @property
    def recent_rejected(self) -> int:
        return sum(self.recent.values())


@dataclass
class InputState:
    """The newest accepted auxiliary samples, with their arrival times (s, node clock)."""

    accel_mps2: FloatArray | None = None
    gyro_radps: FloatArray | None = None
    imu_rx_t_s: float = -np.inf
    ground_speed_mps: float | None = None
    odom_rx_t_s: float = -np.inf
    demand: Demand | None = None
    stats: dict[str, _SourceStats] = field(default_factory=dict)


class SensorInputs:
    """Owns the input subscriptions of one node.

    ``on_wheels(t_s, reading)`` runs for every accepted wheel-state sample (from the topic,
    or from CAN through :meth:`accept_wheels`).  ``aux_max_age_s`` bounds how old an IMU or
    odometry sample may be to join a frame; ``max_lag_s`` how far a frame's (stamp-spaced)
    time may trail its arrival.
    """

    def __init__(self, node: Node, vehicle: VehicleParams, *,
                 on_wheels: Callable[[float, WheelReading], None] | None,
                 now_s: Callable[[], float], ignore_unknown_joints: bool = False,
                 aux_max_age_s: float = 0.1, max_lag_s: float = 0.025,
                 wheel_topic: bool = True, imu: bool = True, odom: bool = True,
                 demand: bool = True) -> None:
        self._node = node
        self._now_s = now_s
        self._on_wheels = on_wheels
        self.vehicle = vehicle
        self.aux_max_age_s = aux_max_age_s
        self.max_lag_s = max_lag_s
        self._frame_t_s: float | None = None
        self._frame_stamp_s: float | None = None
        self.decoder = JointStateDecoder(vehicle.joint_names,
                                         ignore_unknown_joints=ignore_unknown_joints)
        self.order = MonotonicStamps()
        self.state = InputState()
        self._recent_rejections = 0
        self.enabled = True
        self._subs = []
        wanted = ((wheel_topic, JointState, topics.WHEEL_STATES, self._wheel_cb, sensor_qos()),
                  (imu, Imu, topics.IMU, self._imu_cb, sensor_qos()),
                  (odom, Odometry, topics.ODOM, self._odom_cb, sensor_qos()),
                  (demand, AccelStamped, topics.ACCEL_DEMAND, self._accel_cb, demand_qos()),
                  (demand, WrenchStamped, topics.WRENCH_DEMAND, self._wrench_cb,
                   demand_qos()))
        for on, msg_type, topic, cb, qos in wanted:
            if on:
                self._subs.append(node.create_subscription(
                    msg_type, topic, cb, qos, event_callbacks=subscription_events()))

    def destroy(self) -> None:
        for sub in self._subs:
            self._node.destroy_subscription(sub)
        self._subs = []

    def reset(self) -> None:
        self.order.reset()
        self._frame_t_s = self._frame_stamp_s = None
        self.state = InputState(stats=self.state.stats)

    # -- bookkeeping -------------------------------------------------------------------------
    def _stats(self, source: str) -> _SourceStats:
        return self.state.stats.setdefault(source, _SourceStats())

    def _reject(self, source: str, exc: Exception) -> None:
        self._recent_rejections += 1
        st = self._stats(source)
        st.rejected += 1
        st.last_reason = str(exc)
        if st.last_reason in st.recent or len(st.recent) < _MAX_REASONS:
            st.recent[st.last_reason] = st.recent.get(st.last_reason, 0) + 1
        else:
            st.recent["(other reasons)"] = st.recent.get("(other reasons)", 0) + 1

    def diagnostics(self) -> list[Diagnostic]:
        """One entry per input source; WARN when messages were rejected since last time."""
        out = []
        for source, st in sorted(self.state.stats.items()):
            n = st.recent_rejected
            level = WARN if n else OK
            msg = (f"{n} rejected: " + " | ".join(
                f"{reason} (x{count})" if count > 1 else reason
                for reason, count in st.recent.items())) if n else "ok"
            out.append(Diagnostic(f"input {source}", level, msg, (
                ("accepted", str(st.accepted)), ("rejected", str(st.rejected)),
                ("last_rejection", st.last_reason))))
            st.recent = {}
        self._recent_rejections = 0
        return out

    def has_recent_rejections(self) -> bool:
        """Rejections since the last :meth:`diagnostics` (checked every cycle)."""
        return self._recent_rejections > 0

    # -- wheels ------------------------------------------------------------------------------
    def _wheel_cb(self, msg: JointState) -> None:
        if not self.enabled:
            return
        t_s = self._now_s()
        try:
            reading = self.decoder.decode(msg)
            self.order.check(topics.WHEEL_STATES, reading.stamp_s)
        except InputError as exc:
            self._reject(topics.WHEEL_STATES, exc)
            return
        self.accept_wheels(t_s, reading)

    def accept_wheels(self, t_s: float, reading: WheelReading) -> None:
        """A decoded wheel sample (topic or CAN) → ``on_wheels``."""
        self._stats(topics.WHEEL_STATES).accepted += 1
        if self._on_wheels is not None:
            self._on_wheels(t_s, reading)

    def frame_time_s(self, t_s: float, stamp_s: float | None) -> float:
        """The sample's time on the node clock.

        Arrival times jitter with the executor's load (two samples handled 0.1 ms apart
        would look like an absurd wheel acceleration to the estimator), so when the sender
        stamps its samples the spacing of the stamps is kept — but never later than the
        arrival — and the result is re-anchored on the arrival time when it falls more than
        ``max_lag_s`` behind it (a clock mismatch, a dropout, a restarted sender).
        """
        last_t, last_stamp = self._frame_t_s, self._frame_stamp_s
        t = t_s
        if stamp_s is not None and last_stamp is not None and last_t is not None:
            mapped = last_t + (stamp_s - last_stamp)
            if mapped >= t_s - self.max_lag_s:
                # never in the future: the mapping follows the least-delayed samples
                t = min(mapped, t_s)
        if last_t is not None and t <= last_t:
            t = t_s if t_s > last_t else last_t + 1e-6
        self._frame_t_s, self._frame_stamp_s = t, stamp_s
        return t

    def frame(self, t_s: float, reading: WheelReading) -> SensorFrame:
        """The SensorFrame for a wheel sample that arrived at ``t_s``, timed by
        :meth:`frame_time_s`, with IMU/odometry not older than ``aux_max_age_s``."""
        st = self.state
        imu_ok = t_s - st.imu_rx_t_s <= self.aux_max_age_s
        odom_ok = t_s - st.odom_rx_t_s <= self.aux_max_age_s
        t_frame = self.frame_time_s(t_s, reading.stamp_s)
        return SensorFrame(t_s=t_frame, wheel_speed_radps=reading.speed_radps,
                           wheel_torque_nm=reading.torque_nm,
                           accel_mps2=st.accel_mps2 if imu_ok else None,
                           gyro_radps=st.gyro_radps if imu_ok else None,
                           ground_speed_mps=st.ground_speed_mps if odom_ok else None)

    # -- auxiliaries -------------------------------------------------------------------------
    def _imu_cb(self, msg: Imu) -> None:
        if not self.enabled:
            return
        try:
            r = imu_to_reading(msg)
            self.order.check(topics.IMU, r.stamp_s)
        except InputError as exc:
            self._reject(topics.IMU, exc)
            return
        self._stats(topics.IMU).accepted += 1
        self.state.accel_mps2 = r.accel_mps2
        self.state.gyro_radps = r.gyro_radps
        self.state.imu_rx_t_s = self._now_s()

    def _odom_cb(self, msg: Odometry) -> None:
        if not self.enabled:
            return
        try:
            stamp, speed = odometry_ground_speed_mps(msg)
            self.order.check(topics.ODOM, stamp)
        except InputError as exc:
            self._reject(topics.ODOM, exc)
            return
        self._stats(topics.ODOM).accepted += 1
        self.state.ground_speed_mps = speed
        self.state.odom_rx_t_s = self._now_s()

    def _accel_cb(self, msg: AccelStamped) -> None:
        self._take_demand(topics.ACCEL_DEMAND, msg, accel_to_demand)

    def _wrench_cb(self, msg: WrenchStamped) -> None:
        self._take_demand(topics.WRENCH_DEMAND, msg, wrench_to_demand)

    def _take_demand(self, source: str, msg: AccelStamped | WrenchStamped,
                     convert: Callable[..., Demand]) -> None:
        if not self.enabled:
            return
        try:
            self.order.check(source, header_time_s(msg))
            demand = convert(msg, self._now_s())
        except InputError as exc:
            self._reject(source, exc)
            return
        self._stats(source).accepted += 1
        self.state.demand = demand

    def take_demand(self) -> Demand | None:
        """The demand received since the last call (None if none)."""
        d, self.state.demand = self.state.demand, None
        return d

