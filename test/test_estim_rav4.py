"""The estimator on a real car: one minute of a Toyota RAV4 (comma2k19, MIT licence).

WHEEL_SPEEDS and KINEMATICS (ACCEL_X, YAW_RATE) are decoded from the candump log through the
project's own CAN path (``msg_adapters.can_map`` with ``config/can/rav4_wheel_speeds_map.yaml``:
cantools + python-can's log reader), fed to the estimator, and its speed is compared with an
independent ground speed: the norm of the dataset's GNSS+vision velocity (20 Hz).

Bounds, and why:
- The ABS reports km/h computed with its own nominal radius; the map turns them into rad/s
  with 0.35 m.  Against the ground speed the four wheels read 0.8–1.0 % slow (medians over the
  minute), so without a ground speed the estimate carries that scale error: at 8–20 m/s about
  0.15 m/s RMS.  Bound 0.3 m/s, and the estimator must *say* so (1σ ≥ 1 % of the speed).
- With the ground speed fed for the first 30 s only, the radius factor is calibrated and held;
  on the last 30 s (no ground speed given) the error is bounded by how well the wheels and the
  reference agree once the scale is right: the best constant scale on the wheels' mean leaves
  0.05 m/s RMS against the reference (its own noise, 20 Hz, and timing).  Bound 0.1 m/s.
- The calibrated factor must match the median ground/wheel ratio of the calibration window
  within 0.3 %.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from msg_adapters.can_map import iter_decoded_log, load_can_map
from wheel_power_manager.config import load_surfaces
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import Estimate, SensorFrame
from wheel_power_manager.core.vehicle import Axle, EnergySource, VehicleParams
from wheel_power_manager.estimation import WheelStateEstimator

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "config" / "can" / "rav4_wheel_speeds_map.yaml"
CAL_S = 30.0


def rav4() -> VehicleParams:
    """A 2017–18 RAV4 (front-wheel drive), approximate public figures: 1650 kg, wheelbase
    2.66 m, track 1.6 m; the radius is the map's nominal radius (the ABS's km/h → rad/s)."""
    n = 4
    axle = dict(track_m=1.6, suspension_stiffness_npm=35000.0, suspension_damping_nspm=3500.0)
    return VehicleParams(
        name="rav4_2018", mass_kg=1650.0, cg_x_m=0.25, cg_y_m=0.0, cg_height_m=0.6,
        yaw_inertia_kgm2=2800.0, drag_area_m2=0.85, rotating_mass_factor=1.04,
        axles=(Axle(x_m=1.33, driven=True, steered=True, **axle),  # type: ignore[arg-type]
               Axle(x_m=-1.33, driven=False, steered=False, **axle)),  # type: ignore[arg-type]
        wheel_names=("a1_left", "a1_right", "a2_left", "a2_right"),
        joint_names=("fl", "fr", "rl", "rr"),
        rolling_radius_m=np.full(n, 0.35), wheel_inertia_kgm2=np.full(n, 1.2),
        efficiency_positive=np.full(n, 0.95), efficiency_negative=np.full(n, 0.93),
        max_torque_nm=np.array([2500.0, 2500.0, 0.0, 0.0]),
        min_torque_nm=np.full(n, -2500.0), max_power_w=np.full(n, 70000.0),
        energy=EnergySource(kind="fuel", specific_fuel_consumption_gpkwh=250.0,
                            transmission_efficiency=0.9))


@dataclass(frozen=True)
class Rav4Log:
    frames: list[SensorFrame]
    ground_t_s: np.ndarray
    ground_mps: np.ndarray


@pytest.fixture(scope="module")
def log(shared_data: Path) -> Rav4Log:
    data = shared_data / "comma2k19_rav4"
    cm = load_can_map(MAP, dbc_override=data / "toyota_new_mc_pt_generated.dbc")
    frames: list[SensorFrame] = []
    accel: float | None = None
    yaw: float | None = None
    fresh_kin = False
    for d in iter_decoded_log(data / "rav4_bus0.candump.log", cm):
        if d.message_name == "KINEMATICS":
            accel, yaw, fresh_kin = d.accel_x_mps2, d.yaw_rate_radps, True
        elif d.message_name == "WHEEL_SPEEDS":
            # One frame per wheel-speed message; the IMU only when a new sample came in,
            # so one KINEMATICS sample is never fused twice.
            frames.append(SensorFrame(
                t_s=d.t_s, wheel_speed_radps=np.array(d.wheel_speed_radps),
                wheel_torque_nm=np.full(4, np.nan),
                accel_mps2=(np.array([accel, np.nan, np.nan])
                            if fresh_kin and accel is not None else None),
                gyro_radps=np.array([0.0, 0.0, yaw]) if yaw is not None else None))
            fresh_kin = False
    assert cm.stats.rejected == 0 and len(frames) > 4000
    t = np.load(data / "global_pose" / "frame_times.npy")
    v = np.linalg.norm(np.load(data / "global_pose" / "frame_velocities_ecef.npy"), axis=1)
    return Rav4Log(frames, t, v)


def _run(log: Rav4Log, ground_until_s: float | None
         ) -> tuple[WheelStateEstimator, list[Estimate]]:
    veh = rav4()
    est = WheelStateEstimator(veh, uniform_terrain(load_surfaces()["dry_asphalt"], 4))
    t0 = log.frames[0].t_s
    gi = 0
    out = []
    for f in log.frames:
        ground = None
        # The newest ground-speed sample not yet used, if it is recent (≤ 1 frame old).
        while gi < len(log.ground_t_s) and log.ground_t_s[gi] <= f.t_s:
            if f.t_s - log.ground_t_s[gi] < 0.012:
                ground = float(log.ground_mps[gi])
            gi += 1
        if ground_until_s is None or f.t_s - t0 > ground_until_s:
            ground = None
        out.append(est.step(replace(f, ground_speed_mps=ground)))
    return est, out


def _speed_error(log: Rav4Log, ests: list[Estimate], t_from: float) -> np.ndarray:
    te = np.array([e.t_s for e in ests])
    ve = np.array([e.speed_mps for e in ests])
    m = (log.ground_t_s >= t_from) & (log.ground_t_s <= te[-1])
    return np.asarray(np.interp(log.ground_t_s[m], te, ve) - log.ground_mps[m])


def test_rav4_without_ground_speed(log: Rav4Log) -> None:
    est, ests = _run(log, None)
    err = _speed_error(log, ests, log.frames[0].t_s + 1.0)
    rms = float(np.sqrt(np.mean(err ** 2)))
    print(f"RAV4, no ground speed: RMS speed error {rms:.3f} m/s, mean {err.mean():+.3f}")
    assert rms < 0.3
    v = np.array([e.speed_mps for e in ests])
    std = np.sqrt(np.array([e.speed_var for e in ests]))
    assert np.all(std[200:] >= 0.01 * v[200:])  # it knows the radius is not calibrated
    assert np.array_equal(est.radius_factor, np.ones(4))  # held: nothing to calibrate with
    assert all(e.wheel_valid.all() for e in ests[10:])


def test_rav4_radius_calibrated_then_held(log: Rav4Log) -> None:
    est, ests = _run(log, CAL_S)
    t0 = log.frames[0].t_s
    err = _speed_error(log, ests, t0 + CAL_S + 0.5)
    rms = float(np.sqrt(np.mean(err ** 2)))
    k = est.radius_factor
    # The reference ratio, computed independently from the raw wheel speeds.
    tw = np.array([f.t_s for f in log.frames])
    wm = np.array([f.wheel_speed_radps.mean() for f in log.frames]) * 0.35
    m = (log.ground_t_s > t0 + 2.0) & (log.ground_t_s < t0 + CAL_S)
    ratio = float(np.median(log.ground_mps[m] / np.interp(log.ground_t_s[m], tw, wm)))
    slips = np.array([e.slip for e in ests[len(ests) // 2:]])
    print(f"RAV4, ground speed for {CAL_S:.0f} s then held: RMS speed error on the held-out "
          f"half {rms:.3f} m/s (mean {err.mean():+.3f}); radius factors {np.round(k, 4)} "
          f"(reference ratio {ratio:.4f}); slip mean front {slips[:, :2].mean():+.4f} rear "
          f"{slips[:, 2:].mean():+.4f}, p99 |s| {np.percentile(np.abs(slips), 99):.4f}")
    assert rms < 0.1
    assert abs(float(k.mean()) - ratio) < 0.003
    assert np.percentile(np.abs(slips), 99) < 0.03  # a car cruising does not slip 3 %
    assert all(np.isfinite(e.speed_mps) for e in ests)
