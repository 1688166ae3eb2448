"""Cost of one whole control cycle, ``Pipeline.step``, for 4, 8 and 16 wheels.

Per vehicle one drive of N cycles at 100 Hz (accelerating at 0.5 m/s², wheel speeds with a
little slip and sensor noise, IMU every cycle, ground speed every 10th cycle): estimate →
inverse dynamics → optimal allocation → safety gate → power balance.  Printed per wheel
count: wall time per step (p50, p99, max, µs) and CPU time per step (``time.process_time``
over the whole run divided by the number of steps, µs).  The machine is shared, so wall-clock
percentiles are noisy; CPU time over many steps is the figure to compare runs by.  The same
inputs are then replayed through the two big stages alone (a fresh estimator on the recorded
frames, a fresh allocator on the recorded problems, warm-started in sequence) to give their
CPU time per step.  Their sum taken from the step's CPU is the "overhead" column.  The last
three columns split one more run of Pipeline.step in situ: the CPU inside its estimator and
allocator calls, and the rest of the step.  Each stage costs more inside the step than
alone (it shares the caches with the other stage and the rest of the step); "overhead"
books that extra on the pipeline, the in-situ "rest" does not.

Run: ``.venv/bin/python bench/bench_pipeline.py [--steps N | --quick]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_estimation import sixteen_wheeler

from wheel_power_manager.allocation import build_problem, make_allocator
from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import AllocationProblem, Demand, SensorFrame
from wheel_power_manager.core.vehicle import VehicleParams
from wheel_power_manager.estimation import WheelStateEstimator
from wheel_power_manager.pipeline import Pipeline

DT_S = 0.01
T = TypeVar("T")


def inputs(vehicle: VehicleParams, steps: int) -> list[tuple[float, SensorFrame, Demand]]:
    rng = np.random.default_rng(7)
    n = vehicle.n_wheels
    r = vehicle.rolling_radius_m
    out = []
    for k in range(steps):
        t = (k + 1) * DT_S
        v = 5.0 + 0.5 * (t % 20.0)
        slip = 0.01 + 0.001 * rng.standard_normal(n)
        omega = v / (r * (1.0 - slip)) + 0.02 * rng.standard_normal(n)
        frame = SensorFrame(
            t_s=t, wheel_speed_radps=omega, wheel_torque_nm=np.full(n, np.nan),
            accel_mps2=np.array([0.5 + 0.05 * rng.standard_normal(), 0.0, 9.80665]),
            gyro_radps=np.zeros(3),
            ground_speed_mps=v + 0.05 * rng.standard_normal() if k % 10 == 0 else None)
        out.append((t, frame, Demand(t_s=t, accel_x_mps2=0.5)))
    return out


def run(vehicle: VehicleParams, steps: int) -> dict[str, float]:
    terrain = uniform_terrain(load_surfaces()["concrete"], vehicle.n_wheels)
    feed = inputs(vehicle, steps)
    warm = steps // 10
    pipe = Pipeline(vehicle, terrain)
    wall = np.empty(steps)
    frames: list[tuple[SensorFrame, np.ndarray]] = []
    problems: list[AllocationProblem] = []
    for i, (t, frame, demand) in enumerate(feed):
        applied = pipe.gate.last_torque_nm
        t0 = time.perf_counter()
        out = pipe.step(t, frame, demand)
        wall[i] = time.perf_counter() - t0
        frames.append((frame, applied))
        est = out.estimate
        problems.append(build_problem(
            vehicle, speed_mps=est.speed_mps, required_force_n=out.traction.total_force_n,
            normal_load_n=est.normal_load_n, friction=est.friction_peak,
            tire_b=terrain.tire_b, tire_c=terrain.tire_c, tire_e=terrain.tire_e,
            rolling_radius_m=est.rolling_radius_m, previous_torque_nm=applied,
            max_torque_step_nm=pipe.gate.max_step_up_nm(pipe.period_s)))
    res = {"wall_p50": float(np.percentile(wall[warm:], 50) * 1e6),
           "wall_p99": float(np.percentile(wall[warm:], 99) * 1e6),
           "wall_max": float(wall[warm:].max() * 1e6)}

    estimator = WheelStateEstimator(vehicle, terrain)
    for frame, applied in frames[:warm]:
        estimator.step(frame, applied_torque_nm=applied)
    c0 = time.process_time()
    for frame, applied in frames[warm:]:
        estimator.step(frame, applied_torque_nm=applied)
    res["cpu_estimator"] = (time.process_time() - c0) / (steps - warm) * 1e6

    allocator = make_allocator("optimal", vehicle.n_wheels)
    for p in problems[:warm]:
        allocator.allocate(p)
    c0 = time.process_time()
    for p in problems[warm:]:
        allocator.allocate(p)
    res["cpu_allocate"] = (time.process_time() - c0) / (steps - warm) * 1e6
    return res


def cpu_step_only(vehicle: VehicleParams, steps: int) -> float:
    """CPU time per Pipeline.step with nothing else in the loop, µs."""
    terrain = uniform_terrain(load_surfaces()["concrete"], vehicle.n_wheels)
    feed = inputs(vehicle, steps)
    warm = steps // 10
    pipe = Pipeline(vehicle, terrain)
    for t, frame, demand in feed[:warm]:
        pipe.step(t, frame, demand)
    c0 = time.process_time()
    for t, frame, demand in feed[warm:]:
        pipe.step(t, frame, demand)
    return (time.process_time() - c0) / (steps - warm) * 1e6


def cpu_in_situ(vehicle: VehicleParams, steps: int) -> tuple[float, float, float]:
    """CPU per Pipeline.step spent inside its estimator.step and allocator.allocate calls,
    and in the rest of the step (the pipeline's own work), measured in the same run, µs.
    The rest includes the four timer calls per step (~1-2 µs here)."""
    terrain = uniform_terrain(load_surfaces()["concrete"], vehicle.n_wheels)
    feed = inputs(vehicle, steps)
    warm = steps // 10
    pipe = Pipeline(vehicle, terrain)
    spent = {"est": 0.0, "alloc": 0.0}

    def timed(fn: Callable[..., T], key: str) -> Callable[..., T]:
        def call(*args: Any, **kwargs: Any) -> T:
            c0 = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[key] += time.process_time() - c0
        return call

    setattr(pipe.estimator, "step", timed(pipe.estimator.step, "est"))  # noqa: B010
    setattr(pipe.allocator, "allocate", timed(pipe.allocator.allocate, "alloc"))  # noqa: B010
    for t, frame, demand in feed[:warm]:
        pipe.step(t, frame, demand)
    spent["est"] = spent["alloc"] = 0.0
    c0 = time.process_time()
    for t, frame, demand in feed[warm:]:
        pipe.step(t, frame, demand)
    total = (time.process_time() - c0) / (steps - warm) * 1e6
    est = spent["est"] / (steps - warm) * 1e6
    alloc = spent["alloc"] / (steps - warm) * 1e6
    return est, alloc, total - est - alloc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--quick", action="store_true", help="600 steps")
    args = ap.parse_args()
    if args.quick:
        args.steps = 600
    load = os.getloadavg()
    print(f"Pipeline.step cost, {platform.processor() or platform.machine()}, python "
          f"{platform.python_version()}, {os.cpu_count()} cores, load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (shared machine: wall times are noisy)")
    print("overhead = CPU − est CPU − alloc CPU (stages replayed alone); in situ: CPU inside "
          "estimator.step / allocator.allocate during Pipeline.step, and the rest of the step")
    print(f"{'wheels':>6} {'p50 µs':>8} {'p99 µs':>8} {'max µs':>8} {'CPU µs':>8} "
          f"{'est CPU':>8} {'alloc CPU':>9} {'overhead':>8} | {'in situ: est':>12} "
          f"{'alloc':>6} {'rest':>6}")
    for veh in (load_vehicle("hmmwv_4x4"), load_vehicle("man_10t_8x8"), sixteen_wheeler()):
        r = run(veh, args.steps)
        cpu = cpu_step_only(veh, args.steps)
        est, alloc, rest = cpu_in_situ(veh, args.steps)
        overhead = cpu - r["cpu_estimator"] - r["cpu_allocate"]
        print(f"{veh.n_wheels:>6} {r['wall_p50']:8.0f} {r['wall_p99']:8.0f} "
              f"{r['wall_max']:8.0f} {cpu:8.0f} {r['cpu_estimator']:8.0f} "
              f"{r['cpu_allocate']:9.0f} {overhead:8.0f} | {est:12.0f} {alloc:6.0f} "
              f"{rest:6.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
