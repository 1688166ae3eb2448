"""Cost of one WheelStateEstimator.step for 4, 8 and 16 wheels (wall and CPU µs).

Run: ``.venv/bin/python bench/bench_estimation.py [--steps N | --quick]``.  Frames are synthetic
(steady acceleration, small slip, noisy sensors, ground speed at 10 Hz, known torques), so
every branch of a normal cycle runs: wheel bank, gate, tyre inverse, stacked filterpy update,
radius calibration on ground-speed cycles, loads, friction.  The machine is shared: figures
are noisy, compare them on the same machine only.
"""

from __future__ import annotations

import argparse
import platform
import time
from dataclasses import replace

import numpy as np

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import SensorFrame
from wheel_power_manager.core.vehicle import VehicleParams, default_wheel_names
from wheel_power_manager.estimation import WheelStateEstimator


def sixteen_wheeler() -> VehicleParams:
    """The 8x8 stretched to 8 axles (for the scaling figure only)."""
    v = load_vehicle("man_10t_8x8")
    axles = v.axles + tuple(replace(a, x_m=a.x_m - 6.0) for a in v.axles)

    def tile(a: np.ndarray) -> np.ndarray:
        return np.tile(a, 2)

    return replace(v, name="stretched_16x16", mass_kg=2 * v.mass_kg, axles=axles,
                   wheel_names=default_wheel_names(8),
                   joint_names=tuple(f"{n}_joint" for n in default_wheel_names(8)),
                   rolling_radius_m=tile(v.rolling_radius_m),
                   wheel_inertia_kgm2=tile(v.wheel_inertia_kgm2),
                   efficiency_positive=tile(v.efficiency_positive),
                   efficiency_negative=tile(v.efficiency_negative),
                   max_torque_nm=tile(v.max_torque_nm), min_torque_nm=tile(v.min_torque_nm),
                   max_power_w=tile(v.max_power_w))


def frames(vehicle: VehicleParams, steps: int, rate_hz: float = 100.0
           ) -> list[SensorFrame]:
    rng = np.random.default_rng(1)
    n = vehicle.n_wheels
    r = vehicle.rolling_radius_m
    out = []
    for k in range(steps):
        t = (k + 1) / rate_hz
        v = 5.0 + 0.5 * t % 20.0
        slip = 0.01 + 0.002 * rng.standard_normal(n)
        omega = v / (r * (1.0 - slip)) + 0.02 * rng.standard_normal(n)
        torque = 0.5 * vehicle.mass_kg * 9.81 / n * 0.05 * r + 5.0 * rng.standard_normal(n)
        out.append(SensorFrame(
            t_s=t, wheel_speed_radps=omega, wheel_torque_nm=torque,
            accel_mps2=np.array([0.5 + 0.05 * rng.standard_normal(), 0.0, 9.81]),
            gyro_radps=np.zeros(3),
            ground_speed_mps=v + 0.05 * rng.standard_normal() if k % 10 == 0 else None))
    return out


def bench(vehicle: VehicleParams, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Wall and CPU time of each step after the first tenth (caches, initialisation), µs.
    CPU time (``time.process_time``) is what to compare on a shared machine."""
    ter = uniform_terrain(load_surfaces()["dry_asphalt"], vehicle.n_wheels)
    est = WheelStateEstimator(vehicle, ter)
    fs = frames(vehicle, steps)
    wall = np.empty(steps)
    cpu = np.empty(steps)
    for i, f in enumerate(fs):
        t0 = time.perf_counter()
        c0 = time.process_time()
        est.step(f)
        cpu[i] = time.process_time() - c0
        wall[i] = time.perf_counter() - t0
    return wall[steps // 10:] * 1e6, cpu[steps // 10:] * 1e6


def reference_kf_us(steps: int) -> float:
    """p50 of a bare filterpy 4-state KF predict + 1-row update: the yardstick for this
    machine's speed at the time of the run (design.md quotes ~20 µs on an idle one)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=4, dim_z=1)
    kf.x = np.zeros(4)
    kf.P = np.eye(4)
    f = np.eye(4)
    q = 1e-3 * np.eye(4)
    h = np.array([[1.0, 0.0, 0.0, 0.0]])
    r = np.array([[0.01]])
    z = np.array([1.0])
    t = np.empty(steps)
    for i in range(steps):
        t0 = time.perf_counter()
        kf.predict(F=f, Q=q)
        kf.update(z, R=r, H=h)
        t[i] = time.perf_counter() - t0
    return float(np.percentile(t, 50) * 1e6)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--quick", action="store_true", help="500 steps (make bench)")
    args = ap.parse_args()
    if args.quick:
        args.steps = 500
    print(f"estimator step cost, {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()} (shared machine: noisy)")
    print(f"reference: bare filterpy KF predict+update p50 {reference_kf_us(args.steps):.1f} µs")
    print(f"{'':6} {'wall µs':^35} {'CPU µs':^26}")
    print(f"{'wheels':>6} {'min':>8} {'p50':>8} {'p99':>8} {'max':>8} "
          f"{'p50':>8} {'p99':>8} {'mean':>8}")
    for veh in (load_vehicle("hmmwv_4x4"), load_vehicle("man_10t_8x8"), sixteen_wheeler()):
        t, c = bench(veh, args.steps)
        print(f"{veh.n_wheels:>6} {t.min():8.1f} {np.percentile(t, 50):8.1f} "
              f"{np.percentile(t, 99):8.1f} {t.max():8.1f} {np.percentile(c, 50):8.1f} "
              f"{np.percentile(c, 99):8.1f} {c.mean():8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
