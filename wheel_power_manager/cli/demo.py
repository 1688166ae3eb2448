"""``wpm demo``: the composed ROS suite drives the simulated 8x8 over a virtual CAN bus
through the paper_fig4 scenario, in real time.

In one process: the ``wheel_power_manager`` suite (control node + CAN bridge + power
monitor, one executor), the simulated drive ECUs on a python-can ``virtual`` bus applying
the commanded torques to the simulated wheels, the driver's demand / IMU / ground speed on
ROS topics, and a rosbag recorder.  Meanwhile a second process runs the standard driveline
offline for the comparison.  Prints a live status line, then the comparison; writes the PNG
report and the bag into ``--out``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ..errors import WpmError
from ..sim.runner import RunRecord


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper_fig4",
                        help="scenario name or YAML (default: paper_fig4)")
    parser.add_argument("--duration", type=float, default=None,
                        help="seconds to run (default: the scenario's duration)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="directory for the PNG report and the rosbag (default: out/demo)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap",
                        help="rosbag storage (default: mcap)")
    parser.add_argument("--no-compare", action="store_true",
                        help="skip the offline standard-driveline run")


def _standard_run(scenario_name: str, duration_s: float) -> RunRecord:
    """The comparison run, offline, in a worker process."""
    from ..sim.runner import run
    from ..sim.scenario import load_scenario

    return run(load_scenario(scenario_name), "standard", duration_s=duration_s)


def run(args: argparse.Namespace) -> int:
    from ..sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    duration = float(args.duration) if args.duration is not None else scenario.duration_s
    if not duration > 0.0:
        raise WpmError(f"--duration must be > 0, got {duration}")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    pool: concurrent.futures.ProcessPoolExecutor | None = None
    std_future: concurrent.futures.Future[RunRecord] | None = None
    # With cores to spare the offline run goes alongside; on a 2-core machine it would
    # starve the real-time loop, so it runs afterwards.
    parallel = (os.cpu_count() or 1) >= 4
    if not args.no_compare and parallel:
        # Started before rclpy exists in this process ("spawn": no forked DDS state).
        pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        std_future = pool.submit(_standard_run, args.scenario, duration)
    try:
        demo_rec, bag_path, counts = _real_time_run(scenario, duration, out, args.storage)
        std_rec: RunRecord | None = None
        if std_future is not None:
            std_rec = std_future.result()
        elif not args.no_compare:
            print(f"running the standard driveline offline for the comparison "
                  f"({duration:.0f} s simulated) ...", flush=True)
            std_rec = _standard_run(args.scenario, duration)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    _report(scenario, demo_rec, std_rec, out, bag_path, counts)
    return 0


def _real_time_run(scenario: Any, duration: float, out: Path, storage: str
                   ) -> tuple[RunRecord, Path, dict[str, int]]:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.utilities import try_shutdown

    from ..ros.composed import build_suite
    from ..ros.demo_plant import DemoPlant
    from ..ros.recorder import BagRecorder
    from ..ros.runtime import freeze_heap, make_executor

    context = Context()
    rclpy.init(context=context, args=[])
    channel = f"wpm_demo_{os.getpid()}"
    overrides = {
        "vehicle": scenario.vehicle.name,
        "terrain.wheels": [s.name for s in scenario.terrain.surfaces],
        "strategy": "optimal", "control_rate_hz": float(scenario.control_rate_hz),
        "status_rate_hz": 10.0, "can.enabled": True, "can.interface": "virtual",
        "can.channel": channel, "can.wheel_states_from_can": True,
    }
    suite = build_suite(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    trips: dict[str, int] = {}

    def count_trips(out: Any) -> None:
        if out.command.safe_state:
            for reason in out.command.reasons or ("safe state",):
                trips[reason] = trips.get(reason, 0) + 1

    suite.manager.observers.append(count_trips)
    bag_path = out / f"{scenario.name}_demo_bag_{time.strftime('%Y%m%d_%H%M%S')}"
    recorder = BagRecorder(bag_path, storage=storage, context=context)
    vehicle_node = rclpy.create_node("wpm_demo_vehicle", context=context)
    clock = vehicle_node.get_clock()
    plant = DemoPlant(scenario, vehicle_node, channel, duration,
                      now_ns=lambda: clock.now().nanoseconds)
    executor = make_executor(context)
    for node in (*suite.nodes, recorder, vehicle_node):
        executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, name="wpm-demo-executor", daemon=True)
    spinner.start()
    try:
        if not _in_executor(executor, suite.start):
            raise WpmError("the suite did not start (see the log above)")
        deadline = time.monotonic() + 10.0
        while vehicle_node.count_subscribers("wheel_power/accel_demand") < 1:
            if time.monotonic() > deadline:
                raise WpmError("the suite did not subscribe to the demand")
            time.sleep(0.02)
        print(f"wpm demo: {scenario.name}, {duration:.0f} s in real time, "
              f"{scenario.vehicle.name} on CAN virtual:{channel}", flush=True)
        freeze_heap()
        plant.start()
        _status_loop(plant, suite, duration)
    finally:
        plant.stop()
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        for node in suite.nodes:  # control node first: its zero reaches the CAN bridge
            node.destroy_node()
        recorder.close()
        recorder.destroy_node()
        vehicle_node.destroy_node()
        try_shutdown(context=context)
    cycles = suite.manager.control.cycles if suite.manager.control is not None else 0
    if trips:
        print("safety gate in safe state: " + ", ".join(
            f"{reason} ({n} cycles)" for reason, n in sorted(trips.items())), flush=True)
    st = plant.drives.stats
    print(f"{cycles} control cycles for {plant.cycles_done} plant periods "
          f"({plant.status.overruns} late); drives: {st.accepted} commands accepted, "
          f"{st.rejected} rejected, {st.timeouts} command timeouts (zero torque)", flush=True)
    return plant.record("optimal (ROS suite over CAN)"), bag_path, recorder.counts


def _in_executor(executor: Any, fn: Any) -> bool:
    done = threading.Event()
    box: dict[str, bool] = {}

    def task() -> None:
        try:
            box["ok"] = bool(fn())
        finally:
            done.set()

    executor.create_task(task)
    executor.wake()
    return done.wait(10.0) and box.get("ok", False)


def _status_loop(plant: Any, suite: Any, duration: float) -> None:
    tty = sys.stdout.isatty()
    last_print = 0.0
    while not plant.done():
        time.sleep(0.25)
        now = time.monotonic()
        if not tty and now - last_print < 2.0:
            continue
        last_print = now
        st = plant.status
        out = suite.manager.last_output
        trip = suite.monitor.trip
        alloc = str(out.allocation.status) if out is not None else "-"
        gate = ("SAFE: " + "; ".join(out.command.reasons)) if out is not None \
            and out.command.safe_state else "ok"
        eta = trip.running_gear_efficiency
        cons = trip.consumption_per_km
        unit = "g/km" if suite.monitor.trip.energy.kind == "fuel" else "Wh/km"
        line = (f"t {st.t_s:5.1f}/{duration:.0f} s  v {st.speed_mps:5.2f} m/s "
                f"(target {st.target_mps:4.2f})  ΣT {st.torque_sum_nm / 1e3:6.2f} kN·m  "
                f"η_rg {eta:5.3f}  {cons:6.1f} {unit}  alloc {alloc:<9} gate {gate:<12.40} "
                f"lag {st.lag_s * 1e3:4.0f} ms")
        print(("\r" + line) if tty else line, end="" if tty else "\n", flush=True)
    if tty:
        print(flush=True)


def _report(scenario: Any, demo: RunRecord, std: RunRecord | None, out: Path, bag: Path,
            counts: dict[str, int]) -> None:
    from ..sim.metrics import gain, summarize
    from ..sim.report import write_png

    v = scenario.vehicle
    runs = [demo] + ([std] if std is not None else [])
    summaries = [summarize(r, v) for r in runs]
    unit = summaries[0].consumption_unit
    print(f"\n{scenario.name}: {scenario.description}")
    print(f"{'driveline':<34} {'η_rg':>7} {'η_δ':>7} {'η_M':>7} {unit:>8} {'dist m':>8} "
          f"{'min p_μ':>8}")
    for s in summaries:
        print(f"{s.driveline:<34} {s.running_gear_efficiency:7.4f} {s.slip_efficiency:7.4f} "
              f"{s.driveline_efficiency:7.4f} {s.consumption_per_km:8.1f} {s.distance_m:8.1f} "
              f"{s.min_p_mu:8.3f}")
    if std is not None:
        g = gain(summaries[0], summaries[1])
        print(f"ROS suite (optimal split) vs {g.reference}: running-gear efficiency "
              f"{g.running_gear_pct:+.2f} %, consumption {g.consumption_saving_pct:+.2f} % "
              "saved")
    rt = demo.wall_time_s / max(float(demo.t_s[-1]), 1e-9) if demo.t_s.size else float("nan")
    print(f"real-time factor {rt:.2f} (wall / simulated); "
          f"{sum(counts.values())} messages recorded on {sum(1 for c in counts.values() if c)} "
          "topics")
    png = write_png(runs, v, out / f"{scenario.name}_demo.png",
                    title=f"wpm demo — {scenario.name}: ROS suite over CAN vs standard")
    print(f"report: {png}\nrosbag: {bag}")
