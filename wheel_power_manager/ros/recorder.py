"""A rosbag2 recorder node (``ros2 bag record`` is not available here): raw subscriptions —
the CDR bytes as they came over DDS — written with the rosbags writer
(:class:`~wheel_power_manager.io.bag_writer.BagWriter`, MCAP by default)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped, TwistWithCovarianceStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray

from ..io.bag_writer import BagWriter
from . import topics
from .qos import diagnostics_qos, sensor_qos, status_qos

#: (topic, rclpy type, QoS) of everything the suite reads and writes
SUITE_TOPICS: tuple[tuple[str, Any, QoSProfile], ...] = (
    (topics.WHEEL_STATES, JointState, sensor_qos()),
    (topics.IMU, Imu, sensor_qos()),
    (topics.ODOM, Odometry, sensor_qos()),
    (topics.ACCEL_DEMAND, AccelStamped, status_qos()),
    (topics.WRENCH_DEMAND, WrenchStamped, status_qos()),
    (topics.TORQUE_COMMANDS, Float64MultiArray, status_qos()),
    (topics.WHEEL_COMMANDS, JointState, status_qos()),
    (topics.ESTIMATE, Float64MultiArray, status_qos()),
    (topics.VELOCITY, TwistWithCovarianceStamped, status_qos()),
    (topics.ALLOCATION_STATUS, DiagnosticStatus, status_qos()),
    (topics.ALLOCATION_WHEELS, Float64MultiArray, status_qos()),
    (topics.EFFICIENCY, Float64MultiArray, status_qos()),
    (topics.MOBILITY, Float64MultiArray, status_qos()),
    (topics.TRIP, Float64MultiArray, status_qos()),
    (topics.DIAGNOSTICS, DiagnosticArray, diagnostics_qos()),
)


def _type_name(msg_type: Any) -> str:
    """rclpy class → 'pkg/msg/Name' (what rosbags and the bag metadata use)."""
    pkg = msg_type.__module__.split(".")[0]
    return f"{pkg}/msg/{msg_type.__name__}"


class BagRecorder(Node):
    def __init__(self, path: str | Path, *, node_name: str = "wpm_recorder",
                 topic_list: Sequence[tuple[str, Any, QoSProfile]] = SUITE_TOPICS,
                 storage: str = "mcap", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.writer = BagWriter(path, storage=storage)
        self.writer.open()
        self.errors = 0
        self._rec_clock = self.get_clock()
        for topic, msg_type, qos in topic_list:
            name = self.resolve_topic_name(topic)
            self.writer.add_topic(name, _type_name(msg_type))
            self.create_subscription(msg_type, topic, self._make_cb(name), qos, raw=True)

    def _make_cb(self, name: str) -> Any:
        def cb(data: bytes) -> None:
            try:
                self.writer.write_raw(name, self._rec_clock.now().nanoseconds, data)
            except Exception:  # a full disk must not take the suite down
                self.errors += 1

        return cb

    @property
    def counts(self) -> dict[str, int]:
        return dict(self.writer.counts)

    def close(self) -> None:
        self.writer.close()
