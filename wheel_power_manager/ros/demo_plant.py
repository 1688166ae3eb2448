"""The vehicle side of ``wpm demo``: the simulator in real time behind a virtual CAN bus.

A thread advances the :class:`~wheel_power_manager.sim.simulation.Simulation` one control
period at a time on the wall clock, with the torques the simulated drive ECUs
(:class:`~wheel_power_manager.io.drive_sim.DriveSimulator`) apply — i.e. what the suite
commanded over CAN.  The drives report the plant's wheel speeds back over CAN; the driver's
demand (50 Hz), the IMU (50 Hz) and a GNSS-like ground speed (10 Hz) go out on ROS topics,
as on a vehicle.  Every
period is recorded like the offline runner does, so the demo's run compares with the
offline standard-driveline run.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu

from msg_adapters.can_codec import DrivelineCodec
from msg_adapters.ros_outputs import time_msg

from ..core.types import SensorFrame
from ..io.can_bus import CanBus, CanBusConfig
from ..io.drive_sim import DriveSimSettings, DriveSimulator
from ..sim.driver import Driver
from ..sim.runner import CycleRecorder, RunRecord
from ..sim.scenario import Scenario
from ..sim.simulation import Simulation
from . import topics
from .qos import demand_qos, sensor_qos


@dataclass
class PlantStatus:
    """What the status line shows (written by the plant thread, read by the main one)."""

    t_s: float = 0.0
    speed_mps: float = 0.0
    target_mps: float = 0.0
    torque_sum_nm: float = 0.0
    lag_s: float = 0.0
    overruns: int = 0


class DemoPlant:
    """Simulation + drive ECUs on ``channel`` + the demand/IMU/odometry publishers."""

    def __init__(self, scenario: Scenario, node: Node, channel: str, duration_s: float,
                 now_ns: Callable[[], int]) -> None:
        self.scenario = scenario
        self.vehicle = scenario.vehicle
        self.sim = Simulation.from_scenario(scenario, "mechatronic")
        codec = DrivelineCodec.from_yaml(None, self.vehicle.wheel_names)
        self.bus = CanBus(CanBusConfig(interface="virtual", channel=channel),
                          tx_ids=codec.status_ids)
        # A 2 ms loop instead of the default 1 ms: the drives answer within a fifth of a
        # control period, and the GIL is left to the plant and the suite.
        self.drives = DriveSimulator(codec, self.bus, DriveSimSettings(thread_period_s=0.002))
        self.driver = Driver(scenario.driver)
        self.period_s = 1.0 / scenario.control_rate_hz
        self.n_cycles = round(duration_s / self.period_s)
        self.status = PlantStatus()
        self._now_ns = now_ns
        self._demand_pub = node.create_publisher(AccelStamped, topics.ACCEL_DEMAND,
                                                 demand_qos())
        self._imu_pub = node.create_publisher(Imu, topics.IMU, sensor_qos())
        self._odom_pub = node.create_publisher(Odometry, topics.ODOM, sensor_qos())
        self._recorder = CycleRecorder(self.n_cycles, self.vehicle.n_wheels)
        self.cycles_done = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wpm-demo-plant", daemon=True)
        self.wall_time_s = 0.0

    # -- running -----------------------------------------------------------------------------
    def start(self) -> None:
        self.drives.set_wheel_state(self.sim.truth().wheel_speed_radps)
        self.drives.start()
        self._thread.start()

    def done(self) -> bool:
        return not self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self.drives.stop()
        self.bus.shutdown()

    def _run(self) -> None:
        t0 = time.perf_counter()
        frame = self.sim.sensors.measure(self.sim.truth())
        for k in range(self.n_cycles):
            if self._stop.is_set():
                break
            t = k * self.period_s
            tr = self.sim.truth()
            demand, steer = self.driver.step(t, tr.speed_mps, tr.yaw_rate_radps)
            self.sim.set_steer(steer)
            if k % 2 == 0:
                self._publish_demand(demand.accel_x_mps2, demand.yaw_accel_radps2)
            torque = self.drives.applied_torque_nm(self.drives.now_s())
            frame = self.sim.advance(torque, self.period_s)
            self.drives.set_wheel_state(frame.wheel_speed_radps)
            self._publish_sensors(frame, k)
            self._record(k, t, demand.accel_x_mps2)
            self.cycles_done = k + 1
            st = self.status
            st.t_s, st.speed_mps = self.sim.t_s, float(self.sim.truth().speed_mps)
            st.target_mps = self.driver.target_speed_mps(t)
            st.torque_sum_nm = float(np.sum(torque))
            # Real time: sleep to the next period; when late, carry on (the lag is shown).
            wait = t0 + (k + 1) * self.period_s - time.perf_counter()
            st.lag_s = max(0.0, -wait)
            if wait > 0.0:
                time.sleep(wait)
            else:
                st.overruns += 1
        self.wall_time_s = time.perf_counter() - t0

    # -- ROS side ----------------------------------------------------------------------------
    def _publish_demand(self, ax_mps2: float, yaw_radps2: float) -> None:
        msg = AccelStamped()
        msg.header.stamp = time_msg(self._now_ns() * 1e-9)
        msg.header.frame_id = "base_link"
        msg.accel.linear.x = float(ax_mps2)
        msg.accel.angular.z = float(yaw_radps2)
        self._demand_pub.publish(msg)

    def _publish_sensors(self, frame: SensorFrame, k: int) -> None:
        stamp = time_msg(self._now_ns() * 1e-9)
        if frame.accel_mps2 is not None and frame.gyro_radps is not None and k % 2 == 0:
            imu = Imu()
            imu.header.stamp = stamp
            imu.header.frame_id = "base_link"
            imu.orientation_covariance[0] = -1.0  # no orientation estimate
            a, g = frame.accel_mps2, frame.gyro_radps
            imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = (
                float(a[0]), float(a[1]), float(a[2]))
            imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = (
                float(g[0]), float(g[1]), float(g[2]))
            self._imu_pub.publish(imu)
        if frame.ground_speed_mps is not None and k % 10 == 0:
            odom = Odometry()
            odom.header.stamp = stamp
            odom.header.frame_id = "odom"
            odom.child_frame_id = "base_link"
            odom.twist.twist.linear.x = float(frame.ground_speed_mps)
            self._odom_pub.publish(odom)

    # -- recording (as sim.runner.run does per control period) -------------------------------
    def _record(self, k: int, t: float, accel_demand: float) -> None:
        self._recorder.record(k, self.sim, self.vehicle, self.driver.target_speed_mps(t),
                              accel_demand)

    def record(self, label: str) -> RunRecord:
        """The run so far as a RunRecord (for sim.metrics and sim.report)."""
        return self._recorder.run_record(self.scenario.name, label, self.cycles_done,
                                         self.sim.energy(), self.wall_time_s)
