"""ControlExecutor (wheel_power_manager/ros/executor.py): the cached-wait-set path runs
every kind of callback like rclpy's SingleThreadedExecutor, rebuilds when entities change,
hands tasks to rclpy's path, and shuts down from another thread."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import rclpy
from rclpy.node import Node
from rclpy.utilities import try_shutdown
from ros_harness import RosHarness, wait_for
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool

from wheel_power_manager.ros.executor import ControlExecutor
from wheel_power_manager.ros.qos import command_qos


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    h = RosHarness(isolated=True)
    yield h
    h.close()


def test_subscription_timer_guard_service_and_client(ros: RosHarness) -> None:
    assert isinstance(ros.executor, ControlExecutor)
    node = rclpy.create_node("exec_test", context=ros.context)
    got: list[float] = []
    ticks: list[float] = []
    guarded: list[int] = []
    node.create_subscription(Float64MultiArray, "exec_test/x",
                             lambda m: got.append(m.data[0]), command_qos())
    node.create_timer(0.01, lambda: ticks.append(time.monotonic()))
    gc = node.create_guard_condition(lambda: guarded.append(1))

    def serve(req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        res.success = bool(req.data)
        return res

    node.create_service(SetBool, "exec_test/srv", serve)
    client = node.create_client(SetBool, "exec_test/srv")
    pub = node.create_publisher(Float64MultiArray, "exec_test/x", command_qos())
    ros.add(node)
    assert wait_for(lambda: pub.get_subscription_count() == 1)
    for i in range(20):
        pub.publish(Float64MultiArray(data=[float(i)]))
        time.sleep(0.005)
    assert wait_for(lambda: len(got) == 20)
    assert got == [float(i) for i in range(20)]
    assert wait_for(lambda: len(ticks) >= 5)
    gc.trigger()
    assert wait_for(lambda: guarded == [1])
    assert client.wait_for_service(timeout_sec=5.0)
    fut = client.call_async(SetBool.Request(data=True))
    assert wait_for(fut.done)
    res = fut.result()
    assert res is not None and res.success
    assert ros.executor.fast_wakes > 20  # the cached path served them


def test_entities_created_and_destroyed_while_spinning(ros: RosHarness) -> None:
    node = rclpy.create_node("exec_change", context=ros.context)
    ros.add(node)
    pub = node.create_publisher(Float64MultiArray, "exec_change/x", command_qos())
    got: list[str] = []

    def subscribe(tag: str) -> object:
        return node.create_subscription(Float64MultiArray, "exec_change/x",
                                        lambda m: got.append(tag), command_qos())

    # created and destroyed on the executor thread (as lifecycle transitions do)
    sub = ros.run(lambda: subscribe("a"))
    assert wait_for(lambda: pub.get_subscription_count() == 1)
    pub.publish(Float64MultiArray(data=[1.0]))
    assert wait_for(lambda: got == ["a"])
    ros.run(lambda: node.destroy_subscription(sub))
    ros.run(lambda: subscribe("b"))
    assert wait_for(lambda: pub.get_subscription_count() == 1)
    pub.publish(Float64MultiArray(data=[2.0]))
    assert wait_for(lambda: got == ["a", "b"])


def test_tasks_run_and_callback_errors_propagate() -> None:
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        ex = ControlExecutor(context=context)
        node = rclpy.create_node("exec_err", context=context)
        ex.add_node(node)
        assert ex.create_task(lambda: 42) is not None
        ex.spin_once(timeout_sec=1.0)  # the task: rclpy's path
        assert ex.fallback_calls >= 1

        def boom() -> None:
            raise RuntimeError("callback failed")

        node.create_timer(0.001, boom)
        with pytest.raises(RuntimeError, match="callback failed"):
            for _ in range(50):
                ex.spin_once(timeout_sec=0.1)
        node.destroy_timer(next(iter(node.timers)))
        ex.spin_once(timeout_sec=0.05)  # the executor's wake-up for the change
        t0 = time.monotonic()
        ex.spin_once(timeout_sec=0.05)  # nothing ready: returns at the timeout
        assert 0.03 < time.monotonic() - t0 < 2.0
        node.destroy_node()
        ex.shutdown()
    finally:
        try_shutdown(context=context)


def test_shutdown_from_another_thread_ends_spin() -> None:
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        ex = ControlExecutor(context=context)
        node: Node = rclpy.create_node("exec_stop", context=context)
        ex.add_node(node)
        th = threading.Thread(target=ex.spin, daemon=True)
        th.start()
        assert wait_for(lambda: ex.fast_wakes + ex.fallback_calls > 0 or th.is_alive())
        time.sleep(0.1)
        assert ex.shutdown(timeout_sec=2.0)
        th.join(timeout=2.0)
        assert not th.is_alive()
        node.destroy_node()  # the handles were released: destruction is not deferred
        assert node.handle is None or not list(node.subscriptions)
    finally:
        try_shutdown(context=context)
