"""``wheel_state_estimator``: wheel states, IMU and optional odometry in; the estimate out
(lifecycle).  The split deployment's first stage; the composed node does the same inside
its Pipeline.

In: ``wheel_states``, ``imu/data``, ``odom`` and ``wheel_power/torque_commands`` (the
applied torque the estimator's force model uses).  Out: ``wheel_power/estimate`` (every
wheel sample), ``wheel_power/estimate/velocity``, /diagnostics.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
import rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_msgs.msg import Float64MultiArray

from msg_adapters.ros_inputs import WheelReading
from msg_adapters.ros_outputs import torque_from_array_msg

from ..core.vehicle import FloatArray
from ..diagnostics import OK, WARN, Diagnostic
from ..errors import InputError, WpmError
from ..estimation import WheelStateEstimator
from . import topics
from .inputs import SensorInputs
from .manager_node import max_frame_lag_s
from .outputs import DiagnosticsPublisher, EstimatePublishers
from .params import SuiteParams, declare_parameters, read_parameters, validate
from .qos import command_qos
from .runtime import autostart, clock_s, spin_until_shutdown


class EstimatorNode(LifecycleNode):
    def __init__(self, node_name: str = "wheel_state_estimator", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare_parameters(self)
        self.params: SuiteParams | None = None
        self.estimator: WheelStateEstimator | None = None
        self.inputs: SensorInputs | None = None
        self.active = False
        self.steps = 0
        self._applied: FloatArray | None = None
        self._now_s = clock_s(self)
        self._cmd_sub: Any = None

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            params = validate(read_parameters(self))
            estimator = WheelStateEstimator(params.vehicle, params.terrain)
        except WpmError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.params, self.estimator = params, estimator
        v = params.vehicle
        self.inputs = SensorInputs(self, v, on_wheels=self._on_wheels, now_s=self._now_s,
                                   ignore_unknown_joints=params.ignore_unknown_joints,
                                   max_lag_s=max_frame_lag_s(params), demand=False)
        self._pubs = EstimatePublishers(self.create_lifecycle_publisher, v, params.frame_id)
        self._diag = DiagnosticsPublisher(self.create_lifecycle_publisher, self.get_name(),
                                          v.name, params.diagnostics_rate_hz)
        self._cmd_sub = self.create_subscription(Float64MultiArray, topics.TORQUE_COMMANDS,
                                                 self._cmd_cb, command_qos())
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)
        assert self.inputs is not None and self.estimator is not None
        self.inputs.reset()
        self.estimator.reset()
        self.active = True
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()  # back to unconfigured: nothing configured may stay behind
        return TransitionCallbackReturn.SUCCESS

    @property
    def configured(self) -> bool:
        """Inactive or active (the estimator exists from configure to cleanup/shutdown)."""
        return self.estimator is not None

    def _teardown(self) -> None:
        self.active = False
        if self.inputs is not None:
            self.inputs.destroy()
            self.inputs = None
        if self._cmd_sub is not None:
            self.destroy_subscription(self._cmd_sub)
            self._cmd_sub = None
        self.estimator = None

    def _cmd_cb(self, msg: Float64MultiArray) -> None:
        if self.params is None:
            return
        try:
            self._applied = torque_from_array_msg(msg, self.params.vehicle.wheel_names)
        except InputError:
            self._applied = None

    def _on_wheels(self, t_s: float, reading: WheelReading) -> None:
        if not self.active or self.estimator is None or self.inputs is None:
            return
        frame = self.inputs.frame(t_s, reading)
        estimate = self.estimator.step(frame, applied_torque_nm=self._applied)
        self.steps += 1
        self._pubs.publish(estimate)
        diags = self.inputs.diagnostics() if self.inputs.has_recent_rejections() else []
        diags.append(Diagnostic("estimator", WARN if estimate.warnings else OK,
                                "; ".join(estimate.warnings) or "all wheels valid",
                                (("valid_wheels", str(int(np.sum(estimate.wheel_valid)))),)))
        self._diag.publish(t_s, diags, force=bool(diags[:-1]))


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args if args is not None else sys.argv)
    node = EstimatorNode()

    def start() -> bool:
        return not bool(node.get_parameter("autostart").value) or autostart(node)

    return spin_until_shutdown([node], start)


if __name__ == "__main__":
    sys.exit(main())
