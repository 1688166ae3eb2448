"""Benchmark: 60 s of the MAN 8x8 (paper_fig4), 1 kHz plant, 100 Hz control.

Prints the wall time and the ratio to real time of
  1. the plant alone (mechatronic driveline, torques from a fixed schedule),
  2. the plant with the standard mechanical driveline (LSD) and the driver,
  3. the full closed loop with the product pipeline (estimator, allocator, gate),
and, for 3, p50 / p99 / max of the per-cycle wall time split into pipeline and plant.
Figures are noisy on a shared 2-core machine: quote the load average with them.

    .venv/bin/python bench/bench_sim.py [--duration 60] [--quick]

``--quick`` simulates 10 s instead of 60 s.  On a shared machine judge by the CPU times
(time.process_time), which other users' load disturbs much less than the wall times.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from wheel_power_manager.core.types import Demand
from wheel_power_manager.sim.driver import Driver
from wheel_power_manager.sim.runner import PipelineController, run
from wheel_power_manager.sim.scenario import load_scenario
from wheel_power_manager.sim.simulation import Simulation


def _pct(x: list[float]) -> str:
    a = np.asarray(x) * 1e3
    return f"p50 {np.percentile(a, 50):.3f}  p99 {np.percentile(a, 99):.3f}  max {a.max():.3f} ms"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--quick", action="store_true", help="simulate 10 s instead of 60 s")
    args = ap.parse_args()
    dur = 10.0 if args.quick else args.duration
    sc = load_scenario("paper_fig4")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
          f"{dur:.0f} s simulated, plant {sc.plant_rate_hz:.0f} Hz, control "
          f"{sc.control_rate_hz:.0f} Hz, {sc.vehicle.name}")

    sim = Simulation.from_scenario(sc)
    n = int(dur * sc.control_rate_hz)
    torque = np.full(8, 1500.0)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        sim.advance(torque, 1.0 / sc.control_rate_hz)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"plant only (mechatronic):       {wall:6.2f} s wall ({cpu:5.2f} s CPU), "
          f"{wall / dur:.3f} × real time, {cpu / (dur * sc.plant_rate_hz) * 1e6:.0f} µs CPU "
          "per plant step")

    t0, c0 = time.perf_counter(), time.process_time()
    run(sc, "standard", duration_s=dur)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"standard driveline closed loop: {wall:6.2f} s wall ({cpu:5.2f} s CPU), "
          f"{wall / dur:.3f} × real time")

    sim = Simulation.from_scenario(sc)
    ctrl = PipelineController(sc.vehicle, sc.terrain, "optimal", sc.control_rate_hz)
    driver = Driver(sc.driver)
    frame = sim.sensors.measure(sim.truth())
    t_pipe: list[float] = []
    t_plant: list[float] = []
    period = 1.0 / sc.control_rate_hz
    t0, c0 = time.perf_counter(), time.process_time()
    c_pipe = 0.0
    c_plant = 0.0
    for k in range(n):
        tr = sim.truth()
        demand, steer = driver.step(k * period, tr.speed_mps, tr.yaw_rate_radps)
        sim.set_steer(steer)
        a, ca = time.perf_counter(), time.process_time()
        cmd = ctrl.step(k * period, frame, Demand(t_s=k * period,
                                                  accel_x_mps2=demand.accel_x_mps2))
        b, cb = time.perf_counter(), time.process_time()
        c_pipe += cb - ca
        frame = sim.advance(cmd, period)
        c_plant += time.process_time() - cb
        t_pipe.append(b - a)
        t_plant.append(time.perf_counter() - b)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"full pipeline closed loop:      {wall:6.2f} s wall ({cpu:5.2f} s CPU, of which "
          f"pipeline {c_pipe:5.2f} s, plant + sensors {c_plant:5.2f} s), "
          f"{wall / dur:.3f} × real time "
          f"(target ≤ 10 s for 60 s: {'met' if wall <= 10.0 * dur / 60.0 else 'NOT met'})")
    print(f"  pipeline per cycle: {_pct(t_pipe)}  (sum {sum(t_pipe):.2f} s)")
    print(f"  plant per cycle (10 steps + sensors): {_pct(t_plant)}  (sum {sum(t_plant):.2f} s)")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
