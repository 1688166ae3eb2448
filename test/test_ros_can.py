"""The composed suite on a python-can virtual bus with the drive ECU simulator on the other
end: wheel speeds come in as drive status frames, torques go out as E2E-protected command
frames — the in-process control path — and zero torque reaches the drives on deactivate and
on shutdown, also when the ROS context is already gone."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from ros_harness import RosHarness, wait_for
from sensor_msgs.msg import JointState

from msg_adapters.can_codec import DrivelineCodec, DriveState
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.io.can_bus import CanBus, CanBusConfig
from wheel_power_manager.io.drive_sim import DriveSimulator
from wheel_power_manager.ros import topics
from wheel_power_manager.ros.composed import ComposedSuite, build_suite
from wheel_power_manager.ros.qos import sensor_qos

VEHICLE = load_vehicle("man_10t_8x8")
SPEED_RADPS = 5.0 / 0.6


@pytest.fixture
def channel() -> str:
    return f"wpm_ros_can_{os.getpid()}_{time.monotonic_ns()}"


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    h = RosHarness(isolated=True)
    yield h
    h.close()
    assert not CanBus.open_instances(), "a CAN bus was left open"


@pytest.fixture
def drives(ros: RosHarness, channel: str) -> Iterator[DriveSimulator]:
    codec = DrivelineCodec.from_yaml(None, VEHICLE.wheel_names)
    bus = CanBus(CanBusConfig(interface="virtual", channel=channel), tx_ids=codec.status_ids)
    sim = DriveSimulator(codec, bus)
    sim.set_wheel_state(np.full(8, SPEED_RADPS))
    sim.start()
    yield sim
    sim.stop()
    bus.shutdown()


def start_suite(ros: RosHarness, channel: str, **overrides: Any) -> ComposedSuite:
    params = {"can.enabled": True, "can.interface": "virtual", "can.channel": channel,
              "can.wheel_states_from_can": True, **overrides}
    suite = build_suite(context=ros.context,
                        parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    assert suite.can_bridge is not None
    ros.add(*suite.nodes)
    assert ros.run(suite.start)
    return suite


def drive_until_torque(probe: Any, drives: DriveSimulator, accel_mps2: float,
                       timeout_s: float = 4.0) -> bool:
    """Demand and rising wheel speeds until the drives apply torque (a loaded machine may
    trip the gate on a late CAN sample now and then; it recovers)."""
    t0 = time.perf_counter()
    speed0 = SPEED_RADPS
    while time.perf_counter() - t0 < timeout_s:
        probe.accel(accel_mps2)
        for _ in range(20):
            t = time.perf_counter() - t0
            drives.set_wheel_state(np.full(8, speed0 + accel_mps2 / 0.6 * t))
            time.sleep(0.005)
        if time.perf_counter() - t0 > 0.5 and \
                np.max(drives.applied_torque_nm(drives.now_s())) > 100.0:
            return True
    return False


def test_wheel_speeds_from_can_and_torques_to_the_drives(ros: RosHarness, channel: str,
                                                         drives: DriveSimulator) -> None:
    suite = start_suite(ros, channel)
    probe = ros.probe(VEHICLE.joint_names)
    probe.subscribe(JointState, topics.WHEEL_STATES, sensor_qos())
    assert wait_for(lambda: probe.accel_pub.get_subscription_count() >= 1, 20.0)
    manager = suite.manager
    sent: list[np.ndarray] = []
    manager.sinks.append(lambda cmd: sent.append(cmd.torque_nm.copy()))
    assert drive_until_torque(probe, drives, 0.5), "the drives never got torque"
    applied = drives.applied_torque_nm(drives.now_s())
    recent = sent[-5:]
    assert np.max(applied) > 100.0, applied
    # What the drives apply is one of the last commands of the gate, to the DBC resolution
    # (0.5 N·m): the CAN side is the in-process command path.
    assert min(np.max(np.abs(applied - c)) for c in recent) <= 0.25 + 1e-9, (applied,
                                                                              recent)
    assert all(s == DriveState.ACTIVE for s in drives.wheel_states(drives.now_s()))
    assert drives.stats.rejected == 0 and drives.stats.accepted > 20
    bridge = suite.can_bridge
    assert bridge is not None and bridge.readings > 10
    # The CAN wheel speeds are republished on wheel_states for observers.
    assert wait_for(lambda: len(probe.rec.other[topics.WHEEL_STATES]) > 5, 2.0)
    # Deactivate: zero torque, enable cleared, straight away.
    ros.run(manager.trigger_deactivate)
    ros.run(bridge.trigger_deactivate)
    assert wait_for(lambda: not np.any(drives.applied_torque_nm(drives.now_s())), 0.5)
    assert all(s == DriveState.READY for s in drives.wheel_states(drives.now_s()))


def test_zero_torque_on_can_when_ros_is_already_down(ros: RosHarness, channel: str,
                                                     drives: DriveSimulator) -> None:
    suite = start_suite(ros, channel)
    probe = ros.probe(VEHICLE.joint_names)
    assert wait_for(lambda: probe.accel_pub.get_subscription_count() >= 1, 20.0)
    assert drive_until_torque(probe, drives, 0.8), "the drives never got torque"
    # Ctrl-C order: the context goes first, then the nodes are destroyed.
    ros.executor.shutdown(timeout_sec=2.0)
    rclpy.try_shutdown(context=ros.context)
    for node in suite.nodes:
        node.destroy_node()
    ros.nodes = [n for n in ros.nodes if n not in suite.nodes]
    assert not np.any(drives.applied_torque_nm(drives.now_s())), "torque left on the drives"
    assert all(s == DriveState.READY for s in drives.wheel_states(drives.now_s()))


def test_bridge_zeroes_the_drives_when_commands_stop(ros: RosHarness, channel: str,
                                                     drives: DriveSimulator) -> None:
    suite = start_suite(ros, channel)
    probe = ros.probe(VEHICLE.joint_names)
    assert wait_for(lambda: probe.accel_pub.get_subscription_count() >= 1, 20.0)
    assert drive_until_torque(probe, drives, 0.8), "the drives never got torque"
    # The control node stops (deactivated without its zero reaching the bridge): the
    # bridge's own watchdog must clear the torque within can.command_timeout_s.
    suite.manager.sinks.clear()
    t_stop = time.perf_counter()
    ros.run(suite.manager.trigger_deactivate)
    assert wait_for(lambda: not np.any(drives.applied_torque_nm(drives.now_s())), 1.0)
    assert time.perf_counter() - t_stop < 0.1 + 0.05 + 0.2
    assert any("command_timeout" in st.message or "no torque command" in st.message
               for st in probe.statuses("can_bridge: can_bus")) or wait_for(
        lambda: any("no torque command" in st.message
                    for st in probe.statuses("can_bridge: can_bus")), 1.0)
