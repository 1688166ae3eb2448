"""``power_monitor``: trip energy, distance, fuel or energy per km, running-gear efficiency
and mobility margins, on ``wheel_power/trip`` and /diagnostics.

Standalone it reads ``wheel_power/efficiency``, ``wheel_power/mobility`` and
``wheel_power/estimate/velocity`` (what the pipeline-running node publishes); in the
composed process the control node hands it every CycleOutput in-process
(:meth:`PowerMonitorNode.on_cycle`) and it subscribes to nothing.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import rclpy
from geometry_msgs.msg import TwistWithCovarianceStamped
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.utilities import try_shutdown
from std_msgs.msg import Float64MultiArray

from msg_adapters.ros_outputs import labelled_vector_from_msg, labelled_vector_msg

from ..config import load_vehicle
from ..errors import InputError, WpmError
from ..pipeline import CycleOutput
from . import topics
from .outputs import DiagnosticsPublisher, RateGate
from .params import PARAMETERS, declare_parameters
from .qos import publisher_events, status_qos, subscription_events
from .runtime import clock_s, spin_until_shutdown
from .trip import TRIP_FIELDS, PowerSample, TripMonitor

_PARAMS = ("vehicle", "status_rate_hz", "diagnostics_rate_hz")


class PowerMonitorNode(Node):
    def __init__(self, node_name: str = "power_monitor", *, in_process: bool = False,
                 **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare_parameters(self, _PARAMS)
        name = self.get_parameter("vehicle").value
        try:
            vehicle = load_vehicle(str(name))
        except WpmError as exc:
            raise WpmError(f"{node_name}: parameter vehicle: {exc}") from exc
        rate = float(self.get_parameter("status_rate_hz").value)
        diag_rate = float(self.get_parameter("diagnostics_rate_hz").value)
        if not (math.isfinite(rate) and rate >= 0.0 and math.isfinite(diag_rate)
                and diag_rate > 0.0):
            raise WpmError(f"{node_name}: status_rate_hz must be >= 0 and "
                           f"diagnostics_rate_hz > 0 ({PARAMETERS['status_rate_hz'].description})")
        self.trip = TripMonitor(vehicle.energy)
        self._now_s = clock_s(self)
        self._rate = RateGate(min(rate, 20.0) if rate > 0.0 else 20.0)
        self._trip_pub = self._create_pub(Float64MultiArray, topics.TRIP, status_qos())
        self._trip_msg = labelled_vector_msg(TRIP_FIELDS, [0.0] * len(TRIP_FIELDS))
        self._diag = DiagnosticsPublisher(self._create_pub, node_name, vehicle.name,
                                          diag_rate)
        self._speed_mps = math.nan
        self._mobility: dict[str, float] = {}
        self.rejected = 0
        if not in_process:
            for msg_type, topic, cb in ((Float64MultiArray, topics.EFFICIENCY, self._eff_cb),
                                        (Float64MultiArray, topics.MOBILITY, self._mob_cb),
                                        (TwistWithCovarianceStamped, topics.VELOCITY,
                                         self._vel_cb)):
                self.create_subscription(msg_type, topic, cb, status_qos(),
                                         event_callbacks=subscription_events())

    def _create_pub(self, msg_type: Any, topic: str, qos: QoSProfile) -> Publisher:
        pub: Publisher = self.create_publisher(msg_type, topic, qos,
                                               event_callbacks=publisher_events())
        return pub

    # -- in-process feed ---------------------------------------------------------------------
    def on_cycle(self, out: CycleOutput) -> None:
        b, m = out.balance, out.mobility
        self._update(PowerSample(
            t_s=out.t_s, speed_mps=out.estimate.speed_mps, engine_w=b.engine_w,
            wheel_input_w=b.wheel_input_w, output_w=b.output_w, slip_loss_w=b.slip_loss_w,
            driveline_loss_w=b.driveline_loss_w, p_x=m.p_x, p_mu=m.p_mu))

    # -- topic feed --------------------------------------------------------------------------
    def _vel_cb(self, msg: TwistWithCovarianceStamped) -> None:
        self._speed_mps = float(msg.twist.twist.linear.x)

    def _mob_cb(self, msg: Float64MultiArray) -> None:
        try:
            self._mobility = labelled_vector_from_msg(msg)
        except InputError:
            self.rejected += 1

    def _eff_cb(self, msg: Float64MultiArray) -> None:
        try:
            e = labelled_vector_from_msg(msg)
            sample = PowerSample(
                t_s=self._now_s(), speed_mps=self._speed_mps, engine_w=e["engine_w"],
                wheel_input_w=e["wheel_input_w"], output_w=e["output_w"],
                slip_loss_w=e["slip_loss_w"], driveline_loss_w=e["driveline_loss_w"],
                p_x=self._mobility.get("p_x", math.nan),
                p_mu=self._mobility.get("p_mu", math.nan))
        except (InputError, KeyError):
            self.rejected += 1
            return
        self._update(sample)

    # -- outputs -----------------------------------------------------------------------------
    def _update(self, s: PowerSample) -> None:
        self.trip.update(s)
        if self._rate.due(s.t_s):
            self._trip_pub.publish(labelled_vector_msg(TRIP_FIELDS, self.trip.values(),
                                                       out=self._trip_msg))
        if self._diag.due(s.t_s, self.trip.levels()):
            self._diag.publish(s.t_s, self.trip.diagnostics(), force=True)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args if args is not None else sys.argv)
    try:
        node = PowerMonitorNode()
    except WpmError as exc:
        print(f"power_monitor: {exc}", file=sys.stderr)
        try_shutdown()
        return 1
    return spin_until_shutdown([node])


if __name__ == "__main__":
    sys.exit(main())
