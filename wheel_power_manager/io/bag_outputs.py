"""Record a replay's outputs into a rosbag2, on the topics and in the message layouts the
live suite publishes (``msg_adapters.ros_outputs`` builds the messages; doc/ros.md documents
them), at the live rates: commands every cycle, status topics at ``status_rate_hz``,
/diagnostics at ``diagnostics_rate_hz`` and at once when a level changes.

No rclpy here: the rclpy messages the encoders build are converted to rosbags messages
(:mod:`.msg_convert`) and serialized with the typestore.
"""

from __future__ import annotations

import math
from typing import Any

from msg_adapters.ros_outputs import (
    AllocationEncoder,
    EstimateCodec,
    TorqueCommandEncoder,
    diagnostic_array,
    efficiency_msg,
    labelled_vector_msg,
    mobility_msg,
    velocity_msg,
)

from ..core.vehicle import VehicleParams
from ..pipeline import CycleOutput
from ..replay.engine import CycleRecord
from ..ros import topics
from ..ros.trip import TRIP_FIELDS, PowerSample, TripMonitor
from .bag_writer import BagWriter
from .msg_convert import RosToRosbags


def absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


#: every output topic a replay records, with its type
OUTPUT_TOPICS: tuple[tuple[str, str], ...] = tuple((absolute(t), m) for t, m in (
    (topics.TORQUE_COMMANDS, "std_msgs/msg/Float64MultiArray"),
    (topics.WHEEL_COMMANDS, "sensor_msgs/msg/JointState"),
    (topics.ESTIMATE, "std_msgs/msg/Float64MultiArray"),
    (topics.VELOCITY, "geometry_msgs/msg/TwistWithCovarianceStamped"),
    (topics.ALLOCATION_STATUS, "diagnostic_msgs/msg/DiagnosticStatus"),
    (topics.ALLOCATION_WHEELS, "std_msgs/msg/Float64MultiArray"),
    (topics.EFFICIENCY, "std_msgs/msg/Float64MultiArray"),
    (topics.MOBILITY, "std_msgs/msg/Float64MultiArray"),
    (topics.TRIP, "std_msgs/msg/Float64MultiArray"),
    (topics.DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray"),
))


class _Every:
    """True at most ``rate_hz`` times per second of bag time (0 = every call)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz if rate_hz > 0.0 else 0.0
        self._next_s = -math.inf

    def due(self, t_s: float) -> bool:
        if t_s < self._next_s:
            return False
        self._next_s = max(self._next_s + self.period_s, t_s)
        return True


def _zero_solve_times(values: Any) -> None:
    """Zero the one wall-clock measurement (the QP solve time) in a message's key/values,
    so a ``--fast`` replay gives the same bytes every run; the benchmark measures it."""
    for kv in values:
        if kv.key == "solve_time_us":
            kv.value = "0.0"


class OutputRecorder:
    """Writes the primary strategy's cycle outputs to ``writer``."""

    def __init__(self, writer: BagWriter, vehicle: VehicleParams, strategy: str, *,
                 status_rate_hz: float = 50.0, diagnostics_rate_hz: float = 2.0,
                 frame_id: str = "base_link", node_name: str = "wheel_power_manager",
                 deterministic: bool = True) -> None:
        self.writer = writer
        self.vehicle = vehicle
        self.strategy = strategy
        self.frame_id = frame_id
        self.node_name = node_name
        self.deterministic = deterministic
        self.commands = TorqueCommandEncoder(vehicle.wheel_names, vehicle.joint_names)
        self.estimates = EstimateCodec(vehicle.wheel_names)
        self.allocation = AllocationEncoder(vehicle.wheel_names)
        self.trip = TripMonitor(vehicle.energy)
        self._status = _Every(status_rate_hz)
        self._diag = _Every(diagnostics_rate_hz)
        self._levels: dict[str, int] = {}
        self._convert = RosToRosbags(writer.typestore)
        for topic, msgtype in OUTPUT_TOPICS:
            writer.add_topic(topic, msgtype)

    def _put(self, topic: str, t_ns: int, msg: Any) -> None:
        self.writer.write(absolute(topic), t_ns, self._convert.convert(msg))

    def record(self, rec: CycleRecord) -> None:
        out = rec.primary
        # Bag clocks are epoch times: a float second has ~0.2 µs resolution there, so the
        # stamp is rounded to the microsecond (exact) rather than carrying float noise.
        t_ns = round(out.t_s * 1e6) * 1000
        torque = out.command.torque_nm
        self._put(topics.TORQUE_COMMANDS, t_ns, self.commands.array_msg(torque))
        self._put(topics.WHEEL_COMMANDS, t_ns, self.commands.joint_state_msg(torque, out.t_s))
        self._trip(out)
        if self._status.due(out.t_s):
            self._put(topics.ESTIMATE, t_ns, self.estimates.encode(out.estimate))
            self._put(topics.VELOCITY, t_ns, velocity_msg(out.estimate, self.frame_id))
            status = self.allocation.status_msg(out.allocation, self.strategy)
            if self.deterministic:
                _zero_solve_times(status.values)
            self._put(topics.ALLOCATION_STATUS, t_ns, status)
            self._put(topics.ALLOCATION_WHEELS, t_ns, self.allocation.wheels_msg(out.allocation))
            self._put(topics.EFFICIENCY, t_ns, efficiency_msg(out.balance,
                                                              out.consumption_per_km))
            self._put(topics.MOBILITY, t_ns, mobility_msg(out.mobility))
            self._put(topics.TRIP, t_ns, labelled_vector_msg(TRIP_FIELDS, self.trip.values()))
        self._diagnostics(out, t_ns)

    def _trip(self, out: CycleOutput) -> None:
        b = out.balance
        self.trip.update(PowerSample(out.t_s, out.estimate.speed_mps, b.engine_w,
                                     b.wheel_input_w, b.output_w, b.slip_loss_w,
                                     b.driveline_loss_w, out.mobility.p_x, out.mobility.p_mu))

    def _diagnostics(self, out: CycleOutput, t_ns: int) -> None:
        # The pipeline's statuses are checked for level changes every cycle; the trip
        # summary (formatted, slower to build) goes out with them when a message is due.
        changed = False
        for d in out.diagnostics:
            if self._levels.get(d.name) != int(d.level):
                changed = True
                self._levels[d.name] = int(d.level)
        if not (self._diag.due(out.t_s) or changed):
            return
        msg = diagnostic_array([*out.diagnostics, *self.trip.diagnostics()], out.t_s,
                               self.vehicle.name)
        for st in msg.status:
            st.name = f"{self.node_name}: {st.name}"
            if self.deterministic:
                _zero_solve_times(st.values)
        self._put(topics.DIAGNOSTICS, t_ns, msg)
