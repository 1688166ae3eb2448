"""rclpy message objects → rosbags message dataclasses, so the encoders the live nodes use
(``msg_adapters.ros_outputs``) also feed a bag written without rclpy.

The rosbags serializer wants numpy arrays and integer bytes where rclpy keeps
``array.array`` sequences and ``bytes`` of length one; the conversion walks the typestore's
field definitions, with a plan per type built once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

from ..errors import BagError

_NUMPY_TYPES = {
    "bool": np.bool_, "int8": np.int8, "uint8": np.uint8, "byte": np.uint8, "char": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}

Converter = Callable[[Any], Any]


def ros_type_name(msg: Any) -> str:
    """An rclpy message class ``std_msgs.msg._float64_multi_array.Float64MultiArray`` →
    ``std_msgs/msg/Float64MultiArray``."""
    given = getattr(msg, "__msgtype__", None)
    if isinstance(given, str):
        return given
    cls = type(msg)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or parts[1] not in ("msg", "srv", "action"):
        raise BagError(f"{cls.__module__}.{cls.__name__} is not a ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


def _byte(v: Any) -> int:
    if isinstance(v, bytes | bytearray):
        return v[0] if v else 0
    return int(v)


class RosToRosbags:
    """Converts rclpy messages (or anything with the same attributes) to rosbags messages."""

    def __init__(self, typestore: Typestore) -> None:
        self.typestore = typestore
        self._plans: dict[str, Converter] = {}

    def convert(self, msg: Any, msgtype: str | None = None) -> Any:
        name = msgtype or ros_type_name(msg)
        return self._plan(name)(msg)

    def _plan(self, msgtype: str) -> Converter:
        plan = self._plans.get(msgtype)
        if plan is None:
            if msgtype not in self.typestore.fielddefs:
                raise BagError(f"message type {msgtype} is not in the typestore")
            plan = self._build(msgtype)
            self._plans[msgtype] = plan
        return plan

    def _build(self, msgtype: str) -> Converter:
        _, fields = self.typestore.fielddefs[msgtype]
        cls = self.typestore.types[msgtype]
        convs = [(fname, self._field(desc)) for fname, desc in fields]

        def convert(msg: Any) -> Any:
            return cls(**{f: c(getattr(msg, f)) for f, c in convs})

        return convert

    def _field(self, desc: Any) -> Converter:
        kind, detail = desc
        if kind == Nodetype.BASE:
            base = detail[0]
            if base == "string":
                return str
            if base in ("byte", "char", "uint8", "int8"):
                return _byte
            if base == "bool":
                return bool
            if base.startswith("float"):
                return float
            return int
        if kind == Nodetype.NAME:
            name = str(detail)
            return lambda v: self._plan(name)(v)
        # ARRAY or SEQUENCE: ((elem kind, elem detail), length)
        (ekind, edetail), _ = detail
        if ekind == Nodetype.BASE and edetail[0] in _NUMPY_TYPES:
            dtype = _NUMPY_TYPES[edetail[0]]
            return lambda v: (np.frombuffer(bytes(v), dtype=np.uint8).astype(dtype)
                              if isinstance(v, bytes | bytearray)
                              else np.asarray(v, dtype=dtype))
        if ekind == Nodetype.BASE:
            return lambda v: [str(x) for x in v]
        sub = str(edetail)
        return lambda v: [self._plan(sub)(x) for x in v]
