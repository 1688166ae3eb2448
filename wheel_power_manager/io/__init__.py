"""Input/output adapters: CAN (can_bus, can_status, drive_sim) and rosbags. Import the
submodule you need; this package imports nothing so that python-can or rosbags load only
where used."""
