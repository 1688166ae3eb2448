"""The ROS 2 node suite (rclpy): estimator, allocator, CAN bridge, power monitor and the
composed one-process ``wheel_power_manager`` node.  Nodes declare parameters, build the core
objects, wire topics and call the :class:`~wheel_power_manager.pipeline.Pipeline`; there is
no physics here."""
