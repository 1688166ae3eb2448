"""``wheel_power_manager``: the control node of the composed suite (lifecycle).

Runs the whole control path in one callback: wheel sample in → :class:`Pipeline` step →
gated command to the topics and, in-process, to the CAN side (no DDS hop).  Parameters are
validated at configure; ``limits.*`` can change while active; the e-stop service latches
until cleared; deactivate, shutdown and destruction send zero torque.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.timer import Timer
from std_srvs.srv import SetBool

from msg_adapters.ros_inputs import WheelReading

from ..core.types import TorqueCommand
from ..errors import WpmError
from ..pipeline import CycleOutput, Pipeline, PipelineSettings
from ..safety import GateSettings
from . import topics
from .control import CommandSink, ControlLoop, CycleObserver, watchdog_period_s
from .inputs import SensorInputs
from .outputs import CyclePublishers
from .params import (
    ParameterGuard,
    RuntimeLimits,
    SuiteParams,
    declare_parameters,
    read_parameters,
    validate,
)
from .qos import publisher_events
from .runtime import clock_s


def build_pipeline(p: SuiteParams) -> Pipeline:
    """The pipeline the parameters describe (limits applied)."""
    settings = PipelineSettings(
        strategy=p.strategy, control_rate_hz=p.control_rate_hz,
        stale_wheel_periods=p.stale_wheel_periods, stale_demand_s=p.stale_demand_s,
        gate=GateSettings(ramp_up_time_s=p.limits.ramp_up_time_s,
                          ramp_down_time_s=p.limits.ramp_down_time_s))
    pipeline = Pipeline(p.vehicle, p.terrain, settings)
    apply_limits(pipeline, p.limits)
    return pipeline


def max_frame_lag_s(p: SuiteParams) -> float:
    """How far a frame's time may trail its arrival: half the wheel staleness window, so a
    re-timed sample can never make fresh data look stale."""
    return 0.5 * p.stale_wheel_periods / p.control_rate_hz


def apply_limits(pipeline: Pipeline, limits: RuntimeLimits) -> None:
    v = pipeline.vehicle
    pipeline.gate.set_limits(np.asarray(v.min_torque_nm) * limits.torque_scale,
                             np.asarray(v.max_torque_nm) * limits.torque_scale)
    # Validated by the gate; takes effect from the next cycle.
    pipeline.gate.set_rates(limits.ramp_up_time_s, limits.ramp_down_time_s)


class WheelPowerManagerNode(LifecycleNode):
    """The composed control node.  ``sinks`` get every gated command in-process (the CAN
    bridge); ``observers`` every CycleOutput (the power monitor)."""

    publishes_estimates = True

    def __init__(self, node_name: str = "wheel_power_manager", *,
                 wheel_topic: bool | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare_parameters(self)
        self.params: SuiteParams | None = None
        self.pipeline: Pipeline | None = None
        self.control: ControlLoop | None = None
        self.inputs: SensorInputs | None = None
        self.sinks: list[CommandSink] = []
        self.observers: list[CycleObserver] = []
        self._wheel_topic = wheel_topic
        self._timer: Timer | None = None
        self._estop = (False, "")
        self._now_s = clock_s(self)
        self._guard = ParameterGuard(self._apply_limits, lambda: self.configured)
        self.add_on_set_parameters_callback(self._guard)
        self._estop_srv = self.create_service(SetBool, topics.EMERGENCY_STOP, self._estop_cb)

    # -- lifecycle ---------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            params = validate(read_parameters(self))
            pipeline = build_pipeline(params)
        except WpmError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.params, self.pipeline = params, pipeline
        self._guard.limits = params.limits
        wheel_topic = (not params.can.wheel_states_from_can if self._wheel_topic is None
                       else self._wheel_topic)
        self.inputs = SensorInputs(self, params.vehicle, on_wheels=self._on_wheels,
                                   now_s=self._now_s,
                                   ignore_unknown_joints=params.ignore_unknown_joints,
                                   max_lag_s=max_frame_lag_s(params),
                                   wheel_topic=wheel_topic)
        pubs = CyclePublishers(self._create_pub, params.vehicle, strategy=params.strategy,
                               frame_id=params.frame_id, status_rate_hz=params.status_rate_hz,
                               diagnostics_rate_hz=params.diagnostics_rate_hz,
                               node_name=self.get_name(),
                               estimates=self.publishes_estimates)
        self.control = ControlLoop(pipeline, self.inputs, pubs, now_s=self._now_s,
                                   log_error=self.get_logger().error)
        self.control.sinks = self.sinks
        self.control.observers = self.observers
        if self._estop[0]:
            self.control.set_emergency_stop(True, self._estop[1])
        self._timer = self.create_timer(watchdog_period_s(params.control_rate_hz),
                                        self.control.watchdog)
        self._configure_extra(params)
        self.get_logger().info(
            f"configured: {params.vehicle.name}, {params.vehicle.n_wheels} wheels, "
            f"strategy {params.strategy}, {params.control_rate_hz:g} Hz")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)  # activates the lifecycle publishers
        assert self.control is not None and self.inputs is not None
        self.inputs.reset()
        self.control.wheel_samples = 0
        self.control.active = True
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._go_safe("deactivated")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._go_safe("shutdown")
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._go_safe("lifecycle error")
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        # The context may be gone already (Ctrl-C): the sinks (CAN) still get the zero.
        self._go_safe("node destroyed")
        super().destroy_node()

    @property
    def configured(self) -> bool:
        """Inactive or active: configure built the control loop, cleanup/shutdown/error not
        yet torn it down (rclpy has no public current-state accessor, see runtime)."""
        return self.control is not None

    # -- helpers -----------------------------------------------------------------------------
    def _configure_extra(self, params: SuiteParams) -> None:
        """Hook for the split allocator node."""

    def _create_pub(self, msg_type: Any, topic: str, qos: QoSProfile) -> Publisher:
        pub: Publisher = self.create_lifecycle_publisher(msg_type, topic, qos,
                                                         event_callbacks=publisher_events())
        return pub

    def on_can_wheels(self, t_s: float, reading: WheelReading) -> None:
        """Wheel speeds decoded by the in-process CAN bridge (``can.wheel_states_from_can``)."""
        if self.inputs is not None and self.params is not None \
                and self.params.can.wheel_states_from_can:
            self.inputs.accept_wheels(t_s, reading)

    def _on_wheels(self, t_s: float, reading: WheelReading) -> None:
        if self.control is not None:
            self.control.on_wheels(t_s, reading)

    def _go_safe(self, reason: str) -> None:
        """Zero torque out now: on the topics when possible, always to the sinks."""
        control = self.control
        if control is None:
            return
        was_active = control.active
        control.active = False
        if not was_active:
            return
        t_s = self._safe_now()
        try:
            control.send_zero(t_s, reason=reason)
        except Exception:  # ROS may be down; the sinks must still get it
            zero = TorqueCommand(t_s=t_s, torque_nm=np.zeros(len(control.pipeline.vehicle
                                                                 .wheel_names)),
                                 safe_state=True, reasons=(reason,))
            for sink in self.sinks:
                try:
                    sink(zero)
                except Exception as exc:
                    self.get_logger().error(f"zero torque to sink failed: {exc}")

    def _safe_now(self) -> float:
        try:
            return self._now_s()
        except Exception:  # clock unusable once the context is shut down
            return float("nan")

    def _teardown(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if self.inputs is not None:
            self.inputs.destroy()
            self.inputs = None
        self.control = None
        self.pipeline = None

    def _apply_limits(self, limits: RuntimeLimits) -> None:
        if self.pipeline is not None:
            apply_limits(self.pipeline, limits)
            self.get_logger().info(f"limits changed: {limits}")

    def _estop_cb(self, request: SetBool.Request, response: SetBool.Response
                  ) -> SetBool.Response:
        active = bool(request.data)
        reason = "emergency stop (service)" if active else ""
        self._estop = (active, reason)
        if self.control is not None:
            self.control.set_emergency_stop(active, reason)
        response.success = True
        response.message = ("emergency stop latched: torque ramping to zero" if active
                            else "emergency stop cleared")
        self.get_logger().warning(response.message)
        return response

    # -- for tests and the benchmark ---------------------------------------------------------
    @property
    def last_output(self) -> CycleOutput | None:
        return self.control.last_output if self.control is not None else None
