# HMMWV (M1097-class) 4x4, from Project Chrono's data/vehicle/hmmwv (BSD-3-Clause) as
# collected in shared/data/chrono/PARAMETERS.md. Tags as in man_10t_8x8.yaml.
name: hmmwv_4x4
mass_kg: 2568.0             # [derived] chassis + suspension + wheels
cg:
  x_m: 0.056                # [src] chassis CG ahead of mid-wheelbase
  y_m: 0.0
  height_m: 0.69            # [derived]
yaw_inertia_kgm2: 4500.0    # [derived] chassis Izz 3570 + unsprung at ±1.69 m
drag_area_m2: 2.4           # [assumed] C_d 0.6 x 4.0 m²
rotating_mass_factor: 1.05  # [assumed]
axles:
  - {x_m: 1.688965, track_m: 1.82, driven: true, steered: true,
     suspension_stiffness_npm: 100000.0, suspension_damping_nspm: 8000.0}   # x [src]; k, c [assumed]
  - {x_m: -1.688965, track_m: 1.82, driven: true, steered: false,
     suspension_stiffness_npm: 100000.0, suspension_damping_nspm: 8000.0}
wheels:
  rolling_radius_m: 0.45    # [derived] unloaded 0.4699 [src] less deflection
  inertia_kgm2: 7.31        # [src] tyre 6.69 + rim 0.62
  efficiency_positive: 0.95
  efficiency_negative: 0.93
  max_torque_nm: 4000.0     # [src] brake limit front/rear 4000 N m
  min_torque_nm: -4000.0
  max_power_w: 35000.0      # [assumed]
energy:
  kind: fuel
  specific_fuel_consumption_gpkwh: 240.0   # [assumed] 6.5 l diesel
  transmission_efficiency: 0.90            # [assumed] automatic with torque converter
