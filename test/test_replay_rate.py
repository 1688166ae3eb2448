"""``--rate``: the bag played on real DDS topics with /clock; the real composed suite,
started with use_sim_time, processes it as live and its outputs are recorded."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from replay_helpers import DB3, REPO, decode_topic, topic_counts
from ros_harness import RosHarness, ros_env, wait_for
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from wheel_power_manager.io.bag_reader import BagReader
from wheel_power_manager.ros import topics
from wheel_power_manager.ros.bringup import BringupSpec, start, stop
from wheel_power_manager.ros.qos import sensor_qos


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    h = RosHarness()
    yield h
    h.close()


def test_rate_playback_drives_a_running_suite_on_sim_time(ros: RosHarness,
                                                          tmp_path: Path) -> None:
    node = rclpy.create_node("clock_probe", context=ros.context)
    lock = threading.Lock()
    clocks: list[tuple[float, int]] = []
    wheels: list[int] = []

    def on_clock(m: Clock) -> None:
        with lock:
            clocks.append((time.monotonic(), m.clock.sec * 10**9 + m.clock.nanosec))

    def on_wheels(m: JointState) -> None:
        with lock:
            wheels.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)

    node.create_subscription(Clock, "/clock", on_clock, 100)
    node.create_subscription(JointState, topics.WHEEL_STATES, on_wheels, sensor_qos())
    ros.add(node)
    # the player waits 3 s before its first message: the suite's publishers exist before it
    # has finished configuring and activating on a loaded machine, and every command comes
    # from a wheel sample (no watchdog cycles while samples flow)
    suite = start(BringupSpec(mode="composed", overrides=("use_sim_time:=true",)),
                  env=ros_env())
    try:
        assert wait_for(lambda: node.count_publishers(topics.TORQUE_COMMANDS) >= 1, 20.0), \
            "suite did not come up"
        out = tmp_path / "rate"
        rate = 2.0
        proc = subprocess.run(
            [sys.executable, "-m", "wheel_power_manager.cli", "replay", str(DB3), "--rate",
             str(rate), "--start", "1", "--duration", "1.5", "--delay", "3.0", "--out",
             str(out)],
            cwd=REPO, env=ros_env(), capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert "published /wheel_states: 150" in proc.stdout
    finally:
        codes = stop(suite)
    assert codes == [0], codes
    with BagReader([DB3]) as r:
        t0 = r.start_ns + 1_000_000_000
    with lock:
        clock_ns = [c for _, c in clocks]
        clock_wall = [w for w, _ in clocks]
        got_wheels = list(wheels)
    # /clock: monotonic bag time across the played window, paced (not dumped at once)
    assert clock_ns == sorted(clock_ns) and len(clock_ns) > 100
    assert clock_ns[0] >= t0 and clock_ns[-1] >= t0 + 1_400_000_000
    played = [(w, c) for w, c in clocks if c <= t0 + 1_500_000_000]
    assert played[-1][0] - played[0][0] > 0.6 * 1.5 / rate
    assert max(clock_wall) - min(clock_wall) < 30.0
    assert len(got_wheels) >= 140  # best-effort sensor QoS: nearly all of 150 on loopback
    # The suite ran on the bag's clock: its commands are stamped in bag time, and it drove
    # (the bag demands 1.2 m/s² at this point of the drive).
    bag = out / "bag"
    counts = topic_counts(bag)
    assert counts["/wheel_states"] == 150
    cmds = decode_topic(bag, "/wheel_power/torque_commands")
    assert len(cmds) > 50 and counts.get("/diagnostics", 0) > 0
    stamps = [t for t, _ in cmds]
    assert min(stamps) >= t0 - 50_000_000 and max(stamps) < t0 + 3_000_000_000
    torque = np.array([np.asarray(m.data) for _, m in cmds])
    assert np.all(np.isfinite(torque)) and torque.sum(axis=1).max() > 1000.0
