"""Record a replay's outputs into a rosbag2, on the topics and in the message layouts the
live suite publishes (``msg_adapters.ros_outputs`` builds the messages; doc/ros.md documents
them), at the live rates: commands every cycle, status topics at ``status_rate_hz``,
/diagnostics at ``diagnostics_rate_hz`` and at once when a level changes.

The encoders build rclpy messages; converting them to rosbags messages (:mod:`.msg_convert`)
and serializing those with the typestore costs ~0.4 ms per cycle, so that *reference path*
runs on the first cycle only.  Its bytes become :class:`.bag_templates.DoublesTemplate` s,
and every later message is its template with this cycle's stamp and values patched in (the
values in the encoders' order, :mod:`.bag_templates`).  The first cycle checks that the
patched bytes equal the reference bytes; if an encoder's layout ever changes so that they
do not, the recorder stays on the reference path (``fast`` is False; test_replay_io checks
it is True and that every message of a replay equals the reference path's).  /diagnostics
(2 Hz, variable content) is serialized by hand
(:func:`.bag_templates.encode_diagnostic_array`) once its first message equals the
reference path's.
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

from ..core.vehicle import FloatArray, VehicleParams
from ..diagnostics import Diagnostic
from ..errors import BagError, InputError, WpmError
from ..pipeline import CycleOutput
from ..replay.engine import CycleRecord
from ..ros import topics
from ..ros.trip import TRIP_FIELDS, TripMonitor
from .bag_staged import StagedOutputs
from .bag_status import AllocationStatusCdr
from .bag_templates import (
    EFFICIENCY,
    MOBILITY,
    TRIP,
    DoublesTemplate,
    efficiency_values,
    encode_diagnostic_array,
    estimate_bytes,
    f8_bytes,
    mobility_values,
    pack_doubles,
    stamp_bytes,
    velocity_bytes,
    wheels_bytes,
)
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
_EFFICIENCY_T = absolute(topics.EFFICIENCY)
_MOBILITY_T = absolute(topics.MOBILITY)
_TRIP_T = absolute(topics.TRIP)
_DIAGNOSTICS = absolute(topics.DIAGNOSTICS)
#: OUTPUT_TOPICS indices of a cycle's commands, and of the commands and status topics
_COMMAND_INDICES = (0, 1)
_STATUS_INDICES = tuple(range(9))
#: the topics with a template (all but the allocation status and /diagnostics)
_TEMPLATED = (_COMMANDS, _WHEEL_COMMANDS, _ESTIMATE, _VELOCITY, _ALLOC_WHEELS, _EFFICIENCY_T,
              _MOBILITY_T, _TRIP_T)


class _Every:
    """True at most ``rate_hz`` times per second of bag time (0 = every call)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz if rate_hz > 0.0 else 0.0
        #: the first time due (a caller may compare with it before calling :meth:`due`)
        self.next_s = -math.inf

    def due(self, t_s: float) -> bool:
        if t_s < self.next_s:
            return False
        self.next_s = max(self.next_s + self.period_s, t_s)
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
        #: False: the per-cycle outputs are never framed by compiled code (tests compare)
        self.staging = True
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
        #: the per-cycle writers: the commands, and the commands with the status topics
        self._put_commands = writer.fixed_channels([OUTPUT_TOPICS[i][0]
                                                    for i in _COMMAND_INDICES])
        self._put_status = writer.fixed_channels([OUTPUT_TOPICS[i][0]
                                                  for i in _STATUS_INDICES])
        #: the last cycle's pipeline levels (unchanged levels: nothing to compare)
        self._last_levels: tuple[tuple[str, int], ...] | None = None
        self._n = vehicle.n_wheels
        #: the templates, by topic, once the first cycle has built and checked them
        self._templates: dict[str, DoublesTemplate] = {}
        #: True: the templates reproduce the reference path (from the second cycle on)
        self.fast = False
        #: the allocation status's CDR (a status's level comes from the reference path)
        self._alloc = AllocationStatusCdr(
            vehicle.wheel_names, strategy, deterministic,
            lambda r: self._reference(self.allocation.status_msg(r, self.strategy))[4])
        #: the fixed parts of the templates, in the order _record_fast uses them
        self._heads: tuple[bytes, ...] = ()
        self._est_size = self._wheels_size = 0
        #: /diagnostics serialized by hand (None: not yet checked against the reference)
        self._diag_fast: bool | None = None
        #: the per-cycle outputs framed by compiled code (MCAP bags, once ``fast``)
        self._staged: StagedOutputs | None = None

    def _reference(self, msg: Any) -> bytes:
        """The reference path: rclpy message → rosbags message → CDR."""
        conv = self._convert.convert(msg)
        return bytes(self.writer.typestore.serialize_cdr(conv, conv.__msgtype__))

    def record(self, rec: CycleRecord) -> None:
        out = rec.primary
        t_s = out.t_s
        # Bag clocks are epoch times: a float second has ~0.2 µs resolution there, so the
        # stamp is rounded to the microsecond (exact) rather than carrying float noise.
        t_ns = round(t_s * 1e6) * 1000
        b, m = out.balance, out.mobility
        self.trip.add(t_s, out.estimate.speed_mps, b.engine_w, b.wheel_input_w, b.output_w,
                      b.slip_loss_w, b.driveline_loss_w, m.p_x, m.p_mu)
        # (the rates' and the levels' usual answers without a call)
        status = self._status
        status_due = not t_s < status.next_s and status.due(t_s)
        staged = self._staged
        if staged is not None and staged.active:
            if status_due:
                parts = self._alloc.parts(out.allocation)
                if parts is None or not staged.status(out, t_ns, parts, self.trip.values(),
                                                      lambda: self._fast_bytes(out, True)):
                    self._record_fast(out, t_ns, True)
            elif not staged.commands(out, t_ns, lambda: self._fast_bytes(out, False)):
                self._record_fast(out, t_ns, False)
        elif self.fast:
            self._record_fast(out, t_ns, status_due)
        else:
            self._record_reference(out, t_ns, status_due)
        changed = out.diagnostic_levels != self._last_levels and self._levels_changed(out)
        diag = self._diag
        if (not t_s < diag.next_s and diag.due(t_s)) or changed:
            self._diagnostics(out, t_ns)

    # -- the per-cycle path -------------------------------------------------------------------
    def _torque_bytes(self, torque: FloatArray) -> bytes:
        # a non-finite value makes the sum non-finite (and the gate's limits keep a finite
        # command's sum far from overflowing)
        if torque.shape != (self._n,) or not math.isfinite(sum(torque.tolist())):
            # the encoder's check: publishing NaN would reach the drives
            raise InputError("refusing to publish a non-finite torque command")
        return f8_bytes(torque)

    def _record_fast(self, out: CycleOutput, t_ns: int, status_due: bool) -> None:
        if status_due:
            self._put_status(t_ns, self._fast_bytes(out, True))
        else:
            self._put_commands(t_ns, self._fast_bytes(out, False))

    def _fast_bytes(self, out: CycleOutput, status_due: bool) -> tuple[bytes, ...]:
        """The cycle's commands, and with ``status_due`` its status topics, as CDR: the
        templates' fixed parts around this cycle's stamp and values (checked against the
        reference path on the first cycle)."""
        h = self._heads
        torque = self._torque_bytes(out.command.torque_nm)
        cmd = h[0] + torque
        t_s = out.t_s
        stamp = stamp_bytes(t_s)
        wcmd = b"".join((h[1], stamp, h[2], torque))
        if not status_due:
            return (cmd, wcmd)
        e, a = out.estimate, out.allocation
        est = estimate_bytes(e)
        wheels = wheels_bytes(a)
        if len(est) != self._est_size or len(wheels) != self._wheels_size:
            raise BagError("estimate or allocation of another size than the first cycle's")
        # the estimate is usually the cycle's own time: the same stamp
        e_stamp = stamp if e.t_s == t_s else stamp_bytes(e.t_s)
        return (
            cmd, wcmd, h[3] + est,
            b"".join((h[4], e_stamp, h[5], velocity_bytes(e))),
            self._alloc.encode(a), h[6] + wheels,
            h[7] + EFFICIENCY.pack(*efficiency_values(out.balance, out.consumption_per_km)),
            h[8] + MOBILITY.pack(*mobility_values(out.mobility)),
            h[9] + TRIP.pack(*self.trip.values()))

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
                _EFFICIENCY_T: self._reference(efficiency_msg(out.balance,
                                                              out.consumption_per_km)),
                _MOBILITY_T: self._reference(mobility_msg(out.mobility)),
                _TRIP_T: self._reference(labelled_vector_msg(TRIP_FIELDS,
                                                             self.trip.values())),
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
            _ESTIMATE: (estimate_bytes(e), False),
            _VELOCITY: (velocity_bytes(e), True),
            _ALLOC_WHEELS: (wheels_bytes(a), False),
            _EFFICIENCY_T: (pack_doubles(efficiency_values(out.balance, out.consumption_per_km)),
                            False),
            _MOBILITY_T: (pack_doubles(mobility_values(out.mobility)), False),
            _TRIP_T: (pack_doubles(self.trip.values()), False),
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
        tp = self._templates
        self._heads = (tp[_COMMANDS].head, tp[_WHEEL_COMMANDS].head, tp[_WHEEL_COMMANDS].mid,
                       tp[_ESTIMATE].head, tp[_VELOCITY].head, tp[_VELOCITY].mid,
                       tp[_ALLOC_WHEELS].head, tp[_EFFICIENCY_T].head, tp[_MOBILITY_T].head,
                       tp[_TRIP_T].head)
        self._est_size = len(values[_ESTIMATE][0])
        self._wheels_size = len(values[_ALLOC_WHEELS][0])
        # the per-cycle efficiency and mobility packs must give the encoders' values
        if (EFFICIENCY.size, MOBILITY.size) != (len(values[_EFFICIENCY_T][0]),
                                                  len(values[_MOBILITY_T][0])):
            return False
        if self._alloc.encode(a) != ref[_ALLOC_STATUS]:
            return False
        if self.staging and "\x00" not in self.strategy:
            self._staged = StagedOutputs.for_writer(
                self.writer, [t for t, _ in OUTPUT_TOPICS],
                (*self._heads, *self._alloc.key_blocks, self.strategy.encode()), self._n,
                len(TRIP_FIELDS))
        return True

    # -- /diagnostics --------------------------------------------------------------------------
    def _levels_changed(self, out: CycleOutput) -> bool:
        """Whether a pipeline status changed level since the last cycle (checked every
        cycle; the message itself goes out only when due or changed)."""
        now = out.diagnostic_levels
        if now == self._last_levels:
            return False  # the same as the last cycle's, all of them recorded then
        # (a name listed twice with two levels changes every cycle: always compared)
        self._last_levels = now if len({name for name, _ in now}) == len(now) else None
        levels = self._levels
        changed = False
        # the levels only: a message is formatted when it goes out
        for name, level in now:
            if levels.get(name) != level:
                changed = True
                levels[name] = level
        return changed

    def _diagnostics(self, out: CycleOutput, t_ns: int) -> None:
        # The trip summary (formatted, slower to build) goes out with the pipeline's
        # statuses when a message is due.
        diags = [*out.diagnostics, *self.trip.diagnostics()]
        if self._diag_fast:
            self._puts[_DIAGNOSTICS](t_ns, self._diagnostics_bytes(diags, out.t_s))
            return
        msg = diagnostic_array(diags, out.t_s, self.vehicle.name)
        for st in msg.status:
            st.name = f"{self.node_name}: {st.name}"
            if self.deterministic:
                _zero_solve_times(st.values)
        data = self._reference(msg)
        # the first message decides whether the hand-made CDR reproduces the reference
        # (only once the other topics are on their fast path too)
        if self.fast and self._diag_fast is None:
            self._diag_fast = self._diagnostics_bytes(diags, out.t_s) == data
        self._puts[_DIAGNOSTICS](t_ns, data)

    def _diagnostics_bytes(self, diags: list[Diagnostic], t_s: float) -> bytes:
        """``diagnostic_array`` as named, solve times zeroed, serialized by hand."""
        prefix = self.node_name + ": "
        zero = self.deterministic
        hw = self.vehicle.name
        return encode_diagnostic_array(t_s, "", [
            (min(max(int(d.level), 0), 3), prefix + d.name, d.message, hw,
             [(k, "0.0" if zero and k == "solve_time_us" else v) for k, v in d.values])
            for d in diags])
