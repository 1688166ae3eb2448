# The paper's Fig. 4 (Vantsevich & Gray, GVSETS 2009): an 8x8 on a concrete highway, level,
# accelerating with a_x up to 2.6 m/s², then holding a constant 5 m/s; the figure's time
# axis runs 0–40 s.  Vehicle: the MAN 10t 8x8 of config/vehicles (Chrono MAN_Kat1 data).
# The paper does not give the tyre radii or the standard driveline; here the tyres are
# equal and the standard driveline is Chrono's XWD (equal axle split, Torsen bias 2.0 per
# axle).  doc/simulator.md shows what radius / load / driveline variants do to the gain.
name: paper_fig4
description: MAN 10t 8x8, concrete highway, level, a_x up to 2.6 m/s² then 5 m/s
vehicle: man_10t_8x8
duration_s: 40.0
seed: 4
terrain:
  surface: concrete
  friction_variation: {std: 0.03, correlation_length_m: 20.0}
  rolling_resistance_variation: {std: 0.05, correlation_length_m: 20.0}
  grade_percent: 0.0
  roughness_class: A          # ISO 8608 A: a good highway
driver:
  accel_limit_mps2: 2.6
  jerk_mps3: 4.0
  target_speed_mps: 5.0
  speed_gain_per_s: 1.5
standard_driveline: {interaxle: open, interwheel: lsd, max_bias: 2.0}
actuator_tau_s: 0.02
sensors:
  wheel_speed_noise_radps: 0.02
  ground_speed_noise_mps: 0.05
  latency_s: 0.0
