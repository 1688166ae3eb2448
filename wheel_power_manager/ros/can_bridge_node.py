"""``can_bridge``: torque commands out on CAN, drive status (wheel speeds, torques) in,
through the driveline DBC and codec (lifecycle).

Standalone it subscribes to ``wheel_power/torque_commands``.  In the composed process the
control node calls :meth:`CanBridgeNode.send_command` directly and gets the wheel samples
through ``wheel_consumers`` (no DDS hop).  With ``can.wheel_states_from_can`` the bridge
also publishes ``wheel_states`` from the drives' status frames (for the split nodes and for
observers); without it the topic belongs to whoever else publishes it.

Safety: no valid command for ``can.command_timeout_s`` → zero torque, enable cleared.
Deactivate, shutdown and destruction send zero on the bus directly.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_adapters.can_codec import DriveFault, DriveState, SuiteState
from msg_adapters.ros_inputs import WheelReading
from msg_adapters.ros_outputs import time_msg, torque_from_array_msg

from ..core.types import TorqueCommand
from ..diagnostics import ERROR, OK, WARN, Diagnostic
from ..errors import InputError, WpmError
from . import topics
from .can_link import CanLink
from .outputs import DiagnosticsPublisher
from .params import SuiteParams, declare_parameters, read_parameters, validate
from .qos import command_qos, publisher_events, sensor_qos, subscription_events
from .runtime import autostart, clock_s, spin_until_shutdown

WheelConsumer = Callable[[float, WheelReading], None]
HEARTBEAT_PERIOD_S = 0.1


class CanBridgeNode(LifecycleNode):
    def __init__(self, node_name: str = "can_bridge", *, in_process: bool = False,
                 **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare_parameters(self)
        self.in_process = in_process
        self.wheel_consumers: list[WheelConsumer] = []
        self.params: SuiteParams | None = None
        self.link: CanLink | None = None
        self.active = False
        self.commands_sent = 0
        self.readings = 0
        self._now_s = clock_s(self)
        self._last_cmd_s = -math.inf
        self._timed_out = True
        self._bridge_timers: list[Timer] = []
        self._subs: list[Any] = []
        self._fault = ""
        self._wake = self.create_guard_condition(self._on_rx)

    # -- lifecycle ---------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            params = validate(read_parameters(self))
            period = 1.0 / params.control_rate_hz
            self.link = CanLink(params.can, params.vehicle.wheel_names,
                                max_wait_s=1.5 * period, wake=self._wake.trigger)
        except WpmError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.params = params
        v = params.vehicle
        self._joint_names = list(v.joint_names)
        self._wheel_pub = self._create_pub(JointState, topics.WHEEL_STATES, sensor_qos())
        self._diag = DiagnosticsPublisher(self._create_pub, self.get_name(),
                                          v.name, params.diagnostics_rate_hz)
        if not self.in_process:
            self._subs.append(self.create_subscription(
                Float64MultiArray, topics.TORQUE_COMMANDS, self._cmd_cb, command_qos(),
                event_callbacks=subscription_events()))
        self._bridge_timers = [self.create_timer(period, self._watchdog),
                        self.create_timer(HEARTBEAT_PERIOD_S, self._heartbeat)]
        self.get_logger().info(f"configured: {params.can.interface}:{params.can.channel}, "
                               f"{v.n_wheels} wheels")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)
        self._last_cmd_s = self._now_s()
        self.active = True
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._zero()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        self._close()  # zero torque on the bus, whatever state ROS is in
        super().destroy_node()

    @property
    def configured(self) -> bool:
        """Inactive or active (the CAN link exists from configure to cleanup/shutdown)."""
        return self.link is not None

    def _create_pub(self, msg_type: Any, topic: str, qos: QoSProfile) -> Publisher:
        pub: Publisher = self.create_lifecycle_publisher(msg_type, topic, qos,
                                                         event_callbacks=publisher_events())
        return pub

    def _zero(self) -> None:
        self.active = False
        if self.link is not None:
            self.link.send_zero()

    def _close(self) -> None:
        self.active = False
        for t in self._bridge_timers:
            self.destroy_timer(t)
        self._bridge_timers = []
        for s in self._subs:
            self.destroy_subscription(s)
        self._subs = []
        if self.link is not None:
            self.link.close()
            self.link = None

    # -- commands ----------------------------------------------------------------------------
    def send_command(self, cmd: TorqueCommand) -> None:
        """The in-process command path (the composed control node calls this)."""
        if self.link is None:
            return
        if not self.active:
            # Not active: only zero goes out (the control node's last word on the way down).
            if not np.any(cmd.torque_nm):
                self.link.send_zero()
            return
        self.link.send_torque(cmd.torque_nm, enable=not (cmd.safe_state
                                                         and not np.any(cmd.torque_nm)))
        self.commands_sent += 1
        self._last_cmd_s = self._now_s()
        self._timed_out = False

    def _cmd_cb(self, msg: Float64MultiArray) -> None:
        if self.params is None or not self.active:
            return
        try:
            torque = torque_from_array_msg(msg, self.params.vehicle.wheel_names)
            self.send_command(TorqueCommand(t_s=self._now_s(), torque_nm=torque,
                                            safe_state=False))
            self._fault = ""
        except (InputError, WpmError) as exc:
            self._fault = f"command rejected: {exc}"
            self._zero_now()

    def _zero_now(self) -> None:
        if self.link is not None:
            self.link.send_zero()

    def _watchdog(self) -> None:
        t_s = self._now_s()
        if self.link is not None:
            self._deliver(t_s)
        if self.active and self.params is not None and not self._timed_out \
                and t_s - self._last_cmd_s > self.params.can.command_timeout_s:
            self._timed_out = True
            self._fault = "no torque command within can.command_timeout_s: zero torque"
            self._zero_now()
            self._publish_diag(t_s, force=True)
        elif self.active and self._timed_out:
            self._zero_now()  # keep the drives at zero while commands are missing
        self._publish_diag(t_s)

    def _heartbeat(self) -> None:
        if self.link is None:
            return
        state = (SuiteState.RUN if self.active and not self._timed_out
                 else SuiteState.SAFE_STOP if self.active else SuiteState.INIT)
        try:
            self.link.send_heartbeat(state)
        except WpmError as exc:
            self._fault = str(exc)

    # -- status in ---------------------------------------------------------------------------
    def _on_rx(self) -> None:
        if self.link is not None:
            self._deliver(self._now_s())

    def _deliver(self, t_s: float) -> None:
        assert self.link is not None
        readings = self.link.drain(t_s)
        # Several complete sets queued (the executor was busy): only the newest matters, and
        # the estimator would reject a second sample at the same t_s anyway.
        for reading in readings[-1:]:
            self.readings += 1
            for consumer in self.wheel_consumers:
                consumer(t_s, reading)
            # Only the configured owner of wheel_states publishes it (never two sources).
            if self.active and self.params is not None \
                    and self.params.can.wheel_states_from_can:
                msg = JointState()
                msg.header.stamp = time_msg(t_s)
                msg.name = self._joint_names
                msg.velocity = np.nan_to_num(reading.speed_radps, nan=0.0).tolist()
                msg.effort = np.nan_to_num(reading.torque_nm, nan=0.0).tolist()
                if np.all(np.isfinite(reading.speed_radps)):
                    self._wheel_pub.publish(msg)

    def _publish_diag(self, t_s: float, force: bool = False) -> None:
        if self.link is None or self.params is None:
            return
        link = self.link
        bad = [(self.params.vehicle.wheel_names[i], d) for i, d in
               enumerate(link.assembler.drives)
               if d.state in (DriveState.FAULT, DriveState.TIMEOUT) or d.faults != DriveFault.NONE]
        bus = link.status()
        level = max(ERROR if self._fault else OK, bus.level)
        msg = "; ".join(m for m in (self._fault, bus.message) if m)
        drives = Diagnostic("drives", WARN if bad else OK, "drive faults: " + ", ".join(
            f"{n} {d.state.name} {d.faults!r}" for n, d in bad) if bad else "all drives ok")
        self._diag.publish(t_s, [Diagnostic("can_bus", level, msg, (
            ("commands_sent", str(self.commands_sent)),
            ("wheel_samples", str(self.readings)),
            ("e2e_rejected", str(link.codec.rx_rejected)), *bus.values())), drives],
            force=force)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args if args is not None else sys.argv)
    node = CanBridgeNode()

    def start() -> bool:
        return not bool(node.get_parameter("autostart").value) or autostart(node)

    return spin_until_shutdown([node], start)


if __name__ == "__main__":
    sys.exit(main())
