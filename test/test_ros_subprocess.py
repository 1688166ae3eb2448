"""The suite's executables in subprocesses (what bringup / the launch file start), with the
shipped params file; the test process publishes inputs and reads commands over DDS."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest
from ros_harness import Probe, RosHarness, drive, ros_env, wait_for
from std_msgs.msg import Float64MultiArray

from msg_adapters.ros_outputs import labelled_vector_from_msg
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.ros import topics
from wheel_power_manager.ros.bringup import BringupSpec, command_line, start, stop
from wheel_power_manager.ros.qos import status_qos

VEHICLE = load_vehicle("man_10t_8x8")
SPEED_RADPS = 5.0 / 0.6
#: 50 Hz keeps three node processes and the probe within a shared 2-core machine
RATE_HZ = 50.0
RATE = (f"control_rate_hz:={RATE_HZ}",)


def feed(probe: Probe, duration_s: float) -> None:
    drive(probe, duration_s, SPEED_RADPS, accel_mps2=0.5, rate_hz=RATE_HZ, demand_every=5)


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    h = RosHarness()
    yield h
    h.close()


def _wait_for_suite(probe: Probe, n_command_publishers: int = 1) -> None:
    assert wait_for(lambda: probe.wheel_pub.get_subscription_count() >= 1
                    and probe.node.count_publishers(topics.TORQUE_COMMANDS)
                    >= n_command_publishers, 20.0), "suite processes did not come up"
    time.sleep(0.2)


def test_composed_executable_drives_and_exits_cleanly_on_sigint(ros: RosHarness) -> None:
    probe = ros.probe(VEHICLE.joint_names)
    procs = start(BringupSpec(mode="composed", overrides=("diagnostics_rate_hz:=20.0", *RATE)),
                  env=ros_env())
    try:
        _wait_for_suite(probe)
        feed(probe, 0.8)
        cmds = probe.commands()
        assert len(cmds) > 20
        assert all(np.all(np.isfinite(c)) for _, c in cmds)
        assert max(np.max(np.abs(c)) for _, c in cmds) > 100.0
        assert probe.statuses("wheel_power_manager: safety_gate"), "no /diagnostics"
        assert probe.statuses("power_monitor: trip"), "monitor not in the composed process"
    finally:
        codes = stop(procs)
    assert codes == [0], codes


def test_split_nodes_over_dds_produce_commands(ros: RosHarness) -> None:
    probe = ros.probe(VEHICLE.joint_names)
    probe.subscribe(Float64MultiArray, topics.TRIP, status_qos())
    probe.subscribe(Float64MultiArray, topics.EFFICIENCY, status_qos())
    procs = start(BringupSpec(mode="split", overrides=RATE), env=ros_env())
    try:
        # the allocator publishes commands; the estimator must hear the wheels too
        _wait_for_suite(probe)
        assert wait_for(lambda: probe.wheel_pub.get_subscription_count() >= 2, 20.0)
        assert wait_for(lambda: probe.node.count_publishers(topics.ESTIMATE) >= 1, 10.0)
        time.sleep(0.3)
        feed(probe, 1.0)
        cmds = probe.commands()
        assert len(cmds) > 20
        assert all(np.all(np.isfinite(c)) for _, c in cmds)
        assert max(np.max(np.abs(c)) for _, c in cmds) > 100.0, [
            (st.name, st.message) for st in probe.statuses("")[-10:]]
        # The standalone power monitor integrates the allocator's efficiency topic.
        for _ in range(8):  # discovery of the fourth process may lag on a loaded machine
            if probe.rec.other[topics.TRIP]:
                break
            feed(probe, 0.5)
        assert probe.rec.other[topics.TRIP], "power_monitor published no trip"
        # A monitor that came up late starts its trip mid-transient (and on a loaded machine
        # its first trips cover only a few cycles): drive until its newest trip spans half
        # a second of driving, so that its sign and size are the drive's.
        trip = labelled_vector_from_msg(probe.rec.other[topics.TRIP][-1][1])
        for _ in range(8):
            feed(probe, 0.5)
            trip = labelled_vector_from_msg(probe.rec.other[topics.TRIP][-1][1])
            if trip["duration_s"] >= 0.5:
                break
        # Once (13 Dec) the trip integrated net braking energy here, not reproduced since:
        # should it happen again, say who published what.
        engine = [labelled_vector_from_msg(m)["engine_w"]
                  for _, m in probe.rec.other[topics.EFFICIENCY]]
        assert trip["distance_m"] > 0.5 and trip["engine_energy_wh"] > 0.0, (
            trip, f"{probe.node.count_publishers(topics.EFFICIENCY)} efficiency publishers",
            f"engine_w min {min(engine, default=float('nan')):.0f} W over {len(engine)} msgs",
            [(st.name, st.message) for st in probe.statuses("")[-10:]])
        # Estimator gone → no estimates → the allocator's watchdog ramps to zero.
        procs[0].send_signal(2)
        procs[0].wait(timeout=5.0)
        feed(probe, 0.5)
        assert not np.any(probe.commands()[-1][1]), "torque without an estimator"
    finally:
        codes = stop(procs)
    assert codes == [0, 0, 0], codes


def test_bad_params_file_fails_with_the_parameter_named(tmp_path: object) -> None:
    argv = command_line("wheel_power_manager",
                        BringupSpec(overrides=("terrain.surface:=lava",)))
    res = subprocess.run(argv, env=ros_env(), capture_output=True, timeout=30)
    assert res.returncode == 1
    assert b"terrain.surface" in res.stderr and b"unknown surface" in res.stderr
    assert sys.executable == argv[0]
