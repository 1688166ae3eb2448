"""Process plumbing shared by the node entry points: the clock in seconds, lifecycle
autostart, and the spin/shutdown pattern (zero torque on the way down is each node's
``destroy_node``)."""

from __future__ import annotations

import gc
import os
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.utilities import try_shutdown

from .executor import ControlExecutor


def clock_s(node: Node) -> Callable[[], float]:
    """The node's clock (honours use_sim_time) as a float-seconds function."""
    clock = node.get_clock()

    def now_s() -> float:
        return clock.now().nanoseconds * 1e-9

    return now_s


class ManagedNode(Protocol):
    """A lifecycle node of this suite.  ``configured``: it holds the objects its configure
    built (inactive or active), which it knows from its own transition callbacks.

    Why not ask rclpy: rclpy 7.1.6 (Jazzy) has no public accessor for a LifecycleNode's
    current state.  ``LifecycleNodeMixin`` keeps the state machine in ``_state_machine``
    (private, read by rclpy's own ``trigger_shutdown``); the public surface is
    ``trigger_<transition>()`` (returns the callback's result, not the new state), the
    ``on_<transition>`` hooks, managed entities and the ``<node>/get_state`` service — which
    a node cannot call on itself from its single-threaded executor without deadlocking.
    (rclcpp has ``get_current_state()``; rclpy has no equivalent.)  Tests read the state
    through the public ``get_state`` service like ``ros2 lifecycle get`` does.
    """

    @property
    def configured(self) -> bool: ...

    def trigger_configure(self) -> Any: ...

    def trigger_activate(self) -> Any: ...


def autostart(node: ManagedNode) -> bool:
    """Configure (unless configured already) and activate; False (and the node left where it
    failed) on failure."""
    if not node.configured and node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        return False
    return bool(node.trigger_activate() == TransitionCallbackReturn.SUCCESS)


def freeze_heap() -> None:
    """Exclude everything alive now from the cyclic garbage collector's future passes.

    After start-up a node process holds ~180 000 long-lived objects (numba, rclpy, the
    typestores); a full collection walks them all, ~60 ms here, and can start in any cycle:
    a stall of several control periods that trips the stale-input checks downstream.  What
    a cycle allocates is freed by reference counting, so later collections only walk the
    objects made after this call."""
    gc.collect()
    gc.freeze()


def make_executor(context: Context | None = None) -> Executor:
    """The suite's executor: a :class:`ControlExecutor`, or rclpy's own
    SingleThreadedExecutor when ``WPM_EXECUTOR=rclpy`` is in the environment (ControlExecutor
    leans on rclpy 7.1's executor internals; this is the way out should an rclpy update
    change them)."""
    if os.environ.get("WPM_EXECUTOR") == "rclpy":
        return SingleThreadedExecutor(context=context)
    return ControlExecutor(context=context)


def spin_until_shutdown(nodes: Sequence[Node], start: Callable[[], bool] | None = None,
                        ) -> int:
    """Spin ``nodes`` (created after ``rclpy.init``) on one :class:`ControlExecutor` until
    Ctrl-C or an external shutdown, then destroy them — their ``destroy_node`` sends the
    last zero torque, on CAN directly when the context is already gone — and shut rclpy
    down.  ``start`` runs first (lifecycle autostart); it returning False ends the process
    with exit code 1.  The executor is :func:`make_executor`'s."""
    executor = make_executor()
    for node in nodes:
        executor.add_node(node)
    rc = 0
    try:
        if start is not None and not start():
            rc = 1
        else:
            freeze_heap()
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:  # in order: the control node zeroes the CAN side before it closes
            node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        try_shutdown()
    return rc
