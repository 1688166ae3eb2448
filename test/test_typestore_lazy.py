"""The typestore with deferred message code (wheel_power_manager.io.typestore_lazy) gives
what a plain rosbags typestore gives, for every entry of the message definition, including
the deferred ones (big-endian CDR, ROS 1, the converters)."""

from __future__ import annotations

import types
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from wheel_power_manager.io.typestore_lazy import _FUNCTIONS, _Deferred, make_lazy

PLAIN = get_typestore(Stores.ROS2_JAZZY)
LAZY = make_lazy(get_typestore(Stores.ROS2_JAZZY))


def _messages(ts: Any) -> list[tuple[str, Any]]:
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=1_765_000_000, nanosec=123_456_789)
    header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link")
    joint = T["sensor_msgs/msg/JointState"](
        header=header, name=["w1", "w2", "w3"], position=np.array([0.1, 0.2, 0.3]),
        velocity=np.array([1.0, -2.0, 3.5]), effort=np.array([], dtype=np.float64))
    kv = T["diagnostic_msgs/msg/KeyValue"]
    status = T["diagnostic_msgs/msg/DiagnosticStatus"](
        level=1, name="wheel_power: x", message="ok", hardware_id="hw",
        values=[kv(key="a", value="1.0"), kv(key="solve_time_us", value="0.0")])
    array = T["diagnostic_msgs/msg/DiagnosticArray"](header=header, status=[status, status])
    dim = T["std_msgs/msg/MultiArrayDimension"](label="wheels", size=3, stride=3)
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
    floats = T["std_msgs/msg/Float64MultiArray"](layout=layout,
                                                  data=np.array([1.5, -0.25, 1e300]))
    return [("sensor_msgs/msg/JointState", joint),
            ("diagnostic_msgs/msg/DiagnosticArray", array),
            ("std_msgs/msg/Float64MultiArray", floats)]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if hasattr(a, "__msgtype__"):
        return type(a).__name__ == type(b).__name__ and all(
            _same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


@pytest.mark.parametrize("index", range(3))
def test_lazy_typestore_serializes_as_the_plain_one(index: int) -> None:
    name, plain_msg = _messages(PLAIN)[index]
    _, lazy_msg = _messages(LAZY)[index]
    for little in (True, False):
        want = bytes(PLAIN.serialize_cdr(plain_msg, name, little_endian=little))
        got = bytes(LAZY.serialize_cdr(lazy_msg, name, little_endian=little))
        assert got == want
        assert _same(LAZY.deserialize_cdr(got, name), PLAIN.deserialize_cdr(want, name))
    ros1 = bytes(PLAIN.serialize_ros1(plain_msg, name))
    assert bytes(LAZY.serialize_ros1(lazy_msg, name)) == ros1
    assert _same(LAZY.deserialize_ros1(ros1, name), PLAIN.deserialize_ros1(ros1, name))
    cdr = bytes(PLAIN.serialize_cdr(plain_msg, name))
    # the converters (some raise on a ROS 2 header: the same error from both)
    assert _outcome(LAZY.cdr_to_ros1, cdr, name) == _outcome(PLAIN.cdr_to_ros1, cdr, name)
    assert _outcome(LAZY.ros1_to_cdr, ros1, name) == _outcome(PLAIN.ros1_to_cdr, ros1, name)


def _outcome(convert: Any, raw: bytes, name: str) -> bytes | str:
    try:
        return bytes(convert(raw, name))
    except Exception as exc:  # the comparison is of what each raises
        return f"{type(exc).__name__}: {exc}"


def test_no_code_is_generated_up_front_and_each_function_on_its_first_call() -> None:
    store = make_lazy(get_typestore(Stores.ROS2_JAZZY))
    assert make_lazy(store) is store  # idempotent
    name = "geometry_msgs/msg/AccelStamped"
    msgdef = store.get_msgdef(name)
    assert all(isinstance(getattr(msgdef, f), _Deferred) for f in _FUNCTIONS)
    plain = PLAIN.get_msgdef(name)
    assert (msgdef.size_cdr, msgdef.size_ros1) == (plain.size_cdr, plain.size_ros1)
    assert store.get_msgdef(name) is msgdef  # cached
    vec = store.types["geometry_msgs/msg/Vector3"](x=1.0, y=-2.0, z=0.5)
    msg = store.types[name](
        header=store.types["std_msgs/msg/Header"](
            stamp=store.types["builtin_interfaces/msg/Time"](sec=3, nanosec=4), frame_id="f"),
        accel=store.types["geometry_msgs/msg/Accel"](linear=vec, angular=vec))
    raw = bytes(store.serialize_cdr(msg, name))
    # the functions called are now the generated ones, in this and the nested types (a
    # static size is added in, not asked from the nested type: Accel's size is not called)
    for typename in (name, "std_msgs/msg/Header", "geometry_msgs/msg/Accel"):
        called = store.get_msgdef(typename)
        assert isinstance(called.getsize_cdr, types.FunctionType) == (
            typename != "geometry_msgs/msg/Accel")
        assert isinstance(called.serialize_cdr_le, types.FunctionType)
        assert isinstance(called.deserialize_cdr_le, _Deferred)
        assert isinstance(called.getsize_ros1, _Deferred)
    assert store.get_msgdef(name) is msgdef
    assert raw == bytes(PLAIN.serialize_cdr(msg, name))
    back: Any = store.deserialize_cdr(raw, name)
    assert isinstance(msgdef.deserialize_cdr_le, types.FunctionType)
    assert back.accel.linear.y == -2.0 and back.header.frame_id == "f"
    # the deferred size functions compute what rosbags' do
    assert msgdef.getsize_ros1(0, msg, store) == plain.getsize_ros1(0, msg, PLAIN)


def test_another_rosbags_release_keeps_its_own_get_msgdef(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    monkeypatch.setattr("wheel_power_manager.io.rosbags_internals.USABLE", False)
    store = get_typestore(Stores.ROS2_JAZZY)
    plain = store.get_msgdef
    assert make_lazy(store) is store and store.get_msgdef == plain
