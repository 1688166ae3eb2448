"""Topic and service names of the suite — relative, so namespaces and remaps work
(``/diagnostics`` is absolute by ROS convention).  doc/ros.md documents each."""

from __future__ import annotations

# inputs
WHEEL_STATES = "wheel_states"
IMU = "imu/data"
ODOM = "odom"
ACCEL_DEMAND = "wheel_power/accel_demand"
WRENCH_DEMAND = "wheel_power/wrench_demand"
# outputs
TORQUE_COMMANDS = "wheel_power/torque_commands"
WHEEL_COMMANDS = "wheel_power/wheel_commands"
ESTIMATE = "wheel_power/estimate"
VELOCITY = "wheel_power/estimate/velocity"
ALLOCATION_STATUS = "wheel_power/allocation/status"
ALLOCATION_WHEELS = "wheel_power/allocation/wheels"
EFFICIENCY = "wheel_power/efficiency"
MOBILITY = "wheel_power/mobility"
TRIP = "wheel_power/trip"
DIAGNOSTICS = "/diagnostics"
# services
EMERGENCY_STOP = "wheel_power/emergency_stop"
