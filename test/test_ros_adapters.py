"""msg_adapters for ROS: JointState/Imu/Odometry/Accel/Wrench in, commands/estimates/
diagnostics out — with rclpy messages and with rosbags-decoded messages."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import AccelStamped, WrenchStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray

from msg_adapters.ros_inputs import (
    JointStateDecoder,
    MonotonicStamps,
    accel_to_demand,
    imu_to_reading,
    odometry_ground_speed_mps,
    stamp_to_s,
    wrench_to_demand,
)
from msg_adapters.ros_outputs import (
    ESTIMATE_SCALARS,
    ESTIMATE_WHEEL_ROWS,
    AllocationEncoder,
    EstimateCodec,
    TorqueCommandEncoder,
    diagnostic_array,
    efficiency_msg,
    labels_of,
    mobility_msg,
    time_msg,
    torque_from_array_msg,
    velocity_msg,
)
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core.types import Estimate
from wheel_power_manager.diagnostics import ERROR, Diagnostic
from wheel_power_manager.errors import InputError

VEHICLE = load_vehicle("man_10t_8x8")
JOINTS = list(VEHICLE.joint_names)
TS = get_typestore(Stores.ROS2_JAZZY)


def js(names: list[str], velocity: list[float], effort: list[float] | None = None,
       sec: int = 10, nanosec: int = 500_000_000) -> JointState:
    m = JointState(name=names, velocity=velocity, effort=effort or [])
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    return m


def bag_js(names: list[str], velocity: list[float], effort: list[float]) -> object:
    """The same message as rosbags decodes it (dataclasses, numpy arrays)."""
    t = TS.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=10,
                                                                              nanosec=500),
                                      frame_id="")
    return t["sensor_msgs/msg/JointState"](header=header, name=names,
                                           position=np.zeros(0), velocity=np.array(velocity),
                                           effort=np.array(effort))


# ----------------------------------------------------------------------------- JointState


def test_joint_state_is_reordered_by_name_into_wheel_order() -> None:
    dec = JointStateDecoder(JOINTS)
    order = [7, 0, 3, 1, 6, 2, 5, 4]
    names = [JOINTS[i] for i in order]
    speeds = [float(10 + i) for i in order]
    torques = [float(100 * i) for i in order]
    r = dec.decode(js(names, speeds, torques))
    np.testing.assert_array_equal(r.speed_radps, np.arange(8) + 10.0)
    np.testing.assert_array_equal(r.torque_nm, np.arange(8) * 100.0)
    assert r.stamp_s == pytest.approx(10.5)
    # The cached permutation is reused for the same name list and redone for another.
    r2 = dec.decode(js(JOINTS, [1.0] * 8))
    np.testing.assert_array_equal(r2.speed_radps, np.ones(8))
    assert np.all(np.isnan(r2.torque_nm))  # no effort = torque not measured


def test_rosbags_message_decodes_like_the_rclpy_one() -> None:
    dec = JointStateDecoder(JOINTS)
    speeds = [float(i) for i in range(8)]
    a = dec.decode(js(JOINTS, speeds, speeds))
    b = dec.decode(bag_js(JOINTS, speeds, speeds))
    np.testing.assert_array_equal(a.speed_radps, b.speed_radps)
    np.testing.assert_array_equal(a.torque_nm, b.torque_nm)
    assert b.stamp_s == pytest.approx(10.0000005)


@pytest.mark.parametrize(("names", "velocity", "effort", "reason"), [
    (JOINTS[:7], [1.0] * 7, None, "missing"),
    ([*JOINTS, "steering_joint"], [1.0] * 9, None, "unknown joint"),
    ([*JOINTS[:7], "typo_joint"], [1.0] * 8, None, "unknown joint"),
    ([*JOINTS[:7], JOINTS[0]], [1.0] * 8, None, "repeat"),
    (JOINTS, [1.0] * 7, None, "velocity has 7"),
    (JOINTS, [1.0] * 8, [1.0] * 5, "effort has 5"),
    (JOINTS, [1.0] * 7 + [math.nan], None, "non-finite"),
    (JOINTS, [1.0] * 7 + [math.inf], None, "non-finite"),
    (JOINTS, [1.0] * 8, [0.0] * 7 + [math.nan], "non-finite"),
    (JOINTS, [1.0] * 7 + [5000.0], None, "sanity bound"),
    ([], [], None, "missing"),
])
def test_bad_joint_states_are_rejected_with_a_reason(names: list[str], velocity: list[float],
                                                     effort: list[float] | None,
                                                     reason: str) -> None:
    dec = JointStateDecoder(JOINTS)
    with pytest.raises(InputError, match=reason):
        dec.decode(js(names, velocity, effort))


def test_unknown_joints_can_be_ignored_when_configured() -> None:
    dec = JointStateDecoder(JOINTS, ignore_unknown_joints=True)
    r = dec.decode(js(["steer_left", *JOINTS, "steer_right"], [9.0, *range(8), 9.0]))
    np.testing.assert_array_equal(r.speed_radps, np.arange(8.0))
    with pytest.raises(InputError, match="missing"):
        dec.decode(js(["steer_left", *JOINTS[1:]], [9.0] * 8))


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(-2000, 2000)), min_size=0, max_size=10),
       st.integers(0, 10))
def test_decoder_never_returns_non_finite_speeds(values: list[float], n_names: int) -> None:
    dec = JointStateDecoder(JOINTS)
    try:
        r = dec.decode(js(JOINTS[:n_names], values))
    except InputError:
        return
    assert np.all(np.isfinite(r.speed_radps)) and r.speed_radps.shape == (8,)


# ----------------------------------------------------------------------------- IMU, odom, demand


def test_imu_reading_and_missing_fields() -> None:
    m = Imu()
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = 1.0, -0.5, 9.8
    m.angular_velocity.z = 0.2
    r = imu_to_reading(m)
    assert r.stamp_s is None  # zero stamp = unset
    np.testing.assert_array_equal(r.accel_mps2, [1.0, -0.5, 9.8])
    np.testing.assert_array_equal(r.gyro_radps, [0.0, 0.0, 0.2])
    m.angular_velocity_covariance[0] = -1.0  # "not provided"
    assert imu_to_reading(m).gyro_radps is None
    m.linear_acceleration_covariance[0] = -1.0
    with pytest.raises(InputError, match="neither"):
        imu_to_reading(m)
    m2 = Imu()
    m2.linear_acceleration.x = math.nan
    with pytest.raises(InputError, match="non-finite"):
        imu_to_reading(m2)


def test_odometry_speed_and_demands() -> None:
    o = Odometry()
    o.twist.twist.linear.x = 4.5
    assert odometry_ground_speed_mps(o) == (None, 4.5)
    o.twist.twist.linear.x = math.inf
    with pytest.raises(InputError):
        odometry_ground_speed_mps(o)
    a = AccelStamped()
    a.accel.linear.x, a.accel.angular.z = 1.5, 0.1
    d = accel_to_demand(a, t_s=3.0)
    assert (d.t_s, d.accel_x_mps2, d.yaw_accel_radps2, d.force_n) == (3.0, 1.5, 0.1, None)
    with pytest.raises(InputError, match="no header stamp"):
        accel_to_demand(a)
    a.accel.linear.x = math.nan
    with pytest.raises(InputError, match="not finite"):
        accel_to_demand(a, t_s=3.0)
    w = WrenchStamped()
    w.header.stamp.sec = 7
    w.wrench.force.x, w.wrench.torque.z = 12000.0, -300.0
    d = wrench_to_demand(w)
    assert (d.t_s, d.force_n, d.yaw_moment_nm) == (7.0, 12000.0, -300.0)


def test_stamps_going_backwards_are_rejected_but_a_big_jump_restarts() -> None:
    order = MonotonicStamps(reset_after_s=10.0)
    order.check("wheel_states", 100.0)
    order.check("wheel_states", 100.01)
    with pytest.raises(InputError, match="backwards"):
        order.check("wheel_states", 100.0)
    with pytest.raises(InputError, match="backwards"):
        order.check("wheel_states", 100.01)  # a repeat is not newer either
    order.check("imu/data", 50.0)  # per source
    assert order.check("wheel_states", 1.0) is True  # bag loop / restarted simulator
    order.check("wheel_states", None)  # unset stamps are not checked
    with pytest.raises(InputError):
        stamp_to_s(type("T", (), {"sec": 1, "nanosec": 2_000_000_000})())


# ----------------------------------------------------------------------------- outputs


def test_torque_command_messages_are_labelled_in_wheel_order() -> None:
    enc = TorqueCommandEncoder(VEHICLE.wheel_names, VEHICLE.joint_names)
    t = np.arange(8.0) * 10.0
    arr = enc.array_msg(t)
    assert list(arr.data) == list(t)
    assert labels_of(arr.layout.dim[0]) == VEHICLE.wheel_names
    assert arr.layout.dim[0].size == 8
    np.testing.assert_array_equal(torque_from_array_msg(arr, VEHICLE.wheel_names), t)
    jsm = enc.joint_state_msg(t, 12.25)
    assert list(jsm.name) == JOINTS and list(jsm.effort) == list(t)
    assert (jsm.header.stamp.sec, jsm.header.stamp.nanosec) == (12, 250_000_000)
    with pytest.raises(InputError, match="non-finite"):
        enc.array_msg(np.array([0.0] * 7 + [math.nan]))
    with pytest.raises(InputError, match="shape"):
        enc.array_msg(np.zeros(4))
    other = Float64MultiArray(data=[0.0] * 8)
    other.layout = enc.array_msg(t).layout
    other.layout.dim[0].label = "x,y,z,a,b,c,d,e"
    with pytest.raises(InputError, match="labelled"):
        torque_from_array_msg(other, VEHICLE.wheel_names)


def test_reused_messages_serialize_like_fresh_ones() -> None:
    """A publisher's reused message (``reuse`` / ``out``) equals a freshly built one, also
    when refilled from a different cycle (message ``==`` compares every field; serialized
    bytes are not compared, CDR padding is not zero-filled)."""
    from wheel_power_manager.config import load_surfaces
    from wheel_power_manager.core.terrain import uniform_terrain
    from wheel_power_manager.core.types import Demand, SensorFrame
    from wheel_power_manager.pipeline import Pipeline

    pipe = Pipeline(VEHICLE, uniform_terrain(load_surfaces()["concrete"], VEHICLE.n_wheels))
    frames = [SensorFrame(t_s=0.01 * k, wheel_speed_radps=np.full(8, 8.0 + 0.01 * k),
                          wheel_torque_nm=np.full(8, np.nan)) for k in range(1, 4)]
    outs = [pipe.step(f.t_s, f, Demand(t_s=0.0, accel_x_mps2=0.5)) for f in frames]
    cmd = TorqueCommandEncoder(VEHICLE.wheel_names, VEHICLE.joint_names)
    est, alloc = EstimateCodec(VEHICLE.wheel_names), AllocationEncoder(VEHICLE.wheel_names)
    vel = velocity_msg(outs[0].estimate)
    eff, mob = efficiency_msg(outs[0].balance, 1.0), mobility_msg(outs[0].mobility)
    for out in outs:  # refilled every time, compared with fresh messages
        torque = out.command.torque_nm + 1.0
        pairs = [(cmd.messages(torque, out.t_s)[0], cmd.array_msg(torque)),
                 (cmd.messages(torque, out.t_s)[1], cmd.joint_state_msg(torque, out.t_s)),
                 (est.encode(out.estimate, reuse=True), est.encode(out.estimate)),
                 (alloc.wheels_msg(out.allocation, reuse=True),
                  alloc.wheels_msg(out.allocation)),
                 (alloc.status_msg(out.allocation, "optimal", reuse=True),
                  alloc.status_msg(out.allocation, "optimal")),
                 (velocity_msg(out.estimate, out=vel), velocity_msg(out.estimate)),
                 (efficiency_msg(out.balance, out.consumption_per_km, out=eff),
                  efficiency_msg(out.balance, out.consumption_per_km)),
                 (mobility_msg(out.mobility, out=mob), mobility_msg(out.mobility))]
        for reused, fresh in pairs:
            assert reused == fresh, type(fresh)
    assert est.encode(outs[0].estimate, reuse=True) is est.encode(outs[1].estimate, reuse=True)


def test_estimate_round_trips_through_its_message() -> None:
    n = 8
    rng = np.random.default_rng(1)
    e = Estimate(t_s=5.5, speed_mps=4.2, speed_var=0.01, accel_mps2=0.3, accel_var=0.02,
                 yaw_rate_radps=0.05, grade_rad=0.01, slip=rng.uniform(0, 0.1, n),
                 slip_var=rng.uniform(0, 1e-3, n), normal_load_n=rng.uniform(1e4, 3e4, n),
                 normal_load_var=rng.uniform(1, 10, n), rolling_radius_m=np.full(n, 0.6),
                 friction_utilisation=rng.uniform(0, 1, n),
                 friction_peak=rng.uniform(0.3, 1, n), friction_peak_var=np.full(n, 0.01),
                 wheel_valid=np.array([True] * 7 + [False]))
    codec = EstimateCodec(VEHICLE.wheel_names)
    msg = codec.encode(e)
    assert msg.layout.data_offset == len(ESTIMATE_SCALARS)
    assert labels_of(msg.layout.dim[0]) == ESTIMATE_WHEEL_ROWS
    back = codec.decode(msg)
    for name in ("t_s", "speed_mps", "grade_rad"):
        assert getattr(back, name) == getattr(e, name)
    for name in ("slip", "normal_load_n", "friction_peak", "wheel_valid"):
        np.testing.assert_array_equal(getattr(back, name), getattr(e, name))
    msg.data = list(msg.data)[:-1]
    with pytest.raises(InputError):
        codec.decode(msg)


def test_diagnostics_and_time_conversion() -> None:
    arr = diagnostic_array([Diagnostic("safety_gate", ERROR, "emergency stop",
                                       (("reason", "service"),))], 3.75, "truck")
    st0 = arr.status[0]
    assert st0.level == bytes([2]) and st0.name == "safety_gate" and st0.hardware_id == "truck"
    assert (st0.values[0].key, st0.values[0].value) == ("reason", "service")
    assert (arr.header.stamp.sec, arr.header.stamp.nanosec) == (3, 750_000_000)
    t = time_msg(-0.25)
    assert (t.sec, t.nanosec) == (-1, 750_000_000)
    assert (time_msg(math.nan).sec, time_msg(math.nan).nanosec) == (0, 0)
    assert stamp_to_s(time_msg(1234.000001)) == pytest.approx(1234.000001, abs=1e-9)
