"""The vehicle simulator: plant (planar 2m×2n vehicle, wheel spin, suspension loads),
mechatronic and mechanical drivelines, probabilistic terrain, sensors, driver, scenarios,
the closed-loop runner, metrics and the report.  Pure numpy (matplotlib in ``report`` only).

Entry points: :class:`~.simulation.Simulation` (step it yourself, one control period at a
time), :func:`~.runner.run` (a scenario closed loop), ``wpm sim`` (the CLI).
See doc/simulator.md.
"""
