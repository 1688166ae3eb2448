# Soft soil (sand: μ 0.45, f 0.15) with a 15 % climb: rolling resistance and grade together
# take about two thirds of the available grip, so p_μ drops to about 0.3 on the climb.
name: soft_soil_grade
description: MAN 10t 8x8 at 3 m/s on sand, level → 15 % climb → level
vehicle: man_10t_8x8
duration_s: 60.0
seed: 23
terrain:
  surface: sand
  friction_variation: {std: 0.10, correlation_length_m: 5.0}
  rolling_resistance_variation: {std: 0.15, correlation_length_m: 5.0}
  roughness_class: D
grade_profile: [[0.0, 0.0], [30.0, 0.0], [60.0, 15.0], [140.0, 15.0], [170.0, 0.0]]
driver:
  accel_limit_mps2: 1.0
  target_speed_mps: 3.0
standard_driveline: {interaxle: open, interwheel: lsd, max_bias: 2.0}
