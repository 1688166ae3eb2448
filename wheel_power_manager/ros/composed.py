"""The composed suite: one process, one executor — the default deployment on a vehicle.

Nodes: ``wheel_power_manager`` (estimator + allocator + safety gate through the Pipeline),
``can_bridge`` (when ``can.enabled``) and ``power_monitor``.  The control path has no DDS
hop: the control node hands every gated command to the CAN bridge in-process, the CAN bridge
hands decoded wheel speeds back in-process, and the monitor gets every CycleOutput by a
direct call.  Topics still carry everything for observers and recorders.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.utilities import try_shutdown

from ..errors import WpmError
from .can_bridge_node import CanBridgeNode
from .manager_node import WheelPowerManagerNode
from .power_monitor_node import PowerMonitorNode
from .runtime import autostart, spin_until_shutdown


@dataclass
class ComposedSuite:
    """The nodes of the composed process, wired in-process."""

    manager: WheelPowerManagerNode
    monitor: PowerMonitorNode
    can_bridge: CanBridgeNode | None = None
    extra: list[Node] = field(default_factory=list)

    @property
    def nodes(self) -> list[Node]:
        out: list[Node] = [self.manager, self.monitor]
        if self.can_bridge is not None:
            out.append(self.can_bridge)
        return out + self.extra

    def start(self) -> bool:
        """Lifecycle autostart (when the ``autostart`` parameter is true): the CAN bridge
        first, so the first command has somewhere to go."""
        if not bool(self.manager.get_parameter("autostart").value):
            return True
        if self.can_bridge is not None and not autostart(self.can_bridge):
            return False
        return autostart(self.manager)


def build_suite(*, context: Any = None, namespace: str = "",
                parameter_overrides: list[Any] | None = None,
                cli_args: list[str] | None = None) -> ComposedSuite:
    """Create and wire the composed nodes (rclpy must be initialised on ``context``)."""
    kw: dict[str, Any] = {"namespace": namespace}
    if context is not None:
        kw["context"] = context
    if parameter_overrides is not None:
        kw["parameter_overrides"] = parameter_overrides
    if cli_args is not None:
        kw["cli_args"] = cli_args
    manager = WheelPowerManagerNode(**kw)
    monitor = PowerMonitorNode(in_process=True, **kw)
    manager.observers.append(monitor.on_cycle)
    bridge: CanBridgeNode | None = None
    if bool(manager.get_parameter("can.enabled").value):
        bridge = CanBridgeNode(in_process=True, **kw)
        manager.sinks.append(bridge.send_command)
        bridge.wheel_consumers.append(manager.on_can_wheels)
    return ComposedSuite(manager=manager, monitor=monitor, can_bridge=bridge)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args if args is not None else sys.argv)
    try:
        suite = build_suite()
    except WpmError as exc:
        print(f"wheel_power_manager: {exc}", file=sys.stderr)
        try_shutdown()
        return 1
    return spin_until_shutdown(suite.nodes, suite.start)


if __name__ == "__main__":
    sys.exit(main())
