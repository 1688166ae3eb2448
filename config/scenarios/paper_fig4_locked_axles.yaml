# paper_fig4 with the standard driveline many military 8x8s have: all four axles positively
# engaged (locked inter-axle), open differentials within each axle, and tyres whose rolling
# radius shrinks with load (3e-7 m/N: the front wheels carry 28 kN, the rear ones 10 kN, so
# their radii differ by about 0.9 %).  The locked axles force one speed on tyres of
# different radii: the kinematic discrepancy is absorbed by slip and power circulates through
# the driveline (out at η⁺, back at η⁻).  This is where the optimal split's gain comes from
# (doc/simulator.md, "Where a gain comes from"); `wpm demo --scenario paper_fig4_locked_axles`.
name: paper_fig4_locked_axles
description: MAN 10t 8x8, concrete, a_x up to 2.6 m/s² then 5 m/s; standard = locked axles, load-dependent tyre radii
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
standard_driveline: {interaxle: locked, interwheel: open}
wheels:
  radius_load_sensitivity_mpn: 3.0e-7
actuator_tau_s: 0.02
sensors:
  wheel_speed_noise_radps: 0.02
  ground_speed_noise_mps: 0.05
  latency_s: 0.0
