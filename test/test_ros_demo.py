"""``wpm demo`` end to end (short): the suite drives the simulator over virtual CAN; the PNG
report and a readable rosbag of inputs and outputs come out."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message
from ros_harness import ros_env
from rosbags.highlevel import AnyReader
from std_msgs.msg import Float64MultiArray

from wheel_power_manager.config import load_vehicle

REPO = Path(__file__).resolve().parents[1]
VEHICLE = load_vehicle("man_10t_8x8")


def test_demo_runs_and_writes_report_and_bag(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    res = subprocess.run([sys.executable, "-m", "wheel_power_manager.cli", "demo",
                          "--duration", "4", "--out", str(out), "--no-compare"],
                         cwd=REPO, env=ros_env(), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "optimal (ROS suite over CAN)" in res.stdout
    png = out / "paper_fig4_demo.png"
    assert png.is_file() and png.stat().st_size > 10_000
    bags = list(out.glob("paper_fig4_demo_bag_*"))
    assert len(bags) == 1
    with AnyReader([bags[0]]) as reader:
        topics = {c.topic: c for c in reader.connections}
        for name in ("/wheel_states", "/imu/data", "/wheel_power/accel_demand",
                     "/wheel_power/torque_commands", "/wheel_power/wheel_commands",
                     "/wheel_power/estimate", "/wheel_power/efficiency", "/diagnostics"):
            assert name in topics, (name, sorted(topics))
        cmds = [deserialize_message(raw, Float64MultiArray) for _, _, raw in
                reader.messages(connections=[topics["/wheel_power/torque_commands"]])]
        speeds = [msg.velocity for msg in (
            reader.deserialize(raw, c.msgtype) for c, _, raw in
            reader.messages(connections=[topics["/wheel_states"]]))]
    assert len(cmds) > 100 and len(speeds) > 50
    torques = np.array([c.data for c in cmds])
    assert torques.shape[1] == 8 and np.all(np.isfinite(torques))
    assert np.all(torques <= np.asarray(VEHICLE.max_torque_nm) + 1e-9)
    assert np.max(torques) > 1000.0, "the suite never drove the vehicle"
    # The wheels came up to speed: the vehicle moved under the suite's torques.
    assert max(np.max(s) for s in speeds) > 1.0 / 0.6
