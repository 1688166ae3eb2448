"""Conversions between wheel_power_manager's core types and the outside world: ROS messages
(rclpy or rosbags-decoded, same field names) and CAN frames (DBC via cantools)."""
