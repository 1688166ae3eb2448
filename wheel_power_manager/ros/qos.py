"""The suite's QoS profiles, one per kind of traffic (doc/ros.md lists them per topic).

- Sensor inputs (wheel states, IMU, odometry): best effort, keep last 5 — the sensor-data
  profile; a late sample is worth less than the next one, and a best-effort subscriber also
  matches reliable publishers.
- Demand: reliable, keep last 1 — only the newest demand matters, but it must not be dropped
  by a lossy link while it is the only one.
- Torque commands: reliable, keep last 1 — the drives want the newest command; reliable so
  ros2_control's controller (reliable by default) matches.
- Status (estimates, allocation, efficiency, mobility): reliable, keep last 10.
- /diagnostics: reliable, keep last 10 (what diagnostic_aggregator expects).

Event callbacks: the suite's own publishers and subscriptions get no QoS event handlers.
rclpy's default adds a logging handler for incompatible QoS (and type) to every endpoint,
and each one is a waitable the executor re-adds to its wait set on every wake-up: 36 of
the composed process's 62 entities, a third of its per-message executor cost.  A QoS
mismatch is still logged by the peer's endpoint (its default handler), and shows in
``wheel_power/*`` counts going to zero.
"""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import (
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

SENSOR_DEPTH = 5
DEMAND_DEPTH = 1
COMMAND_DEPTH = 1
STATUS_DEPTH = 10
DIAGNOSTICS_DEPTH = 10


def publisher_events() -> PublisherEventCallbacks:
    """No event handlers on a suite publisher (see the module docstring)."""
    return PublisherEventCallbacks(use_default_callbacks=False)


def subscription_events() -> SubscriptionEventCallbacks:
    """No event handlers on a suite subscription (see the module docstring)."""
    return SubscriptionEventCallbacks(use_default_callbacks=False)


def sensor_qos() -> QoSProfile:
    qos = QoSProfile(depth=SENSOR_DEPTH)
    qos.reliability = qos_profile_sensor_data.reliability
    qos.durability = qos_profile_sensor_data.durability
    qos.history = HistoryPolicy.KEEP_LAST
    return qos


def _reliable(depth: int) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)


def demand_qos() -> QoSProfile:
    return _reliable(DEMAND_DEPTH)


def command_qos() -> QoSProfile:
    return _reliable(COMMAND_DEPTH)


def status_qos() -> QoSProfile:
    return _reliable(STATUS_DEPTH)


def diagnostics_qos() -> QoSProfile:
    return _reliable(DIAGNOSTICS_DEPTH)
