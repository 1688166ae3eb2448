# MAN 7t 6x6 ("MAN Kat 1" 6WD), axle positions from Project Chrono's
# data/vehicle/MAN_Kat1/vehicle/MAN_7t_Vehicle_6WD.json [src: 0, -3.8, -5.2 m] and chassis
# MAN_7t_Chassis.json [src: 8285 kg, Izz 34373]. Masses of axles and wheels as for the 10t.
name: man_7t_6x6
mass_kg: 11840.0            # [derived] 8285 + 3 x ~1185 kg axles with wheels
cg:
  x_m: -2.5                 # [assumed] close to the 10t's relative position
  y_m: 0.0
  height_m: 1.3             # [derived] as the 10t
yaw_inertia_kgm2: 45000.0   # [derived]
drag_area_m2: 6.4           # [assumed]
rotating_mass_factor: 1.04
axles:
  - {x_m: 0.0, track_m: 2.07, driven: true, steered: true,
     suspension_stiffness_npm: 175000.0, suspension_damping_nspm: 15000.0}
  - {x_m: -3.8, track_m: 2.07, driven: true, steered: false,
     suspension_stiffness_npm: 274000.0, suspension_damping_nspm: 15000.0}
  - {x_m: -5.2, track_m: 2.07, driven: true, steered: false,
     suspension_stiffness_npm: 274000.0, suspension_damping_nspm: 15000.0}
wheels:
  rolling_radius_m: 0.60
  inertia_kgm2: 32.3
  efficiency_positive: 0.95
  efficiency_negative: 0.93
  max_torque_nm: 10000.0
  min_torque_nm: -10000.0
  max_power_w: 60000.0
energy:
  kind: fuel
  specific_fuel_consumption_gpkwh: 215.0
  transmission_efficiency: 0.92
