# At the edge of mobility: snow (μ 0.3, f 0.03) and a climb to 26 %, where grade and
# rolling resistance need about 0.28 of the weight: p_μ → 0, and with the random μ
# variation the vehicle touches the limit.  Mobility comes before economy here.
name: low_mu_limit
description: MAN 10t 8x8 at 2 m/s on snow, climbing to 26 % (p_μ → 0)
vehicle: man_10t_8x8
duration_s: 60.0
seed: 31
terrain:
  surface: snow
  friction_variation: {std: 0.05, correlation_length_m: 8.0}
  rolling_resistance_variation: {std: 0.10, correlation_length_m: 8.0}
  roughness_class: B
grade_profile: [[0.0, 0.0], [10.0, 0.0], [50.0, 26.0], [200.0, 26.0]]
driver:
  accel_limit_mps2: 0.5
  target_speed_mps: 2.0
standard_driveline: {interaxle: open, interwheel: lsd, max_bias: 2.0}
