# ruff: noqa: I001  (ruff takes the repo's launch/ folder for the `launch` package)
"""Launch the wheel_power_manager suite (needs a ROS install with launch_ros).

    ros2 launch wheel_power_manager wheel_power_manager.launch.py
    ros2 launch wheel_power_manager wheel_power_manager.launch.py mode:=split namespace:=truck1
    ros2 launch wheel_power_manager wheel_power_manager.launch.py params_file:=/path/params.yaml

``mode:=composed`` (default) runs the one-process ``wheel_power_manager`` executable, the
deployment with no DDS hop on the control path; ``mode:=split`` runs one process per node.
The plain-Python equivalent, which the tests run, is ``wheel_power_manager/ros/bringup.py``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, LaunchConfigurationEquals
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "wheel_power_manager"
SPLIT_NODES = ("wheel_state_estimator", "torque_allocator", "power_monitor")


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory(PACKAGE), "config",
                                  "wheel_power_manager.params.yaml")
    params_file = LaunchConfiguration("params_file")
    namespace = LaunchConfiguration("namespace")
    args = [
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS parameter file of the suite"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of every node and topic"),
        DeclareLaunchArgument("mode", default_value="composed",
                              description="composed (one process) or split"),
        DeclareLaunchArgument("can_bridge", default_value="false",
                              description="split mode: also start can_bridge"),
    ]
    composed = Node(package=PACKAGE, executable="wheel_power_manager",
                    name="wheel_power_manager", namespace=namespace,
                    parameters=[params_file], output="screen", emulate_tty=True,
                    condition=LaunchConfigurationEquals("mode", "composed"))
    split = [Node(package=PACKAGE, executable=exe, name=exe, namespace=namespace,
                  parameters=[params_file], output="screen", emulate_tty=True,
                  condition=LaunchConfigurationEquals("mode", "split"))
             for exe in SPLIT_NODES]
    bridge = Node(package=PACKAGE, executable="can_bridge", name="can_bridge",
                  namespace=namespace, parameters=[params_file], output="screen",
                  condition=IfCondition(LaunchConfiguration("can_bridge")))
    return LaunchDescription([*args, composed, *split, bridge])
