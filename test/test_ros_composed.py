"""The composed suite spun in-process; a probe node publishes inputs and checks the outputs
over real DDS: torques equal to the Pipeline called directly, staleness → zero in the stated
time, e-stop latch, lifecycle transitions through the lifecycle services, bad messages."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from lifecycle_msgs.msg import Transition
from rclpy.parameter import Parameter
from ros_harness import Probe, RosHarness, drive, wait_for
from std_srvs.srv import SetBool

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.pipeline import CycleOutput
from wheel_power_manager.ros import topics
from wheel_power_manager.ros.composed import ComposedSuite, build_suite
from wheel_power_manager.ros.control import watchdog_period_s
from wheel_power_manager.ros.manager_node import build_pipeline
from wheel_power_manager.ros.params import read_parameters, validate

VEHICLE = load_vehicle("man_10t_8x8")
MAX_T = np.asarray(VEHICLE.max_torque_nm)
MIN_T = np.asarray(VEHICLE.min_torque_nm)
SPEED_RADPS = 5.0 / 0.6  # 5 m/s on 0.6 m wheels
#: wheel-state and control rate of these tests: 50 Hz keeps the suite, the probe and the
#: executor within the CPU a shared 2-core machine leaves them
RATE_HZ = 50.0
#: stated in doc/ros.md: stale after 5 periods + the ramp (≤ 50 ms) + a watchdog period;
#: the rest is slack for a loaded 2-core machine
STALE_WHEEL_BOUND_S = 5 / RATE_HZ + 0.05 + watchdog_period_s(RATE_HZ) + 0.15


def feed(probe: Probe, duration_s: float, speed_radps: float,
         accel_mps2: float | None = None) -> None:
    drive(probe, duration_s, speed_radps, accel_mps2=accel_mps2, rate_hz=RATE_HZ,
          demand_every=5)


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    h = RosHarness(isolated=True)
    yield h
    h.close()


def start(ros: RosHarness, autostart: bool = True, **overrides: Any
          ) -> tuple[ComposedSuite, Probe]:
    overrides.setdefault("control_rate_hz", RATE_HZ)
    params = [Parameter(k, value=v) for k, v in overrides.items()]
    suite = build_suite(context=ros.context, parameter_overrides=params)
    ros.add(*suite.nodes)
    probe = ros.probe(VEHICLE.joint_names)
    if autostart:
        assert ros.run(suite.start)
        discovered(probe)
    return suite, probe


def discovered(probe: Probe) -> None:
    """The suite hears the probe and the probe the suite (after configure)."""
    assert wait_for(lambda: probe.wheel_pub.get_subscription_count() >= 1
                    and probe.accel_pub.get_subscription_count() >= 1
                    and probe.node.count_publishers(topics.TORQUE_COMMANDS) >= 1, 20.0)
    time.sleep(0.1)  # let the command reader match before the first command


def assert_safe(commands: list[tuple[float, np.ndarray]], scale: float = 1.0) -> None:
    assert commands, "no command received"
    for _, c in commands:
        assert c.shape == (8,)
        assert np.all(np.isfinite(c)), c
        assert np.all(c <= scale * MAX_T + 1e-9) and np.all(c >= scale * MIN_T - 1e-9), c


def test_torques_equal_the_pipeline_called_directly(ros: RosHarness) -> None:
    suite, probe = start(ros, autostart=False)
    ros.run(suite.manager.trigger_configure)
    pipeline = suite.manager.pipeline
    assert pipeline is not None
    calls: list[tuple[float, Any, Any, CycleOutput]] = []
    real_step = pipeline.step

    def recording_step(t_s: float, frame: Any, demand: Any) -> CycleOutput:
        out = real_step(t_s, frame, demand)
        calls.append((t_s, frame, demand, out))
        return out

    pipeline.step = recording_step  # type: ignore[method-assign]
    ros.run(suite.manager.trigger_activate)
    discovered(probe)
    feed(probe, 0.6, SPEED_RADPS, accel_mps2=0.5)
    time.sleep(0.1)
    received = probe.commands()
    assert len(calls) >= 15 and len(received) >= 10
    # Replay the exact inputs the node saw into a fresh Pipeline built from the same
    # parameters: the commands must be identical.
    fresh = build_pipeline(validate(read_parameters(suite.manager)))
    replayed = [fresh.step(t, f, d).command.torque_nm for t, f, d, _ in calls]
    sent = [out.command.torque_nm for *_, out in calls]
    # OSQP's adaptive rho is time-based, so a replay agrees to solver tolerance only.
    np.testing.assert_allclose(np.array(replayed), np.array(sent), rtol=1e-3, atol=0.5)
    # What came over DDS is what the pipeline produced, in order.
    sent_list = [s.tolist() for s in sent]
    idx = 0
    for k, (_, cmd) in enumerate(received):
        assert cmd.tolist() in sent_list[idx:], (k, idx, [r[1][0] for r in received[:k + 2]],
                                                 [x[0] for x in sent_list[:idx + 3]])
        idx = sent_list.index(cmd.tolist(), idx)
    assert max(np.max(np.abs(c)) for _, c in received) > 100.0, "no traction torque"
    assert_safe(received)
    # The JointState command carries the same torques, named by joint.
    wheel_cmds = probe.rec.wheel_commands
    assert wheel_cmds and list(wheel_cmds[-1][1].name) == list(VEHICLE.joint_names)
    assert list(wheel_cmds[-1][1].effort) in sent_list


def test_stale_wheel_states_ramp_to_zero_in_the_stated_time(ros: RosHarness) -> None:
    _, probe = start(ros)
    feed(probe, 0.6, SPEED_RADPS, accel_mps2=0.5)
    t_stop = time.perf_counter()
    assert np.max(np.abs(probe.commands()[-1][1])) > 100.0
    assert wait_for(lambda: not np.any(probe.commands()[-1][1]), 2.0)
    t_zero = next(t for t, c in probe.commands() if t > t_stop and not np.any(c))
    assert t_zero - t_stop <= STALE_WHEEL_BOUND_S, t_zero - t_stop
    assert_safe(probe.commands())
    gate = [st for st in probe.statuses("safety_gate") if st.level == bytes([3])]
    assert gate and "wheel states stale" in gate[-1].message


def test_stale_demand_ramps_to_zero(ros: RosHarness) -> None:
    _, probe = start(ros)
    probe.accel(0.5)
    t_demand = time.perf_counter()
    feed(probe, 0.45, SPEED_RADPS)
    assert np.max(np.abs(probe.commands()[-1][1])) > 100.0, "torque before the demand aged"
    feed(probe, 0.4, SPEED_RADPS)  # wheels keep coming, the demand is now > 0.5 s old
    t_on = next(t for t, c in probe.commands() if t > t_demand and np.any(c))
    t_zero = next(t for t, c in probe.commands() if t > t_on and not np.any(c))
    assert 0.5 - 0.05 <= t_zero - t_demand <= 0.5 + 0.05 + 0.15, t_zero - t_demand
    assert "demand stale" in probe.statuses("safety_gate")[-1].message


def test_emergency_stop_latches_until_cleared(ros: RosHarness) -> None:
    suite, probe = start(ros)
    probe.client(SetBool, topics.EMERGENCY_STOP)  # discovered before the test's timing
    feed(probe, 0.5, SPEED_RADPS, accel_mps2=0.5)
    assert np.max(np.abs(probe.commands()[-1][1])) > 100.0
    assert probe.call(SetBool, topics.EMERGENCY_STOP, SetBool.Request(data=True)).success
    t_stop = time.perf_counter()
    feed(probe, 0.4, SPEED_RADPS, accel_mps2=0.5)
    after = [c for t, c in probe.commands() if t > t_stop + 0.1]
    assert after and all(not np.any(c) for c in after), "torque while the e-stop is latched"
    estop = probe.statuses("emergency_stop")
    assert estop and estop[-1].level == bytes([2])
    assert any("emergency stop" in st.message for st in probe.statuses("safety_gate"))
    # Cleared: torque comes back (ramping up).
    assert probe.call(SetBool, topics.EMERGENCY_STOP, SetBool.Request(data=False)).success
    t_clear = time.perf_counter()
    feed(probe, 0.5, SPEED_RADPS, accel_mps2=0.5)
    assert np.max(np.abs(probe.commands()[-1][1])) > 100.0
    assert_safe([(t, c) for t, c in probe.commands() if t > t_clear])
    assert suite.manager.pipeline is not None and not suite.manager.pipeline.gate.emergency_stop


def test_lifecycle_transitions_and_zero_torque_on_deactivate(ros: RosHarness) -> None:
    _, probe = start(ros, autostart=False)
    node = "wheel_power_manager"
    assert probe.lifecycle_state(node) == "unconfigured"
    assert probe.change_state(node, Transition.TRANSITION_CONFIGURE)
    assert probe.lifecycle_state(node) == "inactive"
    discovered(probe)
    feed(probe, 0.2, SPEED_RADPS, accel_mps2=0.5)
    assert not probe.commands(), "an inactive node published commands"
    assert probe.change_state(node, Transition.TRANSITION_ACTIVATE)
    feed(probe, 0.6, SPEED_RADPS, accel_mps2=0.5)
    assert np.max(np.abs(probe.commands()[-1][1])) > 100.0
    assert probe.change_state(node, Transition.TRANSITION_DEACTIVATE)
    assert wait_for(lambda: not np.any(probe.commands()[-1][1]), 2.0), \
        "deactivate did not send zero torque"
    n_before = len(probe.commands())
    feed(probe, 0.2, SPEED_RADPS, accel_mps2=0.5)
    assert len(probe.commands()) == n_before, "commands after deactivate"
    assert probe.change_state(node, Transition.TRANSITION_CLEANUP)
    assert probe.lifecycle_state(node) == "unconfigured"
    assert probe.change_state(node, Transition.TRANSITION_CONFIGURE)
    assert probe.change_state(node, Transition.TRANSITION_ACTIVATE)
    feed(probe, 0.3, SPEED_RADPS, accel_mps2=0.5)
    assert len(probe.commands()) > n_before
    assert probe.change_state(node, Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert probe.lifecycle_state(node) == "finalized"
    assert wait_for(lambda: not np.any(probe.commands()[-1][1]), 2.0)
    assert_safe(probe.commands())


def test_bad_messages_never_give_a_bad_command(ros: RosHarness) -> None:
    _, probe = start(ros)
    joints = list(VEHICLE.joint_names)
    bad: list[dict[str, Any]] = [
        {"names": [*joints[:7], "typo_wheel_joint"]},
        {"names": joints[:6], "speed_radps": [SPEED_RADPS] * 6},
        {"speed_radps": [SPEED_RADPS] * 7 + [math.nan]},
        {"speed_radps": [math.inf] * 8},
        {"speed_radps": [SPEED_RADPS] * 7},
        {"effort": [1.0] * 3},
        {"speed_radps": [1e9] * 8},
        {"stamp_s": "back"},  # time going backwards (0.2 s before the previous sample)
    ]
    t0 = t_next = time.perf_counter()
    for i in range(60):
        if i % 5 == 0:
            probe.accel(0.5)
        good = SPEED_RADPS + 0.5 / 0.6 * (time.perf_counter() - t0)
        if i % 2:
            kw = dict(bad[(i // 2) % len(bad)])
            if kw.get("stamp_s") == "back":
                kw["stamp_s"] = probe.node.get_clock().now().nanoseconds * 1e-9 - 0.2
            probe.wheels(kw.pop("speed_radps", good), **kw)
        else:
            probe.wheels(good)
        if i == 30:  # a non-finite demand too
            probe.accel(math.nan)
        t_next += 1.0 / RATE_HZ
        time.sleep(max(0.0, t_next - time.perf_counter()))
    assert np.max(np.abs(probe.commands()[-1][1])) > 100.0, "good samples stopped driving"
    time.sleep(0.1)
    assert_safe(probe.commands())
    reasons = " | ".join(st.message for st in probe.statuses("input wheel_states"))
    for text in ("unknown joint", "missing", "non-finite", "velocity has 7", "effort has 3",
                 "sanity bound", "backwards"):
        assert text in reasons, (text, reasons)
    assert any("not finite" in st.message for st in probe.statuses("input wheel_power/accel"))


def test_torque_scale_limits_the_commands_at_run_time(ros: RosHarness) -> None:
    suite, probe = start(ros)
    feed(probe, 0.4, SPEED_RADPS, accel_mps2=2.5)
    res = ros.run(lambda: suite.manager.set_parameters(
        [Parameter("limits.torque_scale", value=0.1)]))
    assert res[0].successful
    t_set = time.perf_counter()
    feed(probe, 0.3, SPEED_RADPS, accel_mps2=2.5)
    after = [(t, c) for t, c in probe.commands() if t > t_set + 0.05]
    assert_safe(after, scale=0.1)
    assert max(np.max(np.abs(c)) for _, c in after) > 0.05 * MAX_T[0]


def test_wrench_demand_is_delivered_as_wheel_torques(ros: RosHarness) -> None:
    """A force demand (WrenchStamped) comes out as torques whose Σ T_i / r_i is that force."""
    suite, probe = start(ros)
    force_n = 20000.0
    t0 = t_next = time.perf_counter()
    while time.perf_counter() - t0 < 0.8:
        probe.wrench(force_n)
        for _ in range(5):
            # the vehicle accelerates under the force: F / m, wheels follow
            probe.wheels(SPEED_RADPS + force_n / VEHICLE.mass_kg / 0.6
                         * (time.perf_counter() - t0))
            t_next += 1.0 / RATE_HZ
            time.sleep(max(0.0, t_next - time.perf_counter()))
    out = suite.manager.last_output
    assert out is not None and not out.command.safe_state, out and out.command.reasons
    r = out.estimate.rolling_radius_m
    delivered = float(np.sum(out.command.torque_nm / r))
    assert abs(out.allocation.total_force_n - force_n) < 0.02 * force_n
    assert abs(delivered - force_n) < 0.05 * force_n, delivered
    assert_safe(probe.commands())


def test_frame_times_keep_the_stamp_spacing_under_arrival_jitter(ros: RosHarness) -> None:
    suite, _ = start(ros)
    inputs = suite.manager.inputs
    assert inputs is not None
    inputs.reset()
    # Samples stamped 10 ms apart arriving in bursts: the frame times keep the 10 ms.
    arrivals = [100.000, 100.021, 100.0211, 100.035]
    stamps = [50.00, 50.01, 50.02, 50.03]
    times = [inputs.frame_time_s(a, s) for a, s in zip(arrivals, stamps, strict=True)]
    np.testing.assert_allclose(np.diff(times), 0.01, atol=1e-9)
    # A sample can never be timed after its arrival.
    assert inputs.frame_time_s(100.0352, 50.04) == 100.0352
    # Too far behind the arrival (a dropout): re-anchored on the arrival time.
    assert inputs.frame_time_s(101.0, 50.05) == 101.0
    # Unstamped samples use the arrival time; never backwards or repeated.
    assert inputs.frame_time_s(101.01, None) == 101.01
    assert inputs.frame_time_s(101.005, None) > 101.01
