"""The suite's output side: publishers for commands, estimates, allocation status,
efficiency, mobility and /diagnostics, fed from pipeline records.

Commands go out every cycle and first (they are the latency path); status topics at
``status_rate_hz``; /diagnostics periodically and at once when any level changes, so every
safety-gate trip appears with its reason.  Every publisher fills one message it owns
(``reuse``): rclpy serializes inside ``publish()``, and building a message costs as much as
publishing it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistWithCovarianceStamped
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_adapters.ros_outputs import (
    EFFICIENCY_FIELDS,
    MOBILITY_FIELDS,
    AllocationEncoder,
    DiagnosticLike,
    EstimateCodec,
    TorqueCommandEncoder,
    diagnostic_array,
    efficiency_msg,
    labelled_vector_msg,
    mobility_msg,
    velocity_msg,
)

from ..core.types import Estimate, TorqueCommand
from ..core.vehicle import VehicleParams
from ..pipeline import CycleOutput
from . import topics
from .qos import command_qos, diagnostics_qos, status_qos

PublisherFactory = Callable[[Any, str, QoSProfile], Publisher]


class RateGate:
    """True at most ``rate_hz`` times per second (0 = always)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz if rate_hz > 0.0 else 0.0
        self._next_s = -1e300

    def due(self, t_s: float) -> bool:
        if t_s < self._next_s:
            return False
        # Keep the cadence; after a pause (late by a period or more) re-anchor on now, so
        # a pause does not trigger a burst.
        late = t_s - self._next_s >= self.period_s
        self._next_s = (t_s if late else self._next_s) + self.period_s
        return True


class CommandPublishers:
    """``wheel_power/torque_commands`` and ``wheel_power/wheel_commands``."""

    def __init__(self, create: PublisherFactory, vehicle: VehicleParams) -> None:
        self.encoder = TorqueCommandEncoder(vehicle.wheel_names, vehicle.joint_names)
        self.array_pub = create(Float64MultiArray, topics.TORQUE_COMMANDS, command_qos())
        self.joint_pub = create(JointState, topics.WHEEL_COMMANDS, command_qos())

    def publish(self, cmd: TorqueCommand) -> None:
        array_msg, joint_msg = self.encoder.messages(cmd.torque_nm, cmd.t_s)
        self.array_pub.publish(array_msg)
        self.joint_pub.publish(joint_msg)


class EstimatePublishers:
    """``wheel_power/estimate`` (full, decodable) and ``wheel_power/estimate/velocity``."""

    def __init__(self, create: PublisherFactory, vehicle: VehicleParams,
                 frame_id: str) -> None:
        self.codec = EstimateCodec(vehicle.wheel_names)
        self.frame_id = frame_id
        self.estimate_pub = create(Float64MultiArray, topics.ESTIMATE, status_qos())
        self.velocity_pub = create(TwistWithCovarianceStamped, topics.VELOCITY, status_qos())
        self._velocity = TwistWithCovarianceStamped()

    def publish(self, e: Estimate) -> None:
        self.estimate_pub.publish(self.codec.encode(e, reuse=True))
        self.velocity_pub.publish(velocity_msg(e, self.frame_id, out=self._velocity))


class DiagnosticsPublisher:
    """/diagnostics: periodic, and immediately on a level change of any named status."""

    def __init__(self, create: PublisherFactory, prefix: str, hardware_id: str,
                 rate_hz: float) -> None:
        self.pub = create(DiagnosticArray, topics.DIAGNOSTICS, diagnostics_qos())
        self.prefix = prefix
        self.hardware_id = hardware_id
        self.rate = RateGate(rate_hz)
        self._levels: dict[str, int] = {}

    def due(self, t_s: float, levels: Iterable[tuple[str, int]], force: bool = False
            ) -> bool:
        """Whether a report is due now: a level changed (recorded), ``force``, or the
        period.  Lets a caller build its diagnostics only when they go out."""
        changed = False
        for name, level in levels:
            if self._levels.get(name) != level:
                changed = True
                self._levels[name] = level
        return changed or force or self.rate.due(t_s)

    def publish(self, t_s: float, diags: Iterable[DiagnosticLike],
                extra: Sequence[DiagnosticStatus] = (), force: bool = False) -> bool:
        items = list(diags)
        if not self.due(t_s, ((d.name, int(d.level)) for d in items), force):
            return False
        msg = diagnostic_array(items, t_s, self.hardware_id)
        for st in msg.status:
            st.name = f"{self.prefix}: {st.name}"
        msg.status.extend(extra)
        self.pub.publish(msg)
        return True


class CyclePublishers:
    """Everything a pipeline-running node publishes from one CycleOutput."""

    def __init__(self, create: PublisherFactory, vehicle: VehicleParams, *, strategy: str,
                 frame_id: str, status_rate_hz: float, diagnostics_rate_hz: float,
                 node_name: str, estimates: bool = True) -> None:
        self.commands = CommandPublishers(create, vehicle)
        self.estimates = EstimatePublishers(create, vehicle, frame_id) if estimates else None
        self.allocation = AllocationEncoder(vehicle.wheel_names)
        self.strategy = strategy
        self.status_pub = create(DiagnosticStatus, topics.ALLOCATION_STATUS, status_qos())
        self.wheels_pub = create(Float64MultiArray, topics.ALLOCATION_WHEELS, status_qos())
        self.efficiency_pub = create(Float64MultiArray, topics.EFFICIENCY, status_qos())
        self.mobility_pub = create(Float64MultiArray, topics.MOBILITY, status_qos())
        self.diagnostics = DiagnosticsPublisher(create, node_name, vehicle.name,
                                                diagnostics_rate_hz)
        self.status_rate = RateGate(status_rate_hz)
        self._efficiency = labelled_vector_msg(EFFICIENCY_FIELDS, [0.0] * len(EFFICIENCY_FIELDS))
        self._mobility = labelled_vector_msg(MOBILITY_FIELDS, [0.0] * len(MOBILITY_FIELDS))

    def publish_status(self, out: CycleOutput, force: bool = False) -> bool:
        """Estimate, allocation, efficiency and mobility (rate-limited unless ``force``)."""
        if not (force or self.status_rate.due(out.t_s)):
            return False
        if self.estimates is not None:
            self.estimates.publish(out.estimate)
        self.status_pub.publish(self.allocation.status_msg(out.allocation, self.strategy,
                                                           reuse=True))
        self.wheels_pub.publish(self.allocation.wheels_msg(out.allocation, reuse=True))
        self.efficiency_pub.publish(efficiency_msg(out.balance, out.consumption_per_km,
                                                   out=self._efficiency))
        self.mobility_pub.publish(mobility_msg(out.mobility, out=self._mobility))
        return True
