"""Test harness for the ROS tests: a private rclpy context on a per-session DDS domain, an
executor spinning in a thread, a probe node that publishes inputs and records outputs.

The domain id comes from the pid, so concurrent test sessions on one machine usually do not
hear each other; subprocess nodes get it through ROS_DOMAIN_ID.  A domain id is no isolation
guarantee (1 + pid % 200 collides, and a killed process's participant stays in the graph for
Fast DDS's 20 s lease), so tests that need no other process run their harness ``isolated``:
discovery limited to this process.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, WrenchStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from wheel_power_manager.ros import topics
from wheel_power_manager.ros.executor import ControlExecutor
from wheel_power_manager.ros.qos import command_qos, demand_qos, diagnostics_qos, sensor_qos
from wheel_power_manager.ros.runtime import freeze_heap

#: Fast DDS domain ids must stay below 233; 1..200 from the pid
DOMAIN_ID = 1 + os.getpid() % 200


def ros_env() -> dict[str, str]:
    """Environment for a subprocess node on this session's domain."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "1")
    return env


@dataclass
class Recorded:
    """Messages a probe received, with their arrival times (perf_counter s)."""

    commands: list[tuple[float, np.ndarray]] = field(default_factory=list)
    wheel_commands: list[tuple[float, JointState]] = field(default_factory=list)
    diagnostics: list[tuple[float, DiagnosticArray]] = field(default_factory=list)
    other: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)


class Probe:
    """The test's node: publishes wheel states and demands, records commands and
    /diagnostics."""

    def __init__(self, node: Node, joint_names: tuple[str, ...]) -> None:
        self.node = node
        self.joint_names = list(joint_names)
        self.rec = Recorded()
        self._lock = threading.Lock()
        self._clients: dict[str, Any] = {}
        self.wheel_pub = node.create_publisher(JointState, topics.WHEEL_STATES, sensor_qos())
        self.accel_pub = node.create_publisher(AccelStamped, topics.ACCEL_DEMAND, demand_qos())
        self.wrench_pub = node.create_publisher(WrenchStamped, topics.WRENCH_DEMAND,
                                                demand_qos())
        node.create_subscription(Float64MultiArray, topics.TORQUE_COMMANDS, self._cmd_cb,
                                 command_qos())
        node.create_subscription(JointState, topics.WHEEL_COMMANDS, self._wcmd_cb,
                                 command_qos())
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._diag_cb,
                                 diagnostics_qos())

    def subscribe(self, msg_type: Any, topic: str, qos: Any) -> None:
        self.rec.other.setdefault(topic, [])

        def cb(msg: Any) -> None:
            with self._lock:
                self.rec.other[topic].append((time.perf_counter(), msg))

        self.node.create_subscription(msg_type, topic, cb, qos)

    def _cmd_cb(self, msg: Float64MultiArray) -> None:
        with self._lock:
            self.rec.commands.append((time.perf_counter(), np.array(msg.data, dtype=float)))

    def _wcmd_cb(self, msg: JointState) -> None:
        with self._lock:
            self.rec.wheel_commands.append((time.perf_counter(), msg))

    def _diag_cb(self, msg: DiagnosticArray) -> None:
        with self._lock:
            self.rec.diagnostics.append((time.perf_counter(), msg))

    def clear(self) -> None:
        with self._lock:
            self.rec = Recorded(other={k: [] for k in self.rec.other})

    def commands(self) -> list[tuple[float, np.ndarray]]:
        with self._lock:
            return list(self.rec.commands)

    def diagnostics(self) -> list[tuple[float, DiagnosticArray]]:
        with self._lock:
            return list(self.rec.diagnostics)

    def statuses(self, name_part: str) -> list[Any]:
        """Every DiagnosticStatus received whose name contains ``name_part``."""
        return [st for _, arr in self.diagnostics() for st in arr.status
                if name_part in st.name]

    # -- services ----------------------------------------------------------------------------
    def client(self, srv_type: Any, name: str) -> Any:
        """One client per probe and service: a fresh client must be matched by DDS discovery
        again, which on a busy 2-core machine has taken more than 5 s."""
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        client = self._clients[name]
        assert client.wait_for_service(timeout_sec=20.0), f"service {name} not available"
        return client

    def call(self, srv_type: Any, name: str, request: Any, timeout_s: float = 5.0) -> Any:
        fut = self.client(srv_type, name).call_async(request)
        assert wait_for(fut.done, timeout_s), f"no response from {name}"
        return fut.result()

    def lifecycle_state(self, node: str) -> str:
        """The node's state label through its public ``get_state`` service."""
        return str(self.call(GetState, f"{node}/get_state", GetState.Request())
                   .current_state.label)

    def change_state(self, node: str, transition: int) -> bool:
        req = ChangeState.Request(transition=Transition(id=transition))
        return bool(self.call(ChangeState, f"{node}/change_state", req).success)

    # -- inputs ------------------------------------------------------------------------------
    def wheels(self, speed_radps: Any, *, names: list[str] | None = None,
               effort: Any = None, stamp_s: float | None = None) -> None:
        msg = JointState()
        msg.name = names if names is not None else self.joint_names
        n = len(msg.name)
        speeds = np.broadcast_to(np.asarray(speed_radps, dtype=float), (n,)) \
            if np.ndim(speed_radps) == 0 else np.asarray(speed_radps, dtype=float)
        msg.velocity = [float(x) for x in speeds]
        if effort is not None:
            msg.effort = [float(x) for x in effort]
        if stamp_s is None:
            msg.header.stamp = self.node.get_clock().now().to_msg()
        else:
            msg.header.stamp.sec = int(stamp_s)
            msg.header.stamp.nanosec = int((stamp_s % 1.0) * 1e9)
        self.wheel_pub.publish(msg)

    def accel(self, ax_mps2: float, yaw_radps2: float = 0.0) -> None:
        msg = AccelStamped()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.accel.linear.x = float(ax_mps2)
        msg.accel.angular.z = float(yaw_radps2)
        self.accel_pub.publish(msg)

    def wrench(self, force_n: float, moment_nm: float = 0.0) -> None:
        msg = WrenchStamped()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.wrench.force.x = float(force_n)
        msg.wrench.torque.z = float(moment_nm)
        self.wrench_pub.publish(msg)


class RosHarness:
    """A context, an executor in a thread, and helpers to run code on the executor.

    ``isolated``: the context discovers no participant of another process
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF``, read by rcl at init), so nodes of the same name
    elsewhere on the domain cannot answer or hide this test's services.  Why that matters:
    rmw_fastrtps reports a service available only when the numbers of request readers and
    reply writers on its topics, counted over the whole domain, are equal; one foreign
    ``wheel_power_manager`` whose endpoints are half withdrawn (killed while shutting down)
    keeps them unequal until its participant lease (20 s) expires.  Use it for every test
    whose nodes all live in this process.
    """

    def __init__(self, isolated: bool = False) -> None:
        self.context = rclpy.Context()
        with _discovery_range("OFF" if isolated else None):
            rclpy.init(context=self.context, domain_id=DOMAIN_ID)
        # the executor the executables spin (runtime.spin_until_shutdown)
        self.executor = ControlExecutor(context=self.context)
        self.nodes: list[Node] = []
        self._thread = threading.Thread(target=self._spin, name="ros-test-executor",
                                        daemon=True)
        # A full collection of the test process's heap (250 000 objects after a few test
        # modules, ~110 ms) would stop the probe's thread long enough for best-effort samples
        # to overflow its queue; the nodes' processes do the same (runtime.freeze_heap).
        freeze_heap()
        self._thread.start()

    def _spin(self) -> None:
        # The context may shut down under the executor at the end of a test.
        with contextlib.suppress(Exception):
            self.executor.spin()

    def add(self, *nodes: Node) -> None:
        for n in nodes:
            self.executor.add_node(n)
            self.nodes.append(n)

    def probe(self, joint_names: tuple[str, ...], name: str = "probe") -> Probe:
        node = rclpy.create_node(name, context=self.context)
        self.add(node)
        return Probe(node, joint_names)

    def run(self, fn: Callable[[], Any], timeout_s: float = 10.0) -> Any:
        """Run ``fn`` on the executor thread (no race with callbacks) and return its value."""
        done = threading.Event()
        box: dict[str, Any] = {}

        def task() -> None:
            try:
                box["value"] = fn()
            except BaseException as exc:  # re-raised in the caller
                box["error"] = exc
            finally:
                done.set()

        self.executor.create_task(task)
        self.executor.wake()
        if not done.wait(timeout_s):
            raise TimeoutError("executor task did not run")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self._thread.join(timeout=5.0)
        for n in self.nodes:
            n.destroy_node()
        self.nodes = []
        rclpy.try_shutdown(context=self.context)


@contextlib.contextmanager
def _discovery_range(value: str | None) -> Iterator[None]:
    """ROS_AUTOMATIC_DISCOVERY_RANGE set to ``value`` for one rclpy.init (None: unchanged);
    restored afterwards so subprocesses started later are not affected."""
    if value is None:
        yield
        return
    key = "ROS_AUTOMATIC_DISCOVERY_RANGE"
    old = os.environ.get(key)
    os.environ[key] = value
    try:
        yield
    finally:
        if old is None:
            del os.environ[key]
        else:
            os.environ[key] = old


def wait_for(pred: Callable[[], bool], timeout_s: float = 5.0, period_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period_s)
    return pred()


def drive(probe: Probe, duration_s: float, speed_radps: float | np.ndarray,
          accel_mps2: float | None = None, rate_hz: float = 100.0,
          demand_every: int = 10, radius_m: float = 0.6) -> float:
    """Publish wheel states at ``rate_hz`` (and the demand every ``demand_every`` samples).

    The wheel speeds rise as the demanded acceleration says (ω = (v0 + a t) / r), so the
    inputs are consistent with the commanded torque (the estimator flags a wheel speed that
    stays frozen while the torque accelerates the vehicle).  Returns the last speed, rad/s.
    """
    period = 1.0 / rate_hz
    t0 = t_next = time.perf_counter()
    i = 0
    end = t_next + duration_s
    speed = np.asarray(speed_radps, dtype=float)
    ramp = (accel_mps2 or 0.0) / radius_m
    while time.perf_counter() < end:
        if accel_mps2 is not None and i % demand_every == 0:
            probe.accel(accel_mps2)
        speed = np.asarray(speed_radps, dtype=float) + ramp * (time.perf_counter() - t0)
        probe.wheels(speed)
        i += 1
        t_next += period
        time.sleep(max(0.0, t_next - time.perf_counter()))
    return float(np.max(speed))
