"""wheel_power_manager: onboard wheel power management for multi-wheel-drive vehicles.

Implements Vantsevich & Gray, GVSETS 2009: inverse vehicle dynamics gives the total
traction force the demanded motion needs, and a QP splits it among the wheels with the
least slip and driveline power loss inside the friction and actuator limits.

Layering (imports go one way only):
``core`` (numpy) <- ``estimation`` (filterpy), ``allocation`` (osqp) <- ``pipeline`` <- ``io``
<- ``ros``.  Nothing up to ``pipeline`` imports rclpy, python-can, cantools or rosbags.
"""

__version__ = "0.1.0"
