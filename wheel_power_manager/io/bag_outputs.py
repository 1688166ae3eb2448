"""Record a replay's outputs into a rosbag2, on the topics and in the message layouts the
live suite publishes (``msg_adapters.ros_outputs`` builds the messages; doc/ros.md documents
them), at the live rates: commands every cycle, status topics at ``status_rate_hz``,
/diagnostics at ``diagnostics_rate_hz`` and at once when a level changes.

The encoders build rclpy messages; converting them to rosbags messages (:mod:`.msg_convert`)
and serializing those with the typestore costs ~0.4 ms per cycle, so that *reference path*
runs on the first cycle only.  Its bytes become :class:`.bag_cdr.DoublesTemplate` s, and
every later message is its template with this cycle's stamp and values patched in (the
values in the encoders' order, below).  The first cycle checks that the patched bytes equal
the reference bytes; if an encoder's layout ever changes so that they do not, the recorder
stays on the reference path (``fast`` is False; test_replay_io checks it is True and that
every message of a replay equals the reference path's).  /diagnostics (2 Hz, variable
content) always takes the reference path.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np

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

from ..core.efficiency import MobilityIndices, PowerBalance
from ..core.types import AllocationResult, Estimate
from ..core.vehicle import FloatArray, VehicleParams
from ..errors import InputError, WpmError
from ..pipeline import CycleOutput
from ..replay.engine import CycleRecord
from ..ros import topics
from ..ros.trip import TRIP_FIELDS, PowerSample, TripMonitor
from .bag_cdr import DiagnosticStatusEncoder, DoublesTemplate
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

_COMMANDS = absolute(topics.TORQUE_COMMANDS)
_WHEEL_COMMANDS = absolute(topics.WHEEL_COMMANDS)
_ESTIMATE = absolute(topics.ESTIMATE)
_VELOCITY = absolute(topics.VELOCITY)
_ALLOC_STATUS = absolute(topics.ALLOCATION_STATUS)
_ALLOC_WHEELS = absolute(topics.ALLOCATION_WHEELS)
_EFFICIENCY = absolute(topics.EFFICIENCY)
_MOBILITY = absolute(topics.MOBILITY)
_TRIP = absolute(topics.TRIP)
_DIAGNOSTICS = absolute(topics.DIAGNOSTICS)
#: the numbers of the allocation status, as AllocationEncoder.status_msg formats them
_STATUS_NUMBERS = "\x00".join(("%.1f", "%.1f", "%.1f", "%.1f", "%s", "%.1f", "%.1f", "%.4f",
                                "%.4f"))
#: OUTPUT_TOPICS indices of a cycle's commands, and of the commands and status topics
_COMMAND_INDICES = (0, 1)
_STATUS_INDICES = tuple(range(9))
#: the topics with a template (all but the allocation status and /diagnostics)
_TEMPLATED = (_COMMANDS, _WHEEL_COMMANDS, _ESTIMATE, _VELOCITY, _ALLOC_WHEELS, _EFFICIENCY,
              _MOBILITY, _TRIP)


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


def _estimate_values(e: Estimate) -> FloatArray:
    """``EstimateCodec.encode``'s data: ESTIMATE_SCALARS, then the wheel table by rows."""
    return np.concatenate(((e.t_s, e.speed_mps, e.speed_var, e.accel_mps2, e.accel_var,
                            e.yaw_rate_radps, e.grade_rad), e.slip, e.slip_var,
                           e.normal_load_n, e.normal_load_var, e.rolling_radius_m,
                           e.friction_utilisation, e.friction_peak, e.friction_peak_var,
                           e.wheel_valid), dtype=np.float64)


_TWIST = struct.Struct("<7d")
_TWIST_ZEROS = bytes(8 * 34)
_MINUS_ONE = struct.pack("<d", -1.0)


def _velocity_values(e: Estimate) -> bytes:
    """``velocity_msg``'s twist (linear.x, angular.z) and covariance (speed variance or −1
    in [0], −1 in [35])."""
    var = e.speed_var if math.isfinite(e.speed_var) else -1.0
    return b"".join((_TWIST.pack(e.speed_mps, 0.0, 0.0, 0.0, 0.0, e.yaw_rate_radps, var),
                     _TWIST_ZEROS, _MINUS_ONE))


def _wheels_values(r: AllocationResult) -> FloatArray:
    """``AllocationEncoder.wheels_msg``'s ALLOCATION_WHEEL_ROWS × wheels table."""
    return np.concatenate((r.torque_nm, r.force_n, r.slip, r.saturated), dtype=np.float64)


def _efficiency_values(b: PowerBalance, consumption: float) -> tuple[float, ...]:
    """``efficiency_msg``'s EFFICIENCY_FIELDS."""
    return (b.slip_efficiency, b.driveline_efficiency, b.running_gear_efficiency,
            b.overall_efficiency, b.wheel_input_w, b.slip_loss_w, b.rolling_loss_w,
            b.driveline_loss_w, b.transmission_loss_w, b.output_w, b.engine_w, consumption)


def _mobility_values(m: MobilityIndices) -> tuple[float, ...]:
    """``mobility_msg``'s MOBILITY_FIELDS."""
    return (m.p_x, m.p_mu, m.max_traction_n, m.grip_traction_n, m.resistance_n)


def _pack(values: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(values)}d", *values)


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
        self._puts = {topic: writer.channel(topic) for topic, _ in OUTPUT_TOPICS}
        self._put_many = writer.channels([topic for topic, _ in OUTPUT_TOPICS])
        self._n = vehicle.n_wheels
        #: the templates, by topic, once the first cycle has built and checked them
        self._templates: dict[str, DoublesTemplate] = {}
        #: True: the templates reproduce the reference path (from the second cycle on)
        self.fast = False
        self._status_cdr = DiagnosticStatusEncoder("wheel_power: allocation", "", (
            "strategy", "status", "total_force_n", "unallocated_force_n", "yaw_moment_nm",
            "unallocated_yaw_moment_nm", "saturated_wheels", "solve_time_us", "iterations",
            "slip_loss_w", "driveline_loss_w", "p_x", "p_mu"))
        #: allocation status string → DiagnosticStatus level, as the encoder gives it
        self._alloc_level: dict[str, int] = {}

    def _reference(self, msg: Any) -> bytes:
        """The reference path: rclpy message → rosbags message → CDR."""
        conv = self._convert.convert(msg)
        return bytes(self.writer.typestore.serialize_cdr(conv, conv.__msgtype__))

    def record(self, rec: CycleRecord) -> None:
        out = rec.primary
        # Bag clocks are epoch times: a float second has ~0.2 µs resolution there, so the
        # stamp is rounded to the microsecond (exact) rather than carrying float noise.
        t_ns = round(out.t_s * 1e6) * 1000
        self._trip(out)
        status_due = self._status.due(out.t_s)
        if self.fast:
            self._record_fast(out, t_ns, status_due)
        else:
            self._record_reference(out, t_ns, status_due)
        self._diagnostics(out, t_ns)

    # -- the per-cycle path -------------------------------------------------------------------
    def _torque_bytes(self, torque: FloatArray) -> bytes:
        # a non-finite value makes the sum non-finite (and the gate's limits keep a finite
        # command's sum far from overflowing)
        if torque.shape != (self._n,) or not math.isfinite(sum(torque.tolist())):
            # the encoder's check: publishing NaN would reach the drives
            raise InputError("refusing to publish a non-finite torque command")
        return np.ascontiguousarray(torque, dtype=np.float64).tobytes()

    def _record_fast(self, out: CycleOutput, t_ns: int, status_due: bool) -> None:
        tp = self._templates
        torque = self._torque_bytes(out.command.torque_nm)
        datas = [tp[_COMMANDS].encode(torque), tp[_WHEEL_COMMANDS].encode(torque, out.t_s)]
        if not status_due:
            self._put_many(t_ns, _COMMAND_INDICES, datas)
            return
        e, a = out.estimate, out.allocation
        datas += (tp[_ESTIMATE].encode(_estimate_values(e).tobytes()),
                  tp[_VELOCITY].encode(_velocity_values(e), e.t_s),
                  self._status_bytes(a),
                  tp[_ALLOC_WHEELS].encode(_wheels_values(a).tobytes()),
                  tp[_EFFICIENCY].encode(
                      _pack(_efficiency_values(out.balance, out.consumption_per_km))),
                  tp[_MOBILITY].encode(_pack(_mobility_values(out.mobility))),
                  tp[_TRIP].encode(_pack(self.trip.values())))
        self._put_many(t_ns, _STATUS_INDICES, datas)

    def _status_bytes(self, r: AllocationResult) -> bytes:
        """``AllocationEncoder.status_msg`` (solve time zeroed when deterministic); the
        level of a status not seen before comes from the encoder."""
        status = str(r.status)
        level = self._alloc_level.get(status)
        if level is None:
            level = self._alloc_level[status] = self._reference(
                self.allocation.status_msg(r, self.strategy))[4]
        flags = r.saturated.tolist()
        sat = (",".join(n for n, f in zip(self.vehicle.wheel_names, flags, strict=True) if f)
               if True in flags else "")
        solve = "0.0" if self.deterministic else f"{r.solve_time_us:.1f}"
        # one %-format for the numbers (the encoder's f-strings, same digits)
        total, unalloc, yaw, unalloc_yaw, its, slip_loss, drl_loss, p_x, p_mu = (
            _STATUS_NUMBERS % (r.total_force_n, r.unallocated_force_n, r.yaw_moment_nm,
                               r.unallocated_yaw_moment_nm, r.iterations, r.slip_loss_w,
                               r.driveline_loss_w, r.p_x, r.p_mu)).split("\x00")
        values = (self.strategy, status, total, unalloc, yaw, unalloc_yaw, sat, solve, its,
                  slip_loss, drl_loss, p_x, p_mu)
        return self._status_cdr.encode(level, status + (f": {r.message}" if r.message else ""),
                                       values)

    # -- the reference path (first cycle, and the fallback) -------------------------------------
    def _record_reference(self, out: CycleOutput, t_ns: int, status_due: bool) -> None:
        torque = out.command.torque_nm
        ref = {_COMMANDS: self._reference(self.commands.array_msg(torque)),
               _WHEEL_COMMANDS: self._reference(self.commands.joint_state_msg(torque,
                                                                              out.t_s))}
        if status_due:
            status = self.allocation.status_msg(out.allocation, self.strategy)
            if self.deterministic:
                _zero_solve_times(status.values)
            ref |= {
                _ESTIMATE: self._reference(self.estimates.encode(out.estimate)),
                _VELOCITY: self._reference(velocity_msg(out.estimate, self.frame_id)),
                _ALLOC_STATUS: self._reference(status),
                _ALLOC_WHEELS: self._reference(self.allocation.wheels_msg(out.allocation)),
                _EFFICIENCY: self._reference(efficiency_msg(out.balance,
                                                            out.consumption_per_km)),
                _MOBILITY: self._reference(mobility_msg(out.mobility)),
                _TRIP: self._reference(labelled_vector_msg(TRIP_FIELDS, self.trip.values())),
            }
        for topic, data in ref.items():
            self._puts[topic](t_ns, data)
        if not self._templates and len(ref) == len(_TEMPLATED) + 1:
            self.fast = self._build_templates(out, ref)

    def _build_templates(self, out: CycleOutput, ref: dict[str, bytes]) -> bool:
        """Templates from this cycle's reference bytes; True when the per-cycle path
        reproduces all of them."""
        e, a = out.estimate, out.allocation
        values: dict[str, tuple[bytes, bool]] = {
            _COMMANDS: (self._torque_bytes(out.command.torque_nm), False),
            _WHEEL_COMMANDS: (self._torque_bytes(out.command.torque_nm), True),
            _ESTIMATE: (_estimate_values(e).tobytes(), False),
            _VELOCITY: (_velocity_values(e), True),
            _ALLOC_WHEELS: (_wheels_values(a).tobytes(), False),
            _EFFICIENCY: (_pack(_efficiency_values(out.balance, out.consumption_per_km)),
                          False),
            _MOBILITY: (_pack(_mobility_values(out.mobility)), False),
            _TRIP: (_pack(self.trip.values()), False),
        }
        times = {_WHEEL_COMMANDS: out.t_s, _VELOCITY: e.t_s}
        try:
            for topic, (data, stamped) in values.items():
                tpl = DoublesTemplate(ref[topic], len(data) // 8, stamped=stamped)
                if tpl.encode(data, times.get(topic, math.nan)) != ref[topic]:
                    return False
                self._templates[topic] = tpl
        except (WpmError, ValueError):
            return False
        return self._status_bytes(a) == ref[_ALLOC_STATUS]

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
        self._puts[_DIAGNOSTICS](t_ns, self._reference(msg))
