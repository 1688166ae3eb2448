# Toyota RAV4 (2017-18) powertrain bus -> wheel_power_manager channels.
# A user with another DBC copies this file and edits names; no code changes.
description: >
  comma2k19 RAV4 powertrain bus (toyota_new_mc_pt_generated.dbc from commaai/opendbc, MIT).
  The ABS reports wheel speeds as linear speed in km/h; they are turned into rad/s with
  nominal_radius_m, so an estimator using the same rolling radius gets the ECU's km/h back.
# relative to this file (the checkout sits next to ../shared/data), or absolute; `wpm
# replay-can --dbc` overrides it.
dbc: ../../../shared/data/comma2k19_rav4/toyota_new_mc_pt_generated.dbc
wheel_names: [a1_left, a1_right, a2_left, a2_right]
# 225/65 R17: unloaded 0.362 m, loaded/dynamic about 0.35 m
nominal_radius_m: 0.35
wheel_speeds:
  # min/max are SI (rad/s). Raw 0 decodes as -67.67 km/h (-54 rad/s, the DBC offset): an
  # empty frame, not reversing at that speed, so below -20 rad/s (-25 km/h) is invalid.
  - {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FL, wheel: a1_left, unit: km/h,
     fault_signal: WHEEL_SPEED_FL_FAULT, min: -20.0, max: 250.0}
  - {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FR, wheel: a1_right, unit: km/h,
     fault_signal: WHEEL_SPEED_FR_FAULT, min: -20.0, max: 250.0}
  - {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RL, wheel: a2_left, unit: km/h,
     fault_signal: WHEEL_SPEED_RL_FAULT, min: -20.0, max: 250.0}
  - {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RR, wheel: a2_right, unit: km/h,
     fault_signal: WHEEL_SPEED_RR_FAULT, min: -20.0, max: 250.0}
vehicle_speed: {message: SPEED, signal: SPEED, unit: km/h}
# Toyota ACCEL_X is positive when braking (checked against d(SPEED)/dt on this log: r = -0.85),
# so scale -1 gives REP-103 (x forward). YAW_RATE is already positive to the left (r = +0.78
# against the phone gyro about "up").
accel_x: {message: KINEMATICS, signal: ACCEL_X, unit: m/s^2, scale: -1.0}
yaw_rate: {message: KINEMATICS, signal: YAW_RATE, unit: deg/s}
