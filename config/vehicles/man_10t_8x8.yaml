# MAN 10t 8x8 off-road truck ("MAN Kat 1"), from Project Chrono's data/vehicle/MAN_Kat1
# (BSD-3-Clause) as collected in shared/data/chrono/PARAMETERS.md.
# [src] = read from a Chrono file; [derived] = computed there or here; [assumed] = our choice.
name: man_10t_8x8
mass_kg: 15660              # [derived] chassis 10785 + 4 axles with wheels (PARAMETERS.md)
cg:
  x_m: -2.66                # [derived] 2.66 m behind axle 1
  y_m: 0.0
  height_m: 1.35            # [derived] 0.744 above wheel centre + ~0.60 loaded radius
yaw_inertia_kgm2: 60000.0   # [derived] chassis Izz 44746 + axle masses at their x offsets
drag_area_m2: 6.4           # [assumed] C_d 0.8 x 8 m² frontal area
rotating_mass_factor: 1.04  # [assumed] 8 wheels of 32.3 kg m² at r = 0.6 m: 1 + 8 J / (m r²)
axles:                      # x [src]; track = 2 x spindle y 1.035 [src]
  - {x_m: 0.0, track_m: 2.07, driven: true, steered: true,
     suspension_stiffness_npm: 175000.0, suspension_damping_nspm: 15000.0}
  - {x_m: -1.93, track_m: 2.07, driven: true, steered: true,
     suspension_stiffness_npm: 175000.0, suspension_damping_nspm: 15000.0}
  - {x_m: -5.6, track_m: 2.07, driven: true, steered: false,
     suspension_stiffness_npm: 274000.0, suspension_damping_nspm: 15000.0}
  - {x_m: -7.0, track_m: 2.07, driven: true, steered: false,
     suspension_stiffness_npm: 274000.0, suspension_damping_nspm: 15000.0}
  # stiffness: spring slopes per side [derived from src curves]; damping [derived] from the
  # shock table (about 15 kN at 1 m/s).
wheels:
  rolling_radius_m: 0.60    # [derived] loaded radius of the 14.00R20 (unloaded 0.629 [src])
  inertia_kgm2: 32.3        # [src] tyre 31.66 + rim 0.63
  efficiency_positive: 0.95 # [assumed] one hub reduction + shafts per branch
  efficiency_negative: 0.93 # [assumed] back-driven gears lose a little more
  max_torque_nm: 10000.0    # [src] brake limit 10 kN m per wheel; also the drive limit here
  min_torque_nm: -10000.0
  max_power_w: 60000.0      # [assumed] mechatronic wheel drive rating
energy:
  kind: fuel
  specific_fuel_consumption_gpkwh: 215.0   # [assumed] Deutz diesel near its best point
  transmission_efficiency: 0.92            # [assumed]
