"""Process plumbing shared by the node entry points: the clock in seconds, lifecycle
autostart, and the spin/shutdown pattern (zero torque on the way down is each node's
``destroy_node``)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from lifecycle_msgs.msg import State
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.utilities import try_shutdown


def clock_s(node: Node) -> Callable[[], float]:
    """The node's clock (honours use_sim_time) as a float-seconds function."""
    clock = node.get_clock()

    def now_s() -> float:
        return clock.now().nanoseconds * 1e-9

    return now_s


def lifecycle_state(node: LifecycleNode) -> str:
    """'unconfigured', 'inactive', 'active', 'finalized' (or a transition state)."""
    return str(node._state_machine.current_state[1])


def is_configured(node: LifecycleNode) -> bool:
    return lifecycle_state(node) in ("inactive", "active", "activating", "deactivating")


def autostart(node: LifecycleNode) -> bool:
    """Configure and activate; False (and the node left where it failed) on failure."""
    if node._state_machine.current_state[0] == State.PRIMARY_STATE_UNCONFIGURED \
            and node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        return False
    return bool(node.trigger_activate() == TransitionCallbackReturn.SUCCESS)


def spin_until_shutdown(nodes: Sequence[Node], start: Callable[[], bool] | None = None,
                        ) -> int:
    """Spin ``nodes`` (created after ``rclpy.init``) on one executor until Ctrl-C or an
    external shutdown, then destroy them — their ``destroy_node`` sends the last zero torque,
    on CAN directly when the context is already gone — and shut rclpy down.  ``start`` runs
    first (lifecycle autostart); it returning False ends the process with exit code 1."""
    executor = SingleThreadedExecutor()
    for node in nodes:
        executor.add_node(node)
    rc = 0
    try:
        if start is not None and not start():
            rc = 1
        else:
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:  # in order: the control node zeroes the CAN side before it closes
            node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        try_shutdown()
    return rc
