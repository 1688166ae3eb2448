"""``torque_allocator``: the estimate and the demand in; torque commands and allocation
status out (lifecycle).  The split deployment's second stage (the composed node runs both
stages in one callback instead — prefer it on a vehicle, it saves a DDS hop per cycle).

It runs the same Pipeline as the composed node, on the estimates received on
``wheel_power/estimate`` (:meth:`Pipeline.supply_estimate` in place of the pipeline's own
estimator); ``wheel_states`` is still read, for the safety gate's wheel freshness and power
limit: if either the estimator or the wheel sensors fall silent, the torque ramps to zero.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
import rclpy
from std_msgs.msg import Float64MultiArray

from msg_adapters.ros_inputs import WheelReading
from msg_adapters.ros_outputs import EstimateCodec

from ..core.vehicle import FloatArray
from ..errors import InputError
from . import topics
from .manager_node import WheelPowerManagerNode
from .params import SuiteParams
from .qos import command_qos
from .runtime import autostart, spin_until_shutdown


class AllocatorNode(WheelPowerManagerNode):
    publishes_estimates = False

    def __init__(self, node_name: str = "torque_allocator", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._speeds: FloatArray | None = None
        self._speeds_t_s = -np.inf
        self._est_sub: Any = None
        self.rejected_estimates = 0

    def _configure_extra(self, params: SuiteParams) -> None:
        self._codec = EstimateCodec(params.vehicle.wheel_names)
        self._est_sub = self.create_subscription(Float64MultiArray, topics.ESTIMATE,
                                                 self._estimate_cb, command_qos())

    def _teardown(self) -> None:
        if self._est_sub is not None:
            self.destroy_subscription(self._est_sub)
            self._est_sub = None
        super()._teardown()

    def _on_wheels(self, t_s: float, reading: WheelReading) -> None:
        # Wheel samples only refresh the speeds; the estimate triggers the cycle.
        self._speeds = reading.speed_radps
        self._speeds_t_s = t_s

    def _estimate_cb(self, msg: Float64MultiArray) -> None:
        control, params, pipeline = self.control, self.params, self.pipeline
        if control is None or params is None or pipeline is None or not control.active:
            return
        t_s = self._now_s()
        stale = t_s - self._speeds_t_s > params.stale_wheel_periods / params.control_rate_hz
        speeds = None if stale else self._speeds
        try:
            # The received estimate takes the estimator's place in the cycle below.
            pipeline.supply_estimate(t_s, self._codec.decode(msg), wheel_speed_radps=speeds)
        except InputError as exc:
            self.rejected_estimates += 1
            self.get_logger().warning(f"estimate rejected: {exc}", throttle_duration_sec=1.0)
            return
        control.wheel_samples += 1  # an estimate is this loop's input sample
        control.step(t_s, None)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args if args is not None else sys.argv)
    node = AllocatorNode()

    def start() -> bool:
        return not bool(node.get_parameter("autostart").value) or autostart(node)

    return spin_until_shutdown([node], start)


if __name__ == "__main__":
    sys.exit(main())
