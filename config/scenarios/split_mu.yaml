# Split μ: dry asphalt under the left wheels, ice under the right.  An open differential
# can give each axle only twice what its ice wheel can take; the optimal split puts the
# traction on the dry side and balances the yaw moment (the driver holds the heading).
name: split_mu
description: MAN 10t 8x8 accelerating at up to 1 m/s² to 8 m/s, dry asphalt left, ice right
vehicle: man_10t_8x8
duration_s: 30.0
seed: 5
terrain:
  left: dry_asphalt
  right: ice
  friction_variation: {std: 0.03, correlation_length_m: 20.0}
  roughness_class: A
driver:
  accel_limit_mps2: 1.0
  target_speed_mps: 8.0
  hold_heading: true
standard_driveline: {interaxle: open, interwheel: lsd, max_bias: 2.0}
