"""Bag replay: recorded samples → the vehicle's control cycle → outputs, totals and a report.

Pure (no ROS, no rosbags): :mod:`.engine` drives the Pipeline from :mod:`.events` samples,
:mod:`.metrics` adds up energies, slips and mobility events, :mod:`.report` prints and plots.
Reading and writing bags, and the ``--rate`` player, live in ``wheel_power_manager.io``.
"""
