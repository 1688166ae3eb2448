"""Benchmark: 60 s of the MAN 8x8 (paper_fig4), 1 kHz plant, 100 Hz control.

Prints, by CPU time (``time.process_time``; wall times on a shared 2-core machine follow the
other users' load, so they are printed but not the figure to judge by):
  1. the plant's kernel alone: one control period (10 plant steps, driveline inside) per call;
  2. the plant alone (mechatronic driveline, fixed torques, sensors every period), per step;
  3. the standard mechanical driveline (LSD) closed loop with the driver (``sim.runner.run``);
  4. the full closed loop with the product pipeline (``run(sc, "optimal")``), split into
     ``Pipeline.step`` and everything else — the simulator's own cost (plant, drivelines,
     sensors, terrain, driver, recording, runner loop) — with p50 / p99 per control cycle.

    .venv/bin/python bench/bench_sim.py [--duration 60] [--quick]

``--quick`` simulates 10 s instead of 60 s.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import wheel_power_manager.pipeline  # noqa: F401  (its kernels load here, not inside a timing)
from wheel_power_manager.core.types import Demand, SensorFrame
from wheel_power_manager.sim.runner import WheelTorqueController, run
from wheel_power_manager.sim.scenario import load_scenario
from wheel_power_manager.sim.simulation import Simulation


class _Timed:
    """A controller wrapper that adds up the CPU time of the wrapped controller's steps."""

    def __init__(self, inner: WheelTorqueController) -> None:
        self.inner = inner
        self.name = inner.name
        self.cpu_s: list[float] = []
        self.marks: list[float] = []

    def step(self, t_s: float, frame: SensorFrame, demand: Demand) -> np.ndarray:
        c0 = time.process_time()
        self.marks.append(c0)
        out = self.inner.step(t_s, frame, demand)
        self.cpu_s.append(time.process_time() - c0)
        return out


def _pct(x: np.ndarray) -> str:
    a = x * 1e3
    return f"p50 {np.percentile(a, 50):.3f}  p99 {np.percentile(a, 99):.3f} ms"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--quick", action="store_true", help="simulate 10 s instead of 60 s")
    args = ap.parse_args()
    dur = 10.0 if args.quick else args.duration
    sc = load_scenario("paper_fig4")
    steps = dur * sc.plant_rate_hz
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
          f"{dur:.0f} s simulated, plant {sc.plant_rate_hz:.0f} Hz, control "
          f"{sc.control_rate_hz:.0f} Hz, {sc.vehicle.name}")
    period = 1.0 / sc.control_rate_hz
    n = round(dur * sc.control_rate_hz)
    torque = np.full(8, 1500.0)

    sim = Simulation.from_scenario(sc)
    sim.advance(torque, period)
    per = round(period * sc.plant_rate_hz)
    assert sim.mechatronic is not None
    arrays = sim.mechatronic.arrays
    c0 = time.process_time()
    for _ in range(n):
        sim.plant.advance(per, 1.0 / sc.plant_rate_hz, arrays)
    cpu = time.process_time() - c0
    print(f"plant kernel (one call per period):   {cpu:5.2f} s CPU, "
          f"{cpu / steps * 1e6:.2f} µs per plant step")

    sim = Simulation.from_scenario(sc)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        sim.advance(torque, period)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"plant only (mechatronic, sensors):    {cpu:5.2f} s CPU ({wall:5.2f} s wall), "
          f"{cpu / steps * 1e6:.1f} µs CPU per plant step")

    t0, c0 = time.perf_counter(), time.process_time()
    run(sc, "standard", duration_s=dur)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"standard driveline closed loop:       {cpu:5.2f} s CPU ({wall:5.2f} s wall), "
          f"{cpu / dur:.3f} s CPU per simulated s")

    timed: list[_Timed] = []

    def wrap(ctrl: WheelTorqueController) -> WheelTorqueController:
        timed.append(_Timed(ctrl))
        return timed[0]

    t0, c0 = time.perf_counter(), time.process_time()
    run(sc, "optimal", duration_s=dur, wrap_controller=wrap)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    pipe = np.asarray(timed[0].cpu_s)
    marks = np.asarray(timed[0].marks)
    rest = np.diff(marks) - pipe[:-1]  # per cycle: everything between two pipeline steps
    own = cpu - float(pipe.sum())
    print(f"full pipeline closed loop:            {cpu:5.2f} s CPU ({wall:5.2f} s wall): "
          f"Pipeline.step {pipe.sum():5.2f} s, simulator {own:5.2f} s "
          f"({own / steps * 1e6:.1f} µs per plant step); target ≤ 10 s for 60 s: "
          f"{'met' if cpu <= 10.0 * dur / 60.0 else 'NOT met'} by CPU time")
    print(f"  per control cycle (CPU): Pipeline.step {_pct(pipe)};  simulator {_pct(rest)}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
