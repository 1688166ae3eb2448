"""The replay's per-cycle shortcuts against the forms they replace: records made with
new_record (the frame, the motion demand) and the cycle log without a plot series."""

from __future__ import annotations

from pathlib import Path

from replay_helpers import DB3


def test_frame_assembler_makes_the_frame_sensorframe_makes() -> None:
    import dataclasses

    import numpy as np

    from wheel_power_manager.core.types import SensorFrame
    from wheel_power_manager.replay.events import GroundSpeedSample, ImuSample, WheelSample
    from wheel_power_manager.replay.frames import FrameAssembler

    assert "__post_init__" not in vars(SensorFrame)  # new_record would skip one
    frames = FrameAssembler(4)
    speed, torque = np.array([1.0, np.nan, 3.0, 4.0]), np.array([np.nan, 2.0, np.nan, 5.0])
    frames.add_wheels(WheelSample(1.0, speed, torque, 0.99))
    frames.add_imu(ImuSample(1.25, np.array([0.1, 0.0, 9.8]), np.zeros(3), 1.2))
    frames.add_ground_speed(GroundSpeedSample(1.5, 2.5, 1.4))
    got = frames.take()
    assert got is not None
    want = SensorFrame(t_s=1.5, wheel_speed_radps=speed.copy(), wheel_torque_nm=torque.copy(),
                       accel_mps2=np.array([0.1, 0.0, 9.8]), gyro_radps=np.zeros(3),
                       ground_speed_mps=2.5)
    assert type(got) is SensorFrame and list(vars(got)) == [
        f.name for f in dataclasses.fields(SensorFrame)]
    for f in dataclasses.fields(SensorFrame):
        a, b = getattr(got, f.name), getattr(want, f.name)
        if isinstance(b, np.ndarray):
            assert np.array_equal(a, b, equal_nan=True), f.name
        else:
            assert a == b, f.name
    assert frames.take() is None


def test_cycle_log_without_series_writes_the_same_csv(tmp_path: Path) -> None:
    from wheel_power_manager.io.bag_replay import ReplayOptions, run_replay

    opts = ReplayOptions(bags=(str(DB3),), duration_s=1.0, baselines=("equal_torque",),
                         record_inputs=False, record_outputs=False)
    runs = {}
    for plots in (True, False):
        out = tmp_path / f"plots_{plots}"
        run_replay(ReplayOptions(**{**vars(opts), "out_dir": str(out), "plots": plots}))
        runs[plots] = (out / "report" / "cycles.csv").read_bytes()
    assert runs[True] == runs[False] and runs[True].count(b"\r\n") > 90


def test_motion_demand_is_the_record_demand_makes() -> None:
    import dataclasses

    from wheel_power_manager.config import load_surfaces, load_vehicle
    from wheel_power_manager.core.terrain import uniform_terrain
    from wheel_power_manager.core.types import Demand
    from wheel_power_manager.replay.engine import ReplayEngine, ReplaySettings

    assert "__post_init__" not in vars(Demand)  # new_record would skip one
    v = load_vehicle("man_10t_8x8")
    engine = ReplayEngine(v, uniform_terrain(load_surfaces()["concrete"], v.n_wheels),
                          ReplaySettings(demand="motion", baselines=()))
    engine._motion_accel = 0.75
    got = engine._demand(2.0)
    assert type(got) is Demand and list(vars(got)) == [f.name for f in
                                                       dataclasses.fields(Demand)]
    assert got == Demand(t_s=2.0, accel_x_mps2=0.75)
