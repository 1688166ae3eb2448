# Surfaces for the Magic Formula tyre (design.md §1):
#   F_x = friction * R_z * sin(C * atan(B s - E (B s - atan(B s))))
# friction = peak μ (the Magic Formula D divided by the load), rolling_resistance = f.
#
# Sources:
# - dry_asphalt, wet_asphalt, snow, ice: the widely used "typical Magic Formula coefficients"
#   table (Pacejka, Tire and Vehicle Dynamics; reproduced in MathWorks' Tire-Road Interaction
#   (Magic Formula) documentation): dry 10/1.9/1/0.97, wet 12/2.3/0.82/1, snow 5/2/0.3/1,
#   ice 4/2/0.1/1.
# - concrete: dry-concrete μ 0.8-1.0 (Wong, Theory of Ground Vehicles, 4th ed., Table 1.4),
#   shape as dry asphalt.
# - gravel, sand, clay: μ from Wong Table 1.4 / Table 2.x ranges for loose and cohesive
#   soils; shapes with a flatter post-peak (smaller C, E < 1) as soft ground shows no sharp
#   peak; these three are engineering estimates, not fitted data.
# - rolling resistance f: Wong Table 1.1 (truck tyres on concrete 0.006-0.010, passenger
#   tyres 0.013 on asphalt), Gillespie (gravel 0.02-0.03, snow 0.025-0.04),
#   Wong Ch. 2 (sand 0.10-0.30, soft clay 0.05-0.15).
surfaces:
  dry_asphalt: {friction: 1.0, B: 10.0, C: 1.9, E: 0.97, rolling_resistance: 0.012}
  wet_asphalt: {friction: 0.82, B: 12.0, C: 2.3, E: 1.0, rolling_resistance: 0.015}
  concrete: {friction: 0.9, B: 10.0, C: 1.9, E: 0.97, rolling_resistance: 0.010}
  gravel: {friction: 0.6, B: 6.0, C: 1.6, E: 0.7, rolling_resistance: 0.025}
  snow: {friction: 0.3, B: 5.0, C: 2.0, E: 1.0, rolling_resistance: 0.03}
  ice: {friction: 0.1, B: 4.0, C: 2.0, E: 1.0, rolling_resistance: 0.015}
  sand: {friction: 0.45, B: 4.0, C: 1.5, E: 0.3, rolling_resistance: 0.15}
  clay: {friction: 0.35, B: 5.0, C: 1.5, E: 0.5, rolling_resistance: 0.08}
