"""The real RAV4 MCAP bag (comma2k19, CAN frames as can_msgs/msg/Frame with the definition
stored in the bag, plus /imu/data) replayed through the DBC map: the same pipeline as on a
vehicle, on real signals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from replay_helpers import REPO, decode_topic, topic_counts
from rosbags.rosbag2 import Reader

from msg_adapters.ros_outputs import EstimateCodec
from wheel_power_manager.io.bag_reader import BagReader
from wheel_power_manager.io.bag_replay import ReplayOptions, ReplayRun, run_replay

CAN_MAP = REPO / "config" / "can" / "rav4_wheel_speeds_map.yaml"
#: a front-driven 2017 RAV4 as far as the replay needs it (225/65 R17: r ≈ 0.35 m, the map's
#: nominal radius); the numbers are estimates, the test is about the signal path
RAV4 = {
    "name": "rav4_fwd", "mass_kg": 1700.0, "cg": {"x_m": -1.05, "height_m": 0.6},
    "yaw_inertia_kgm2": 2800.0, "drag_area_m2": 0.85, "rotating_mass_factor": 1.04,
    "axles": [
        {"x_m": 0.0, "track_m": 1.6, "driven": True, "steered": True,
         "suspension_stiffness_npm": 60000.0, "suspension_damping_nspm": 4000.0},
        {"x_m": -2.66, "track_m": 1.6, "driven": False,
         "suspension_stiffness_npm": 60000.0, "suspension_damping_nspm": 4000.0}],
    "wheels": {"rolling_radius_m": 0.35, "inertia_kgm2": 1.2, "efficiency_positive": 0.95,
               "efficiency_negative": 0.93, "max_torque_nm": 2000.0,
               "min_torque_nm": -2000.0, "max_power_w": 60000.0},
    "energy": {"kind": "fuel", "specific_fuel_consumption_gpkwh": 250.0,
               "transmission_efficiency": 0.9},
}


@pytest.fixture(scope="module")
def rav4_run(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> ReplayRun:
    tmp = tmp_path_factory.mktemp("rav4")
    vehicle = tmp / "rav4_fwd.yaml"
    vehicle.write_text(yaml.safe_dump(RAV4))
    bag = shared_data / "comma2k19_rav4" / "rosbag2_can_imu_mcap"
    return run_replay(ReplayOptions(
        bags=(str(bag),), out_dir=str(tmp / "out"), vehicle=str(vehicle),
        terrain={"surface": "dry_asphalt"}, can_map=str(CAN_MAP), start_s=0.5,
        duration_s=6.0, baselines=(), plots=False))


def test_frame_type_comes_from_the_bag(shared_data: Path) -> None:
    bag = shared_data / "comma2k19_rav4" / "rosbag2_can_imu_mcap"
    with BagReader([bag]) as r:
        assert r.topics["/from_can_bus"].msgtype == "can_msgs/msg/Frame"
        assert r.topics["/from_can_bus"].decodable  # registered from the stored definition
        frame = r.deserialize(next(m for m in r.messages() if m.topic == "/from_can_bus"))
    assert frame.dlc == 8 and len(frame.data) == 8 and frame.header.frame_id == "can0"


def test_can_path_drives_the_pipeline(rav4_run: ReplayRun, shared_data: Path) -> None:
    rep = rav4_run.report
    assert 590 <= rep.cycles <= 601
    assert rep.demand_source == "motion"  # a passive recording: no demand topic
    t = rep.totals["optimal"]
    # CAN wheel speeds (83 Hz) keep the inputs fresh: the gate never ramps to zero
    assert t.safe_state_cycles == 0
    codec = EstimateCodec(("a1_left", "a1_right", "a2_left", "a2_right"))
    est = [(ns * 1e-9, codec.decode(m)) for ns, m in
           decode_topic(Path(rav4_run.out_bag or ""), "/wheel_power/estimate")]
    ref_v = np.load(shared_data / "comma2k19_rav4" / "can_speed" / "value.npy").ravel()
    ref_t = np.load(shared_data / "comma2k19_rav4" / "can_speed" / "t.npy").ravel()
    # the distance the car's own speed signal gives over the replayed cycles
    grid = np.linspace(est[0][0], est[0][0] + t.duration_s, 600)
    ref_km = float(np.trapezoid(np.interp(grid, ref_t, ref_v), grid)) / 1000.0
    assert t.distance_km == pytest.approx(ref_km, rel=0.05)
    err = [e.speed_mps - np.interp(ts, ref_t, ref_v) for ts, e in est[20:]]
    # The estimator, fed the DBC-decoded wheel speeds and the IMU, follows the car's own
    # speed signal (different radius assumptions make a small bias)
    assert np.max(np.abs(err)) < 1.0
    assert abs(float(np.mean(err))) < 0.6


def test_can_inputs_are_copied_with_their_definition(rav4_run: ReplayRun) -> None:
    bag = Path(rav4_run.out_bag or "")
    counts = topic_counts(bag)
    # 6 s of a bus at ~895 frames/s and a 104 Hz IMU
    assert 5000 < counts["/from_can_bus"] < 5600
    assert 600 < counts["/imu/data"] < 640
    assert counts["/wheel_power/torque_commands"] == rav4_run.report.cycles
    with Reader(bag) as r:
        conn = next(c for c in r.connections if c.topic == "/from_can_bus")
        assert conn.msgtype == "can_msgs/msg/Frame"
        assert "uint8[8] data" in conn.msgdef.data
