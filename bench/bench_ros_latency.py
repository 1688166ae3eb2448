"""Latency of the composed suite: wheel-state arrival → torque command out (8 wheels).

The suite (``wheel_power_manager`` + ``power_monitor``, one executor) runs in this process;
a separate probe process publishes ``wheel_states`` (and the demand) at a fixed rate over
real DDS and receives ``wheel_power/torque_commands``.  Printed per rate:

- in-node latency: from the wheel_states callback entry to the command published (the whole
  control path: decode, frame, Pipeline.step, publish), p50 / p99 / max, and the ROS part
  of it (in-node minus Pipeline.step in the same cycle);
- end-to-end (100 Hz only): probe publish → probe receive of the next command, two
  inter-process DDS hops included (a command is matched to the newest input sent before
  it, so a latency beyond one period would be under-reported: compare with in-node);
- sustained: commands out / inputs in (≥ 0.98 and in-node p99 ≤ 2 ms counts as sustained);
- CPU of the suite process (time.process_time / wall, % of one core).

``--ros-layer``: the ROS layer's own CPU per cycle, with ``Pipeline.step`` replaced by a stub
returning real CycleOutputs (so the figure does not move with the pipeline's cost): the
wheel_states callback called directly (decode, frame, commands, status at 50 Hz of a 100 Hz
cycle, diagnostics, monitor), and the same fed by an in-process publisher through DDS and
the executor at 500 Hz (adds rmw take, executor dispatch and the publisher's own send).

    .venv/bin/python bench/bench_ros_latency.py [--quick] [--rates 100 200 500 1000]
    .venv/bin/python bench/bench_ros_latency.py --ros-layer

The machine is shared (2 cores): figures are noisy; run it on an idle machine to quote them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DOMAIN_ID = 1 + os.getpid() % 200
SPEED_RADPS = 5.0 / 0.6


def _stats_ms(samples_s: list[float]) -> dict[str, float]:
    if not samples_s:
        return {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    a = np.asarray(samples_s) * 1e3
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(np.max(a))}


# ----------------------------------------------------------------------------- probe process


def probe_main(rate_hz: float, duration_s: float, warmup_s: float) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.utilities import try_shutdown
    from ros_harness import Probe  # type: ignore[import-not-found]
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from wheel_power_manager.config import load_vehicle
    from wheel_power_manager.ros import topics
    from wheel_power_manager.ros.qos import command_qos

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    node = rclpy.create_node("bench_probe", context=ctx)
    probe = Probe(node, load_vehicle("man_10t_8x8").joint_names)
    sent: list[float] = []
    recv: list[float] = []
    lock = threading.Lock()

    def on_cmd(msg: Float64MultiArray) -> None:
        with lock:
            recv.append(time.perf_counter())

    node.create_subscription(Float64MultiArray, topics.TORQUE_COMMANDS, on_cmd, command_qos())
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    deadline = time.monotonic() + 20.0
    while probe.wheel_pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)
    period = 1.0 / rate_hz
    t0 = t_next = time.perf_counter()
    i = 0
    msg = JointState()
    msg.name = probe.joint_names
    while (now := time.perf_counter()) - t0 < warmup_s + duration_s:
        if i % max(1, int(rate_hz / 10)) == 0:
            probe.accel(0.3)
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.velocity = [SPEED_RADPS + 0.3 / 0.6 * (now - t0)] * len(msg.name)
        if now - t0 >= warmup_s:
            sent.append(time.perf_counter())
        probe.wheel_pub.publish(msg)
        i += 1
        t_next += period
        wait = t_next - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
    time.sleep(0.2)
    ex.shutdown(timeout_sec=1.0)
    th.join(timeout=2.0)
    node.destroy_node()
    try_shutdown(context=ctx)
    with lock:
        r = [t for t in recv if t >= (sent[0] if sent else 0.0)]
    e2e = []
    if rate_hz <= 100.0 and sent:
        s = np.asarray(sent)
        for t in r:
            k = int(np.searchsorted(s, t)) - 1
            # a command after the next sample was due answers the watchdog (the ramp to zero
            # once sending stops), not a sample: not a latency
            if k >= 0 and t - s[k] <= 1.0 / rate_hz:
                e2e.append(t - s[k])
    print(json.dumps({"sent": len(sent), "received": len(r), "e2e": _stats_ms(e2e)}))
    return 0


# ----------------------------------------------------------------------------- suite side


def run_rate(rate_hz: float, duration_s: float, warmup_s: float) -> dict[str, Any]:
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.utilities import try_shutdown

    from wheel_power_manager.ros.composed import build_suite
    from wheel_power_manager.ros.executor import ControlExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    suite = build_suite(context=ctx, parameter_overrides=[
        Parameter("control_rate_hz", value=float(rate_hz)),
        Parameter("stale_wheel_periods", value=max(5.0, rate_hz / 20.0))])
    ex = ControlExecutor(context=ctx)  # what the executable spins
    for n in suite.nodes:
        ex.add_node(n)
    done = threading.Event()
    ok: dict[str, bool] = {}

    def start() -> None:
        ok["v"] = suite.start()
        done.set()

    ex.create_task(start)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    done.wait(10.0)
    assert ok.get("v"), "suite did not start"
    control = suite.manager.control
    assert control is not None
    env = dict(os.environ, PYTHONPATH=f"{REPO}:{REPO / 'test'}")
    proc = subprocess.Popen([sys.executable, __file__, "--probe", "--rate", str(rate_hz),
                             "--duration", str(duration_s), "--warmup", str(warmup_s),
                             "--domain", str(DOMAIN_ID)], stdout=subprocess.PIPE, env=env)
    # Measure only the steady part: wait for the warm-up inputs to start arriving.
    deadline = time.monotonic() + 30.0
    while control.wheel_samples == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(warmup_s)
    control.latency.samples_s.clear()
    control.latency.step_s.clear()
    control.latency.enabled = True
    cpu0, wall0, cycles0 = time.process_time(), time.perf_counter(), control.cycles
    time.sleep(duration_s)
    cpu1, wall1, cycles1 = time.process_time(), time.perf_counter(), control.cycles
    control.latency.enabled = False
    stdout, _ = proc.communicate(timeout=60.0)
    probe = json.loads(stdout.decode().strip().splitlines()[-1])
    in_node = _stats_ms(list(control.latency.samples_s))
    k = min(len(control.latency.samples_s), len(control.latency.step_s))
    overhead = _stats_ms([a - b for a, b in zip(control.latency.samples_s[:k],
                                                  control.latency.step_s[:k], strict=True)])
    ex.shutdown(timeout_sec=1.0)
    th.join(timeout=2.0)
    for n in suite.nodes:
        n.destroy_node()
    try_shutdown(context=ctx)
    ratio = probe["received"] / max(probe["sent"], 1)
    return {"rate_hz": rate_hz, "in_node_ms": in_node, "ros_overhead_ms": overhead,
            "e2e_ms": probe["e2e"],
            "sent": probe["sent"], "received": probe["received"], "out_in_ratio": ratio,
            "cycles_per_s": (cycles1 - cycles0) / (wall1 - wall0),
            "cpu_pct": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
            "sustained": ratio >= 0.98 and in_node["p99"] <= 2.0}


def pipeline_alone(n: int = 300) -> dict[str, float]:
    """Pipeline.step on its own (same parameters, synthetic consistent inputs): the floor
    under the in-node latency."""
    from wheel_power_manager.core.types import Demand, SensorFrame
    from wheel_power_manager.ros.manager_node import build_pipeline
    from wheel_power_manager.ros.params import validate

    p = build_pipeline(validate({}))
    times = []
    for k in range(n + 50):
        t = k * 0.01
        w = np.full(8, SPEED_RADPS + 0.3 / 0.6 * t)
        frame = SensorFrame(t_s=t, wheel_speed_radps=w, wheel_torque_nm=np.full(8, np.nan))
        t0 = time.perf_counter()
        p.step(t, frame, Demand(t_s=t, accel_x_mps2=0.3) if k % 10 == 0 else None)
        if k >= 50:
            times.append(time.perf_counter() - t0)
    return _stats_ms(times)


def ros_layer(n: int = 3000, rate_hz: float = 500.0, duration_s: float = 4.0
              ) -> dict[str, float]:
    """CPU µs per cycle of the ROS layer alone (see the module docstring)."""
    import dataclasses

    import rclpy
    from rclpy.parameter import Parameter
    from ros_harness import RosHarness  # type: ignore[import-not-found]
    from sensor_msgs.msg import JointState

    from wheel_power_manager.ros import topics
    from wheel_power_manager.ros.composed import build_suite
    from wheel_power_manager.ros.qos import sensor_qos

    h = RosHarness(isolated=True)
    suite = build_suite(context=h.context,
                        parameter_overrides=[Parameter("control_rate_hz", value=100.0)])
    h.add(*suite.nodes)
    assert h.run(suite.start)
    m = suite.manager
    control, inputs = m.control, m.inputs
    assert control is not None and inputs is not None and m.params is not None
    joints = list(m.params.vehicle.joint_names)

    def wheels(t: float) -> JointState:
        msg = JointState(name=joints, velocity=[SPEED_RADPS] * len(joints))
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int((t % 1.0) * 1e9)
        return msg

    for i in range(20):  # real outputs from the real pipeline
        h.run(lambda i=i: inputs._wheel_cb(wheels(1000.0 + 0.01 * i)))
    base = control.last_output
    assert base is not None
    # 10 ms apart: the status topics go out every second cycle, as at 100 Hz
    outs = [dataclasses.replace(base, t_s=base.t_s + 0.01 * (i + 1)) for i in range(n)]
    k = [0]

    def stub(t_s: float, frame: Any, demand: Any) -> Any:
        k[0] += 1
        return outs[k[0] % n]

    control.pipeline.step = stub  # type: ignore[method-assign]
    msgs = [wheels(2000.0 + 0.01 * i) for i in range(n)]

    def direct() -> float:
        c0 = time.process_time()
        for msg in msgs:
            inputs._wheel_cb(msg)
        return (time.process_time() - c0) / n * 1e6

    direct_us = min(h.run(direct, timeout_s=120.0) for _ in range(3))
    node = rclpy.create_node("ros_layer_feed", context=h.context)
    h.nodes.append(node)  # destroyed by h.close(); publishes only, so not spun
    pub = node.create_publisher(JointState, topics.WHEEL_STATES, sensor_qos())
    time.sleep(0.5)  # local match
    cycles0, c0, w0 = control.cycles, time.process_time(), time.perf_counter()
    t_next, i = w0, 0
    while time.perf_counter() - w0 < duration_s:
        pub.publish(wheels(3000.0 + i / rate_hz))
        i += 1
        t_next += 1.0 / rate_hz
        time.sleep(max(0.0, t_next - time.perf_counter()))
    time.sleep(0.05)
    cycles = control.cycles - cycles0
    cpu_s = time.process_time() - c0
    h.close()
    return {"direct_us": direct_us, "executor_us": cpu_s / max(cycles, 1) * 1e6,
            "sent": float(i), "cycles": float(cycles)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs (make bench)")
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 200.0, 500.0, 1000.0])
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--warmup", type=float, default=0.5)
    ap.add_argument("--ros-layer", action="store_true",
                    help="the ROS layer's CPU per cycle (Pipeline.step stubbed)")
    ap.add_argument("--probe", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--rate", type=float, default=100.0, help=argparse.SUPPRESS)
    ap.add_argument("--domain", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.probe:
        global DOMAIN_ID
        DOMAIN_ID = a.domain if a.domain is not None else DOMAIN_ID
        return probe_main(a.rate, a.duration, a.warmup)
    if a.ros_layer:
        sys.path.insert(0, str(REPO / "test"))
        layer = ros_layer()
        print(f"ROS layer CPU per cycle (Pipeline.step stubbed, load average "
              f"{os.getloadavg()[0]:.1f}): callback called directly "
              f"{layer['direct_us']:.0f} µs; through DDS + executor at 500 Hz "
              f"{layer['executor_us']:.0f} µs ({layer['cycles']:.0f} cycles of "
              f"{layer['sent']:.0f} sent, the sender's publish included)")
        return 0
    duration = a.duration if a.duration is not None else (3.0 if a.quick else 10.0)
    print(f"bench_ros_latency: composed suite, 8 wheels (man_10t_8x8), {duration:.0f} s per "
          f"rate, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    alone = pipeline_alone()
    print(f"Pipeline.step alone: p50 {alone['p50']:.3f} ms, p99 {alone['p99']:.3f} ms, "
          f"max {alone['max']:.2f} ms")
    print(f"{'rate Hz':>8} {'in-node p50':>11} {'p99':>7} {'max':>7} {'ROS p50':>8} "
          f"{'p99':>7} {'e2e p50':>8} {'p99':>7} {'out/in':>7} {'cycles/s':>9} {'CPU %':>6}"
          "  sustained")
    best = 0.0
    for rate in a.rates:
        r = run_rate(rate, duration, a.warmup)
        n, e, o = r["in_node_ms"], r["e2e_ms"], r["ros_overhead_ms"]
        print(f"{rate:8.0f} {n['p50']:11.3f} {n['p99']:7.3f} {n['max']:7.2f} "
              f"{o['p50']:8.3f} {o['p99']:7.3f} {e['p50']:8.3f} {e['p99']:7.3f} {r['out_in_ratio']:7.3f} "
              f"{r['cycles_per_s']:9.1f} {r['cpu_pct']:6.1f}  {'yes' if r['sustained'] else 'no'}",
              flush=True)
        if r["sustained"]:
            best = max(best, rate)
    print(f"highest sustained rate: {best:.0f} Hz (target >= 500 Hz, p99 <= 2 ms); "
          "figures from a shared, loaded machine are noisy")
    return 0


if __name__ == "__main__":
    sys.exit(main())
