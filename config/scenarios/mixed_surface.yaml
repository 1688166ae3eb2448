# Mixed surfaces along the path: concrete, then gravel, a stretch with gravel under the
# left wheels and snow under the right, then wet asphalt.  Each wheel changes surface when
# its own contact point crosses a boundary, so the axles are on different surfaces for a
# moment at every change.  μ and f vary randomly along the path; ISO 8608 class C road.
name: mixed_surface
description: MAN 10t 8x8 at 8 m/s over concrete → gravel → gravel|snow split → wet asphalt
vehicle: man_10t_8x8
duration_s: 40.0
seed: 11
terrain:
  surface: concrete
  friction_variation: {std: 0.08, correlation_length_m: 10.0}
  rolling_resistance_variation: {std: 0.10, correlation_length_m: 10.0}
  roughness_class: C
segments:
  - {start_m: 60.0, terrain: {surface: gravel}}
  - {start_m: 130.0, terrain: {left: gravel, right: snow}}
  - {start_m: 200.0, terrain: {surface: wet_asphalt}}
driver:
  accel_limit_mps2: 1.5
  target_speed_mps: 8.0
standard_driveline: {interaxle: open, interwheel: lsd, max_bias: 2.0}
