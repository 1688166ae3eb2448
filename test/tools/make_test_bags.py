#!/usr/bin/env python3
"""Generate the small rosbag2 files the replay tests use (and the benchmark's long bag).

    .venv/bin/python test/tools/make_test_bags.py            # writes test/data/bags/
    .venv/bin/python test/tools/make_test_bags.py --out DIR --duration 3600 --storage mcap

Two consecutive parts of one 8x8 drive (MAN 10t on concrete, then a split-μ stretch with
ice under the left wheels), on the topics the suite subscribes to:

- ``/wheel_states``  sensor_msgs/JointState  100 Hz  (velocity rad/s, effort N·m: the
  torques of a standard mechanical driveline, equal torque per wheel = the recorded
  behaviour)
- ``/imu/data``      sensor_msgs/Imu          50 Hz  (FLU, gravity included)
- ``/odom``          nav_msgs/Odometry        20 Hz  (body-frame forward speed)
- ``/wheel_power/accel_demand`` geometry_msgs/AccelStamped 10 Hz

``drive_8x8_db3`` (sqlite3, seconds 0–8: start and accelerate) and ``drive_8x8_mcap``
(MCAP, seconds 8–16: cruise, split-μ patch), each under 1 MB; merged they are the whole drive.
The drive comes from the project's simulator (wheel_power_manager.sim: plant, standard
mechanical driveline, driver); the benchmark's hour-long bag, and the pair when the simulator
is not importable, from a kinematic profile with Magic-Formula slips.  Seeded: the same files
every run.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from wheel_power_manager.config import load_surfaces, load_vehicle  # noqa: E402
from wheel_power_manager.core import tire  # noqa: E402
from wheel_power_manager.core.dynamics import required_traction  # noqa: E402
from wheel_power_manager.core.loads import normal_loads_n  # noqa: E402
from wheel_power_manager.core.vehicle import GRAVITY_MPS2, VehicleParams  # noqa: E402
from wheel_power_manager.io.bag_writer import BagWriter  # noqa: E402

#: bag clock origin: a plausible epoch time, so stamps look like a real recording
T0_NS = 1_765_000_000 * 1_000_000_000
WHEEL_HZ, IMU_HZ, ODOM_HZ, DEMAND_HZ = 100, 50, 20, 10
#: transport delay between the header stamp and the recorder's receive time
LATENCY_NS = 800_000


@dataclass(frozen=True)
class State:
    """The drive at one instant (what the sensors measure, before noise)."""

    t_s: float
    speed_mps: float
    accel_mps2: float
    demand_mps2: float
    wheel_speed_radps: np.ndarray
    wheel_torque_nm: np.ndarray


def demand_profile(t_s: float) -> float:
    """Demanded acceleration: 1.2 m/s² up to ~7 m/s, then hold speed; in a long drive,
    gentle speed changes every 30 s."""
    if t_s < 6.0:
        return 1.2
    if 10.0 <= t_s < 13.0:
        return 0.8  # accelerating on the split-μ stretch: the wheels on ice spin
    if t_s < 30.0:
        return 0.0
    return 0.3 if int(t_s // 30.0) % 2 else -0.3


def pair_ice(t_s: float) -> bool:
    """The split-μ stretch of the test pair (seconds 10–13)."""
    return 10.0 <= t_s < 13.0


def long_ice(t_s: float) -> bool:
    """Every minute, 3 s with ice under the left wheels."""
    return 40.0 <= t_s % 60.0 < 43.0


def kinematic_drive(vehicle: VehicleParams, duration_s: float, dt_s: float,
                    on_ice: Callable[[float], bool]) -> Iterator[State]:
    """A rigid-body speed profile with per-wheel Magic-Formula slips from equal torques."""
    surf = load_surfaces()
    concrete, ice = surf["concrete"], surf["ice"]
    n = vehicle.n_wheels
    r = vehicle.rolling_radius_m
    v = 0.3
    left = np.arange(n) % 2 == 0
    for k in range(round(duration_s / dt_s)):
        t = k * dt_s
        a_dem = demand_profile(t)
        icy = left & on_ice(t)
        mu = np.where(icy, ice.friction, concrete.friction)
        b = np.where(icy, ice.b, concrete.b)
        c = np.where(icy, ice.c, concrete.c)
        e = np.where(icy, ice.e, concrete.e)
        rz = normal_loads_n(vehicle, a_dem)
        resist = concrete.rolling_resistance * vehicle.weight_n + 0.5 * 1.225 * \
            vehicle.drag_area_m2 * v * v
        f_total = vehicle.mass_kg * vehicle.rotating_mass_factor * a_dem + resist
        # Equal torque (open mechanical driveline): every wheel gets the same share, but a
        # wheel on ice cannot hold it: it slips to its peak and the rest is lost.
        f_each = np.full(n, f_total / n)
        f_peak = tire.peak_force_n(rz, mu) * 0.999
        f_real = np.minimum(f_each, f_peak)
        slip = tire.slip_from_force(f_real, rz, mu, b, c, e)
        slip = np.where(f_each > f_peak, np.minimum(slip + 0.25, 0.6), slip)
        a = (np.sum(f_real) - resist) / (vehicle.mass_kg * vehicle.rotating_mass_factor)
        yield State(t, v, a, a_dem, v / (r * (1.0 - slip)), f_each * r)
        v = max(v + a * dt_s, 0.3)


#: the simulated drive: target speed (t, v) for the driver, and where the split-μ patch is
SIM_SPEED_PROFILE = ((0.0, 1.0), (5.5, 7.6), (10.0, 7.6), (13.0, 10.0), (16.0, 10.0))
ICE_FROM_M, ICE_TO_M = 55.0, 80.0


def sim_drive(vehicle: VehicleParams, duration_s: float, dt_s: float,
              on_ice: Callable[[float], bool]) -> Iterator[State] | None:
    """The drive through the project's simulator (wheel_power_manager.sim): a standard
    production driveline (open inter-axle, limited-slip inter-wheel differentials) under an
    engine controller following a driver, on concrete with ice under the left wheels from
    ``ICE_FROM_M`` to ``ICE_TO_M``.  None when the simulator is not importable."""
    _ = on_ice  # the patch is placed by distance in the simulator's terrain
    try:
        from wheel_power_manager.core.terrain import TerrainSpec, uniform_terrain
        from wheel_power_manager.sim.driveline import MechanicalConfig
        from wheel_power_manager.sim.driver import Driver
        from wheel_power_manager.sim.plant import PlantOptions
        from wheel_power_manager.sim.scenario import DriverProfile
        from wheel_power_manager.sim.simulation import Simulation, make_path_terrain
        from wheel_power_manager.sim.terrain import TerrainSegment
    except ImportError:
        return None
    surf = load_surfaces()
    n = vehicle.n_wheels
    concrete = uniform_terrain(surf["concrete"], n)
    split = TerrainSpec(surfaces=tuple(surf["ice"] if i % 2 == 0 else surf["concrete"]
                                       for i in range(n)),
                        friction_variation=concrete.friction_variation,
                        rolling_resistance_variation=concrete.rolling_resistance_variation,
                        grade_rad=0.0, roughness_class=None)
    path = make_path_terrain((TerrainSegment(0.0, concrete), TerrainSegment(ICE_FROM_M, split),
                              TerrainSegment(ICE_TO_M, concrete)), n, seed=5,
                             duration_s=duration_s)
    sim = Simulation(vehicle, path, driveline=MechanicalConfig("open", "lsd"),
                     plant_options=PlantOptions(initial_speed_mps=1.0), seed=5)
    driver = Driver(DriverProfile(accel_limit_mps2=1.5, speed_profile=SIM_SPEED_PROFILE))
    r_mean = float(np.mean(vehicle.rolling_radius_m[vehicle.driven]))

    def run() -> Iterator[State]:
        for k in range(round(duration_s / dt_s)):
            t = k * dt_s
            tr = sim.truth()
            demand, _ = driver.step(t, tr.speed_mps, tr.yaw_rate_radps)
            # The engine controller: inverse dynamics (eq. 20) on the true state.
            need = required_traction(vehicle, tr.speed_mps, demand.accel_x_mps2,
                                     tr.normal_load_n, concrete.rolling_resistance,
                                     grade_rad=tr.grade_rad)
            sim.advance_engine(need.total_force_n * r_mean, dt_s)
            tr = sim.truth()
            # The noise-free truth: the Messages add the sensor noise of the bag.
            yield State(t, tr.speed_mps, tr.accel_x_mps2, demand.accel_x_mps2,
                        tr.wheel_speed_radps, tr.wheel_torque_nm)

    return run()


class Messages:
    """rosbags message constructors for the four input topics."""

    def __init__(self, writer: BagWriter, vehicle: VehicleParams) -> None:
        self.t = writer.typestore.types
        self.vehicle = vehicle

    def header(self, stamp_ns: int, frame: str) -> Any:
        tm = self.t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                   nanosec=stamp_ns % 10**9)
        return self.t["std_msgs/msg/Header"](stamp=tm, frame_id=frame)

    def joint_state(self, stamp_ns: int, s: State, rng: np.random.Generator) -> Any:
        n = self.vehicle.n_wheels
        w = s.wheel_speed_radps + rng.normal(0.0, 0.02, n)
        return self.t["sensor_msgs/msg/JointState"](
            header=self.header(stamp_ns, "base_link"), name=list(self.vehicle.joint_names),
            position=np.zeros(n), velocity=w,
            effort=s.wheel_torque_nm + rng.normal(0.0, 5.0, n))

    def imu(self, stamp_ns: int, s: State, rng: np.random.Generator) -> Any:
        v3 = self.t["geometry_msgs/msg/Vector3"]
        cov = np.zeros(9)
        return self.t["sensor_msgs/msg/Imu"](
            header=self.header(stamp_ns, "imu_link"),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.array([-1.0] + [0.0] * 8),
            angular_velocity=v3(x=0.0, y=0.0, z=float(rng.normal(0.0, 0.002))),
            angular_velocity_covariance=cov,
            linear_acceleration=v3(x=s.accel_mps2 + float(rng.normal(0.0, 0.05)),
                                   y=float(rng.normal(0.0, 0.05)),
                                   z=GRAVITY_MPS2 + float(rng.normal(0.0, 0.05))),
            linear_acceleration_covariance=cov)

    def odom(self, stamp_ns: int, s: State, rng: np.random.Generator) -> Any:
        t = self.t
        v3 = t["geometry_msgs/msg/Vector3"]
        pose = t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            covariance=np.zeros(36))
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=v3(x=s.speed_mps + float(rng.normal(0.0, 0.03)), y=0.0, z=0.0),
                angular=v3(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        return t["nav_msgs/msg/Odometry"](header=self.header(stamp_ns, "odom"),
                                          child_frame_id="base_link", pose=pose, twist=twist)

    def demand(self, stamp_ns: int, s: State, rng: np.random.Generator) -> Any:
        t = self.t
        v3 = t["geometry_msgs/msg/Vector3"]
        _ = rng
        return t["geometry_msgs/msg/AccelStamped"](
            header=self.header(stamp_ns, "base_link"),
            accel=t["geometry_msgs/msg/Accel"](linear=v3(x=s.demand_mps2, y=0.0, z=0.0),
                                               angular=v3(x=0.0, y=0.0, z=0.0)))


TOPICS: tuple[tuple[str, int, str], ...] = (
    ("/wheel_states", WHEEL_HZ, "joint_state"),
    ("/imu/data", IMU_HZ, "imu"),
    ("/odom", ODOM_HZ, "odom"),
    ("/wheel_power/accel_demand", DEMAND_HZ, "demand"),
)


def write_bag(path: Path, storage: str, states: Iterator[State], t_from_s: float,
              t_to_s: float, vehicle: VehicleParams, seed: int,
              progress: Callable[[float], None] | None = None) -> dict[str, int]:
    """Write the states with ``t_from_s <= t < t_to_s`` to a new bag at ``path``."""
    rng = np.random.default_rng(seed)
    with BagWriter(path, storage=storage) as w:
        msgs = Messages(w, vehicle)
        for topic, _, kind in TOPICS:
            msgtype = {"joint_state": "sensor_msgs/msg/JointState", "imu": "sensor_msgs/msg/Imu",
                       "odom": "nav_msgs/msg/Odometry",
                       "demand": "geometry_msgs/msg/AccelStamped"}[kind]
            w.add_topic(topic, msgtype)
        for s in states:
            if s.t_s < t_from_s - 1e-9:
                continue
            if s.t_s >= t_to_s - 1e-9:
                break
            k = round(s.t_s * WHEEL_HZ)
            stamp = T0_NS + k * (10**9 // WHEEL_HZ)
            for topic, hz, kind in TOPICS:
                if k % (WHEEL_HZ // hz):
                    continue
                # Sensors are not in phase: each topic has its own small offset.
                offs = {"joint_state": 0, "imu": 1_500_000, "odom": 3_000_000,
                        "demand": 4_500_000}[kind]
                msg = getattr(msgs, kind)(stamp + offs, s, rng)
                w.write(topic, stamp + offs + LATENCY_NS, msg)
            if progress is not None and k % 1000 == 0:
                progress(s.t_s)
        return dict(w.counts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "test" / "data" / "bags")
    ap.add_argument("--duration", type=float, default=None,
                    help="write one bag of this many seconds (benchmark) instead of the pair")
    ap.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"))
    ap.add_argument("--name", default="long_8x8")
    ap.add_argument("--kinematic", action="store_true",
                    help="the kinematic profile instead of the simulator")
    args = ap.parse_args(argv)
    vehicle = load_vehicle("man_10t_8x8")
    dt = 1.0 / WHEEL_HZ
    if args.duration is not None:
        states = kinematic_drive(vehicle, args.duration, dt, long_ice)
        counts = write_bag(args.out / args.name, args.storage, states, 0.0, args.duration,
                           vehicle, seed=3)
        print(f"{args.out / args.name}: {counts}")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for name, storage, lo, hi, seed in (("drive_8x8_db3", "sqlite3", 0.0, 8.0, 1),
                                        ("drive_8x8_mcap", "mcap", 8.0, 16.0, 2)):
        states = (None if args.kinematic else sim_drive(vehicle, 16.0, dt, pair_ice)) \
            or kinematic_drive(vehicle, 16.0, dt, pair_ice)
        counts = write_bag(args.out / name, storage, states, lo, hi, vehicle, seed)
        size = sum(p.stat().st_size for p in (args.out / name).iterdir())
        print(f"{args.out / name}: {counts}, {size / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
