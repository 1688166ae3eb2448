#!/usr/bin/env python3
"""Benchmark of ``wpm replay --fast`` on a 100 Hz 8x8 bag (generated into a temp dir).

    .venv/bin/python bench/bench_replay.py                 # 60 s throughput + 1 h memory
    .venv/bin/python bench/bench_replay.py --hours 0.1     # shorter memory run
    .venv/bin/python bench/bench_replay.py --quick         # what `make bench` runs (~3 min)

1. Throughput, on 60 s of bag: control cycles per second, ratio to real time (target ≥ 50×)
   and the wall time per cycle (p50/p99/max: everything between two cycles — decoding the
   inputs that arrived, the pipeline, recording the outputs), for the full replay and for
   the pipeline alone (no output bag, no comparison strategy); the process CPU time per
   cycle, which is what the ratio would be on a core of its own (the machine is shared),
   split into the pipeline (``Pipeline.step`` and ``Pipeline.supply_estimate``) and the
   replay's own work, overall and in the steady state
   (from the second cycle on, without the start-up).
2. Memory over an hour-long bag: RSS at the start, the middle and the end of the replay
   (the report keeps sums and a bounded plot series; the output bag streams to disk).

Figures are wall-clock on a shared machine: quote them with the load (printed).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wheel_power_manager.compare_step import ComparisonStep  # noqa: E402
from wheel_power_manager.io.bag_replay import ReplayOptions, run_replay  # noqa: E402
from wheel_power_manager.pipeline import Pipeline  # noqa: E402
from wheel_power_manager.replay.engine import CycleRecord  # noqa: E402


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def make_bag(out: Path, name: str, duration_s: float) -> Path:
    t = time.perf_counter()
    subprocess.run([sys.executable, str(REPO / "test" / "tools" / "make_test_bags.py"),
                    "--out", str(out), "--duration", str(duration_s), "--name", name],
                   check=True, stdout=subprocess.DEVNULL)
    size = sum(p.stat().st_size for p in (out / name).iterdir()) / 1e6
    print(f"generated {name}: {duration_s:.0f} s of bag, {size:.0f} MB in "
          f"{time.perf_counter() - t:.0f} s")
    return out / name


class StepClock:
    """Process CPU time spent inside the pipeline (``Pipeline.step`` and
    ``Pipeline.supply_estimate``, and ``ComparisonStep.compare``, which does both for a
    comparison strategy: every strategy's pipeline): the rest of a replay's CPU time is the
    replay's own work (decoding, bookkeeping, recording)."""

    #: the pipeline's methods the replay calls per cycle (pipeline code, not the replay's)
    METHODS = ((Pipeline, "step"), (Pipeline, "supply_estimate"), (ComparisonStep, "compare"))

    def __init__(self) -> None:
        self.cpu_s = 0.0
        self._orig = {(cls, name): getattr(cls, name) for cls, name in self.METHODS}

    def _timed(self, orig: Any) -> Any:
        def timed(obj: Any, *args: Any) -> Any:
            t = time.process_time()
            try:
                return orig(obj, *args)
            finally:
                self.cpu_s += time.process_time() - t

        return timed

    def __enter__(self) -> StepClock:
        for (cls, name), orig in self._orig.items():
            setattr(cls, name, self._timed(orig))
        return self

    def __exit__(self, *exc: object) -> None:
        for (cls, name), orig in self._orig.items():
            setattr(cls, name, orig)


class CycleTimer:
    """Wall time between consecutive cycles; RSS samples every ``every`` cycles; process
    and ``Pipeline.step`` CPU time at the first and the latest cycle (the steady state,
    without the start-up: imports, opening the bags, the first cycle's templates)."""

    def __init__(self, every: int = 0, steps: StepClock | None = None) -> None:
        self.last: float | None = None
        self.dts: list[float] = []
        self.every = every
        self.n = 0
        self.rss: list[tuple[int, float]] = []
        self.steps = steps
        self.first_cpu = self.last_cpu = 0.0
        self.first_step = self.last_step = 0.0

    def __call__(self, rec: CycleRecord) -> None:
        now = time.perf_counter()
        self.last_cpu = time.process_time()
        self.last_step = self.steps.cpu_s if self.steps is not None else 0.0
        if self.last is not None:
            self.dts.append(now - self.last)
        else:
            self.first_cpu, self.first_step = self.last_cpu, self.last_step
        self.last = now
        self.n += 1
        if self.every and self.n % self.every == 0:
            self.rss.append((self.n, rss_mb()))


class WallTimer:
    """Only the wall time at every cycle (one perf_counter call): the observer of the
    headline run, so that its figures are the replay's own (the CPU clocks and the
    pipeline's timers of the breakdown run cost ≈ 15 µs per cycle here)."""

    def __init__(self, cycles: int) -> None:
        self.stamps = np.empty(cycles + 16)
        self.n = 0
        self._clock = time.perf_counter

    def __call__(self, rec: CycleRecord) -> None:
        n = self.n
        if n < self.stamps.shape[0]:
            self.stamps[n] = self._clock()
        self.n = n + 1


def throughput(bag: Path, out: Path, label: str, duration_s: float, **kw: Any) -> None:
    """Two replays of ``bag``: the headline (cycles/s, real-time factor, the wall time per
    cycle) uninstrumented but for one clock read per cycle, then the breakdown (CPU per
    cycle, the pipeline's share, start-up and shut-down) with CPU clocks around the
    pipeline's calls and at every cycle."""
    opts = replace(ReplayOptions(bags=(str(bag),), plots=False, duration_s=duration_s), **kw)
    if opts.out_dir:
        opts = replace(opts, out_dir=str(out / label))
    wall_timer = WallTimer(round(duration_s * opts.control_rate_hz))
    t = time.perf_counter()
    cpu_start = time.process_time()
    run = run_replay(opts, observer=wall_timer)
    wall = time.perf_counter() - t
    cpu = time.process_time() - cpu_start
    us = np.diff(wall_timer.stamps[:min(wall_timer.n, wall_timer.stamps.shape[0])]) * 1e6
    cycles = run.report.cycles
    per = 1e6 / cycles
    print(f"{label:<34} {cycles / wall:6.0f} cycles/s {run.report.duration_s / wall:5.1f}x real "
          f"time | per cycle p50 {np.percentile(us, 50):6.0f} us p99 "
          f"{np.percentile(us, 99):7.0f} us max {us.max():8.0f} us | CPU {cpu * per:5.0f}"
          f" us/cycle = {run.report.duration_s / cpu:4.1f}x real time on a free core")
    if opts.out_dir:
        opts = replace(opts, out_dir=str(out / (label + " (breakdown)")))
    with StepClock() as steps:
        timer = CycleTimer(steps=steps)
        cpu_start = time.process_time()
        run = run_replay(opts, observer=timer)
        cpu_end = time.process_time()
        cpu = cpu_end - cpu_start
    # CPU outside the steady state: up to the end of the first cycle (options, bags opened,
    # pipelines and writer set up, the first cycle's reference path) and after the last
    # cycle (finishing the engine, closing the output bag, the report files)
    start_up = timer.first_cpu - cpu_start
    shut_down = cpu_end - timer.last_cpu
    k = max(timer.n - 1, 1)
    cpu_ss = (timer.last_cpu - timer.first_cpu) / k * 1e6
    step_ss = (timer.last_step - timer.first_step) / k * 1e6
    print(f"{'':<34} breakdown run (timers on): CPU {cpu * per:5.0f} us/cycle, pipeline "
          f"{steps.cpu_s * per:5.0f} us, replay's own {(cpu - steps.cpu_s) * per:4.0f} us")
    print(f"{'':<34} steady state (cycle 2 to {timer.n}): CPU {cpu_ss:5.0f} us/cycle, "
          f"pipeline {step_ss:5.0f} us, replay's own {cpu_ss - step_ss:4.0f} us/cycle")
    print(f"{'':<34} start-up (to the end of cycle 1) {start_up * 1e3:5.0f} ms CPU, "
          f"shut-down (after the last cycle) {shut_down * 1e3:5.0f} ms CPU, together "
          f"{(start_up + shut_down) * per:4.0f} us/cycle")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=1.0, help="length of the memory run")
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--quick", action="store_true",
                    help="20 s of bag for the throughput, 2 min for the memory run")
    args = ap.parse_args(argv)
    seg_s = 20.0 if args.quick else 60.0
    hours = min(args.hours, 2.0 / 60.0) if args.quick else args.hours
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} "
          "(shared: figures are noisy)")
    print(f"interpreter: {sys.executable} (CPython {platform.python_version()}; "
          f"{sys.base_prefix})")
    with tempfile.TemporaryDirectory(prefix="wpm_bench_") as tmp:
        tmpd = Path(tmp)
        bag = make_bag(tmpd, "bench_segment", seg_s)
        # The first replay in a process imports what a replay needs on first use (rosbags'
        # type store, the message code): a cost of the process, not of the replay's rate,
        # measured here once so that every configuration below is measured alike.
        t = time.process_time()
        run_replay(ReplayOptions(bags=(str(bag),), plots=False, duration_s=1.0,
                                 out_dir=str(tmpd / "warm-up")))
        print(f"first replay in the process (1 s of bag): {time.process_time() - t:.2f} s CPU")
        throughput(bag, tmpd, "pipeline only (optimal)", seg_s, baselines=())
        throughput(bag, tmpd, "full: + output bag + equal_torque", seg_s, out_dir="x",
                   baselines=("equal_torque",))
        throughput(bag, tmpd, "full: + output bag, no baseline", seg_s, out_dir="y",
                   baselines=())
        if args.skip_memory:
            return 0
        long_s = hours * 3600.0
        bag = make_bag(tmpd, "bench_long", long_s)
        cycles = int(long_s * 100)
        timer = CycleTimer(every=max(cycles // 20, 1))
        start = rss_mb()
        t = time.perf_counter()
        run = run_replay(ReplayOptions(bags=(str(bag),), out_dir=str(tmpd / "long"),
                                       baselines=(), plots=True), observer=timer)
        wall = time.perf_counter() - t
        mid = min(timer.rss, key=lambda x: abs(x[0] - cycles // 2))[1] if timer.rss else 0.0
        print(f"memory over {long_s:.0f} s of bag ({run.report.cycles} cycles, {wall:.0f} s "
              f"wall, {run.report.duration_s / wall:.1f}x real time): RSS start "
              f"{start:.0f} MB, middle {mid:.0f} MB, end {rss_mb():.0f} MB")
        print("RSS samples (cycle, MB): " + ", ".join(f"{n}:{m:.0f}" for n, m in timer.rss))
    return 0


if __name__ == "__main__":
    sys.exit(main())
