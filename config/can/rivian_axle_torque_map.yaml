# Rivian R1 primary actuator bus -> wheel_power_manager channels: a second DBC configured,
# not coded. The drive units report torque per axle; a `wheels:` list splits one signal
# equally over the wheels of that axle.
description: >
  rivian_primary_actuator.dbc (commaai/opendbc, MIT). Per-axle output torque from the VDM,
  per-wheel speeds (kph) from the ESP with quality flags, speed and IMU from ESP/RCM.
  The DBC has a VAL_ line for a signal it does not define; the loader drops it.
dbc: ../../../shared/data/dbc/rivian_primary_actuator.dbc
wheel_names: [a1_left, a1_right, a2_left, a2_right]
# 275/65 R20: unloaded 0.43 m
nominal_radius_m: 0.42
wheel_speeds:
  # Q: 0 not initialised, 1 normal, 2 fault -> only 1 is a valid sample.
  # The speed is unsigned (direction is in ESP_Wheel_Dir_*): fine for forward driving.
  - {message: ESP_WSpeed_Front, signal: ESP_Wheel_Speed_Left_Front, wheel: a1_left,
     unit: kph, fault_signal: ESP_Wheel_Speed_Left_Front_Q, ok_values: [1]}
  - {message: ESP_WSpeed_Front, signal: ESP_Wheel_Speed_Right_Front, wheel: a1_right,
     unit: kph, fault_signal: ESP_Wheel_Speed_Right_Front_Q, ok_values: [1]}
  - {message: ESP_WSpeed_Rear, signal: ESP_Wheel_Speed_Left_Rear, wheel: a2_left,
     unit: kph, fault_signal: ESP_Wheel_Speed_Left_Rear_Q, ok_values: [1]}
  - {message: ESP_WSpeed_Rear, signal: ESP_Wheel_Speed_Right_Rear, wheel: a2_right,
     unit: kph, fault_signal: ESP_Wheel_Speed_Right_Rear_Q, ok_values: [1]}
wheel_torques:
  # axle torque, split equally between the two wheels of the axle
  - {message: VDM_Torque_Front, signal: VDM_OutputTorqueFront, wheels: [a1_left, a1_right],
     unit: N*m, fault_signal: VDM_OutputTorqueFrontQ, ok_values: [1]}
  - {message: VDM_Torque_Rear, signal: VDM_OutputTorqueRear, wheels: [a2_left, a2_right],
     unit: N*m, fault_signal: VDM_OutputTorqueRearQ, ok_values: [1]}
vehicle_speed: {message: ESP_Status, signal: ESP_Vehicle_Speed, unit: kph,
                fault_signal: ESP_Vehicle_Speed_Q, ok_values: [1]}
accel_x: {message: RCM_IMU_LongAcc, signal: RCM_IMU_LongAcc_Sig, unit: m/s^2,
          fault_signal: RCM_IMU_LongAcc_Stat_Fail}
yaw_rate: {message: RCM_IMU_LatAccYaw, signal: RCM_IMU_Yaw, unit: deg/s,
           fault_signal: RCM_IMU_Yaw_Stat_Fail}
