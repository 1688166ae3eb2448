"""The control loop a pipeline-running node wraps: an accepted wheel sample (or the
watchdog) → ``Pipeline.step`` → the gated command to the topics and to every in-process
sink (the CAN side) → status, diagnostics, observers (the power monitor).

Event-driven on wheel states, so the latency from input arrival to command is one pipeline
step; the watchdog steps with no new data when wheel states stop, so the safety gate's
staleness ramp runs on time even when nothing arrives.  The watchdog is a slow timer
(:func:`watchdog_period_s`: two control periods, at least 10 ms) and steps only when no
cycle ran for a control period: while samples flow it costs a short callback at most 100
times a second, not an executor wake-up per cycle (at 500 Hz a wake-up costs about as much
CPU as the cycle).  It is not restarted per sample: ``rcl_timer_reset`` triggers the
timer's guard condition, which wakes the executor once more for nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from msg_adapters.ros_inputs import WheelReading

from ..core.types import SensorFrame, TorqueCommand
from ..diagnostics import ERROR, OK, STALE, Diagnostic
from ..pipeline import CycleOutput, Pipeline
from .inputs import SensorInputs
from .outputs import CyclePublishers

CommandSink = Callable[[TorqueCommand], None]
CycleObserver = Callable[[CycleOutput], None]

#: the watchdog timer's period: this many control periods, and at least WATCHDOG_MIN_S
WATCHDOG_PERIODS = 2.0
WATCHDOG_MIN_S = 0.01


def watchdog_period_s(control_rate_hz: float) -> float:
    return max(WATCHDOG_PERIODS / control_rate_hz, WATCHDOG_MIN_S)


@dataclass
class LatencyProbe:
    """Input-arrival → command-out times (s, perf_counter), kept for the benchmark."""

    enabled: bool = False
    samples_s: list[float] = field(default_factory=list)
    #: Pipeline.step alone in the same cycles (the rest is the ROS layer)
    step_s: list[float] = field(default_factory=list)

    def add(self, t0: float) -> None:
        if self.enabled:
            self.samples_s.append(time.perf_counter() - t0)


class ControlLoop:
    def __init__(self, pipeline: Pipeline, inputs: SensorInputs, publishers: CyclePublishers,
                 *, now_s: Callable[[], float], log_error: Callable[[str], None]) -> None:
        self.pipeline = pipeline
        self.inputs = inputs
        self.publishers = publishers
        self.now_s = now_s
        self.log_error = log_error
        self.sinks: list[CommandSink] = []
        self.observers: list[CycleObserver] = []
        self.active = False
        self.latency = LatencyProbe()
        self.last_output: CycleOutput | None = None
        self.last_command: TorqueCommand | None = None
        self.cycles = 0
        #: accepted wheel samples since activation
        self.wheel_samples = 0
        self._last_step_s = -np.inf
        self._t_in: float | None = None
        self._estop_reason = ""
        self._fault = ""

    @property
    def period_s(self) -> float:
        return self.pipeline.period_s

    # -- entry points ------------------------------------------------------------------------
    def on_wheels(self, t_s: float, reading: WheelReading) -> None:
        if not self.active:
            return
        self.wheel_samples += 1
        self._t_in = time.perf_counter()
        self.step(t_s, self.inputs.frame(t_s, reading))
        self._t_in = None

    def watchdog(self) -> None:
        """Timer callback (:func:`watchdog_period_s`): step without data when no cycle ran
        for a control period, so the gate sees the staleness and ramps."""
        if not self.active:
            return
        t_s = self.now_s()
        if t_s - self._last_step_s < self.period_s:
            return
        # Before the first wheel state the pipeline runs on its prior and its gate holds zero
        # ("wheel states stale"): every command, even this one, comes from the pipeline.
        self.step(t_s, None)

    def step(self, t_s: float, frame: SensorFrame | None) -> None:
        self._last_step_s = t_s
        demand = self.inputs.take_demand()
        try:
            t0 = time.perf_counter()
            out = self.pipeline.step(t_s, frame, demand)
            if self.latency.enabled and self._t_in is not None:
                self.latency.step_s.append(time.perf_counter() - t0)
        except Exception as exc:  # the loop must survive and go safe
            self._fault = f"pipeline step failed: {type(exc).__name__}: {exc}"
            self.log_error(self._fault)
            self.send_zero(t_s, reason=self._fault)
            return
        self._fault = ""
        self.cycles += 1
        self.last_output = out
        self._send(out.command)
        self.publishers.publish_status(out)
        self.publish_diagnostics(t_s, out)
        for observer in self.observers:
            observer(out)

    # -- outputs -----------------------------------------------------------------------------
    def _send(self, cmd: TorqueCommand) -> None:
        self.last_command = cmd
        self.publishers.commands.publish(cmd)
        for sink in self.sinks:
            try:
                sink(cmd)
            except Exception as exc:  # a CAN error must not stop the topics
                self._fault = f"command sink failed: {exc}"
                self.log_error(self._fault)
        if self._t_in is not None:
            # input arrival → command on the topics and the CAN side; status comes after
            self.latency.add(self._t_in)
            self._t_in = None

    def send_zero(self, t_s: float, reason: str = "zero torque") -> None:
        """Zero torque to the topics and sinks now, and restart the gate's ramp from zero."""
        cmd = TorqueCommand(t_s=t_s, torque_nm=np.zeros(self.pipeline.vehicle.n_wheels),
                            safe_state=True, reasons=(reason,))
        self._send(cmd)
        self.pipeline.gate.reset()

    def extra_diagnostics(self) -> list[Diagnostic]:
        out = []
        if self.active and self.wheel_samples == 0:
            out.append(Diagnostic("safety_gate", STALE, "no wheel states yet"))
        out += [Diagnostic("emergency_stop", ERROR if self.pipeline.gate.emergency_stop else OK,
                          self._estop_reason if self.pipeline.gate.emergency_stop
                          else "not latched")]
        if self._fault:
            out.append(Diagnostic("control_loop", ERROR, self._fault))
        return out

    def publish_diagnostics(self, t_s: float, out: CycleOutput | None = None,
                            force: bool = False) -> None:
        pub = self.publishers.diagnostics
        extra = self.extra_diagnostics()
        if force or self.inputs.has_recent_rejections() or pub.rate.due(t_s):
            inputs = self.inputs.diagnostics()
        else:
            # Most cycles publish nothing: only the levels are compared (the pipeline's
            # messages are formatted when read), and a message goes out if one changed.
            levels = [*(out.diagnostic_levels if out is not None else ()),
                      *((d.name, int(d.level)) for d in extra)]
            if not pub.due(t_s, levels):
                return
            inputs = []
        diags = [*(out.diagnostics if out is not None else ()), *inputs, *extra]
        pub.publish(t_s, diags, force=True)

    # -- e-stop ------------------------------------------------------------------------------
    def set_emergency_stop(self, active: bool, reason: str) -> None:
        self._estop_reason = reason if active else ""
        self.pipeline.set_emergency_stop(active, reason)
        t_s = self.now_s()
        if self.active:
            self.step(t_s, None)  # the ramp starts now, not at the next sample
        self.publish_diagnostics(t_s, force=True)
