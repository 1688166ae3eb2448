# A small skid-steer 4x4 field robot (Husky-class: ~50 kg, 0.33 m wheels, four hub motors).
# All numbers [assumed] from public spec sheets of robots of that class; electric.
name: robot_4x4
mass_kg: 50.0
cg:
  x_m: 0.0
  y_m: 0.0
  height_m: 0.20
yaw_inertia_kgm2: 2.5
drag_area_m2: 0.3
rotating_mass_factor: 1.03
axles:
  - {x_m: 0.256, track_m: 0.555, driven: true, steered: false,
     suspension_stiffness_npm: 30000.0, suspension_damping_nspm: 300.0}
  - {x_m: -0.256, track_m: 0.555, driven: true, steered: false,
     suspension_stiffness_npm: 30000.0, suspension_damping_nspm: 300.0}
wheels:
  joint_names: [front_left_wheel_joint, front_right_wheel_joint,
                rear_left_wheel_joint, rear_right_wheel_joint]
  rolling_radius_m: 0.165
  inertia_kgm2: 0.04
  efficiency_positive: 0.85 # planetary gearhead
  efficiency_negative: 0.80
  max_torque_nm: 30.0
  min_torque_nm: -30.0
  max_power_w: 400.0
energy:
  kind: electric
  drive_efficiency: 0.90    # motor + inverter
