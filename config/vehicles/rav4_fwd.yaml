# A front-driven 2017-18 Toyota RAV4, as far as replaying the comma2k19 CAN data needs it
# (shared/data/comma2k19_rav4). Tyres 225/65 R17: r ≈ 0.35 m, the CAN map's nominal radius;
# wheelbase 2.66 m, track 1.6 m [published specs]; the rest [assumed]. Only axle 1 is driven:
# the car is a decoding / estimation example, not a multi-axle vehicle.
name: rav4_fwd
mass_kg: 1700.0
cg: {x_m: -1.05, y_m: 0.0, height_m: 0.6}
yaw_inertia_kgm2: 2800.0
drag_area_m2: 0.85
rotating_mass_factor: 1.04
axles:
  - {x_m: 0.0, track_m: 1.6, driven: true, steered: true,
     suspension_stiffness_npm: 60000.0, suspension_damping_nspm: 4000.0}
  - {x_m: -2.66, track_m: 1.6, driven: false, steered: false,
     suspension_stiffness_npm: 60000.0, suspension_damping_nspm: 4000.0}
wheels:
  rolling_radius_m: 0.35
  inertia_kgm2: 1.2
  efficiency_positive: 0.95
  efficiency_negative: 0.93
  max_torque_nm: 2000.0
  min_torque_nm: -2000.0
  max_power_w: 60000.0
energy:
  kind: fuel
  specific_fuel_consumption_gpkwh: 250.0
  transmission_efficiency: 0.9
