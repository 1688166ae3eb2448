# ROS 2 parameters of the wheel_power_manager suite:
#   wheel_power_manager --ros-args --params-file config/wheel_power_manager.params.yaml
# "/**" applies to every node of the suite (composed or split), so they agree on the vehicle.
# doc/ros.md describes each parameter; the nodes validate them at configure time and name
# the offending parameter in the error.
/**:
  ros__parameters:
    vehicle: man_10t_8x8            # shipped name (config/vehicles/) or a path to a YAML
    terrain:
      surface: concrete             # terrains.yaml surface under every wheel (the prior)
      wheels: [""]                  # or one surface per wheel, e.g. [ice, concrete, ...]
      grade_percent: 0.0
      surfaces_file: ""             # "" = the shipped config/terrains.yaml
    strategy: optimal               # optimal | equal_torque | load_proportional | locked
    control_rate_hz: 100.0
    stale_wheel_periods: 5.0        # wheel states older than 5 periods -> ramp to zero
    stale_demand_s: 0.5             # a demand older than 0.5 s -> ramp to zero
    status_rate_hz: 50.0            # estimates / allocation / efficiency topics
    diagnostics_rate_hz: 1.0        # /diagnostics (level changes go out at once)
    ignore_unknown_joints: false    # true when wheel_states also carries steering joints
    frame_id: base_link
    autostart: true                 # configure + activate at start-up
    can:
      enabled: false
      interface: socketcan
      channel: can0
      bitrate: 500000
      map: ""                       # "" = config/can/wpm_driveline_map.yaml
      dbc: ""                       # "" = the map's DBC (config/can/wpm_driveline.dbc)
      fd: false
      command_timeout_s: 0.1
      wheel_states_from_can: false
    limits:                         # changeable at run time (ros2 param set ...)
      torque_scale: 1.0             # fraction of each wheel's rated torque, 0..1
      ramp_up_time_s: 0.25          # 0 -> full scale
      ramp_down_time_s: 0.05        # full scale -> 0
