"""Bag messages → replay samples: which topic feeds which input, decoding through the
adapters the live nodes use (``msg_adapters.ros_inputs``, ``msg_adapters.can_map``), and the
checks a recording needs (undecodable messages, stamps going backwards or repeating).

A bad message is dropped and counted, never fatal; the counts become user-facing notes.

JointState, Imu and Odometry — nearly all of a recording — are first tried by the CDR
parsers of :mod:`.bag_cdr` (a few µs instead of ~50 µs through rosbags and the adapters);
whatever they do not accept takes the adapter path, which has the final word.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_adapters.ros_inputs import (
    JointStateDecoder,
    MonotonicStamps,
    accel_to_demand,
    header_time_s,
    imu_to_reading,
    odometry_ground_speed_mps,
    wrench_to_demand,
)

from ..core.types import Demand
from ..core.vehicle import GRAVITY_MPS2, VehicleParams
from ..errors import BagError, ConfigError, InputError
from ..replay.events import (
    DemandSample,
    GroundSpeedSample,
    ImuSample,
    InputEvent,
    WheelSample,
)
from ..ros import topics
from .bag_cdr import JointStateParser, OdometryParser, parse_accel_demand, parse_imu
from .bag_cdr_batch import parse_imus, parse_joint_states
from .bag_reader import BagMessage, BagTopic, normalize_topic

#: input role → (default topic, message type)
ROLES: dict[str, tuple[str, str]] = {
    "wheel_states": (normalize_topic(topics.WHEEL_STATES), "sensor_msgs/msg/JointState"),
    "imu": (normalize_topic(topics.IMU), "sensor_msgs/msg/Imu"),
    "odom": (normalize_topic(topics.ODOM), "nav_msgs/msg/Odometry"),
    "accel_demand": (normalize_topic(topics.ACCEL_DEMAND), "geometry_msgs/msg/AccelStamped"),
    "wrench_demand": (normalize_topic(topics.WRENCH_DEMAND),
                      "geometry_msgs/msg/WrenchStamped"),
    "can": ("/from_can_bus", "can_msgs/msg/Frame"),
}


@dataclass
class _Tally:
    count: int = 0
    first_t_s: float = math.nan
    first_reason: str = ""


class InputRouter:
    """Resolves input topics and turns messages into :mod:`..replay.events` samples.

    ``overrides``: role → topic, for bags whose topics have other names.  ``can_map`` (a
    :class:`msg_adapters.can_map.CanMap`) is needed for a CAN topic to be used.
    """

    def __init__(self, vehicle: VehicleParams, bag_topics: Mapping[str, BagTopic], *,
                 deserialize: Callable[[BagMessage], Any],
                 overrides: Mapping[str, str] | None = None, can_map: Any = None,
                 ignore_unknown_joints: bool = False) -> None:
        self.vehicle = vehicle
        self.deserialize = deserialize
        self.can_map = can_map
        self.notes: list[str] = []
        self.roles = self._resolve(bag_topics, overrides or {})
        self._by_topic = {t: r for r, t in self.roles.items()}
        self.joints = JointStateDecoder(vehicle.joint_names,
                                        ignore_unknown_joints=ignore_unknown_joints)
        self._fast_joints = JointStateParser(vehicle.joint_names)
        self._fast_odometry = OdometryParser()
        self.stamps = MonotonicStamps()
        self._last_stamp: dict[str, float] = {}
        self.dropped: dict[tuple[str, str], _Tally] = {}
        #: the last decode() met bytes that do not deserialize (not copied to the output)
        self.last_undecodable = False
        self._can_index: np.ndarray[Any, np.dtype[np.intp]] | None = None
        if "can" in self.roles:
            self._can_index = self._can_wheels()
        if "wheel_states" not in self.roles and self._can_index is None:
            have = ", ".join(f"{t.name} ({t.msgtype})" for t in bag_topics.values()) or "none"
            raise BagError("no wheel speed input: the bags have no sensor_msgs/msg/JointState "
                           "topic (default /wheel_states) and no CAN frames with a DBC map "
                           f"(--can-map); topics found: {have}")

    # -- topic resolution --------------------------------------------------------------------
    def _resolve(self, bag_topics: Mapping[str, BagTopic],
                 overrides: Mapping[str, str]) -> dict[str, str]:
        roles: dict[str, str] = {}
        for role, (default, msgtype) in ROLES.items():
            if role in overrides:
                name = normalize_topic(overrides[role])
                t = bag_topics.get(name)
                if t is None:
                    raise BagError(f"--input {role}:={name}: no such topic in the bags; "
                                   f"topics: {sorted(bag_topics)}")
                if t.msgtype != msgtype:
                    raise BagError(f"--input {role}:={name}: the topic is {t.msgtype}, "
                                   f"{role} needs {msgtype}")
                roles[role] = name
                continue
            cands = sorted(n for n, t in bag_topics.items() if t.msgtype == msgtype
                           and t.decodable)
            if not cands:
                continue
            pick = default if default in cands else cands[0]
            if len(cands) > 1:
                self.notes.append(f"{role}: several {msgtype} topics ({', '.join(cands)}); "
                                  f"using {pick} (choose with --input {role}:=TOPIC)")
            roles[role] = pick
        if "can" in roles and self.can_map is None:
            self.notes.append(f"CAN frames on {roles.pop('can')} ignored: no DBC map given "
                              "(--can-map)")
        for role in ("imu", "odom"):
            if role not in roles:
                self.notes.append(f"no {role} topic ({ROLES[role][1]}): the estimator runs "
                                  "without it")
        return roles

    @property
    def has_demand(self) -> bool:
        return "accel_demand" in self.roles or "wrench_demand" in self.roles

    def _can_wheels(self) -> np.ndarray[Any, np.dtype[np.intp]]:
        names = tuple(self.can_map.wheel_names)
        try:
            return np.array([self.vehicle.wheel_index(n) for n in names], dtype=np.intp)
        except ValueError:
            raise ConfigError(str(self.can_map.source), "wheel_names",
                              f"CAN map wheels {list(names)} are not all wheels of "
                              f"{self.vehicle.name} {list(self.vehicle.wheel_names)}") from None

    # -- decoding ----------------------------------------------------------------------------
    def drop(self, topic: str, kind: str, t_s: float, reason: str) -> None:
        tally = self.dropped.setdefault((topic, kind), _Tally())
        if tally.count == 0:
            tally.first_t_s, tally.first_reason = t_s, reason
        tally.count += 1

    def parse_ahead(self, msgs: Sequence[BagMessage]) -> list[InputEvent | None]:
        """The fast parsers' sample of each message (None: unused topic, or not one the fast
        parsers take), for :meth:`decode`; changes nothing that decoding depends on."""
        by_topic, fast = self._by_topic, self._fast
        out: list[InputEvent | None] = [None] * len(msgs)
        wheels: list[int] = []
        imus: list[int] = []
        for i, m in enumerate(msgs):
            role = by_topic.get(m.topic)
            if role is None:
                continue
            if role == "wheel_states":
                wheels.append(i)  # parsed together below
            elif role == "imu":
                imus.append(i)
            else:
                out[i] = fast(role, m.data, m.t_ns * 1e-9)
        # tuple.__new__: the samples without their NamedTuple's Python-level __new__ (the
        # same tuples, a frame less per message)
        new = tuple.__new__
        if wheels:
            parsed = parse_joint_states(self._fast_joints, [msgs[i].data for i in wheels])
            for i, w in zip(wheels, parsed, strict=True):
                if w is not None:
                    out[i] = new(WheelSample, (msgs[i].t_ns * 1e-9, w[1], w[2], w[0]))
        if imus:
            for i, u in zip(imus, parse_imus([msgs[i].data for i in imus]), strict=True):
                if u is not None:
                    out[i] = new(ImuSample, (msgs[i].t_ns * 1e-9, u[1], u[2], u[0]))
        return out

    def decode(self, msg: BagMessage) -> list[InputEvent]:
        """The samples in ``msg`` (none for unused topics and dropped messages)."""
        return self.decode_parsed(msg, self.parse_ahead((msg,))[0])

    def decode_parsed(self, msg: BagMessage, fast: InputEvent | None) -> list[InputEvent]:
        """:meth:`decode` of a message whose :meth:`parse_ahead` result is ``fast``."""
        self.last_undecodable = False
        if fast is not None:
            # a fast parser's sample (so a used topic): _in_order inlined (nearly every
            # message comes this way)
            topic, stamp = msg.topic, fast.stamp_s
            try:
                self.stamps.check(topic, stamp)
            except InputError as exc:
                self._out_of_order(topic, stamp, msg.t_ns * 1e-9, exc)
                return []
            if stamp is not None:
                self._last_stamp[topic] = stamp
            return [fast]
        role = self._by_topic.get(msg.topic)
        if role is None:
            return []
        t_s = msg.t_ns * 1e-9
        try:
            m = self.deserialize(msg)
        except Exception as exc:  # garbage CDR raises anything from struct to Unicode errors
            self.drop(msg.topic, "undecodable", t_s, f"{type(exc).__name__}: {exc}")
            self.last_undecodable = True
            return []
        try:
            if role == "can":
                return self._can(m, t_s, msg.topic)
            stamp = header_time_s(m)
            if not self._in_order(msg.topic, stamp, t_s):
                return []
            event = self._decode_role(role, m, t_s, stamp)
        except (InputError, AttributeError, TypeError, ValueError) as exc:
            self.drop(msg.topic, "invalid", t_s, str(exc))
            return []
        if role == "wheel_states":
            self._fast_joints.learn(msg.data, tuple(str(n) for n in m.name))
        return [event]

    def _fast(self, role: str, data: bytes, t_s: float) -> InputEvent | None:
        """The sample of an ordinary message through :mod:`.bag_cdr`, or None."""
        if role == "wheel_states":
            w = self._fast_joints.parse(data)
            return None if w is None else WheelSample(t_s, w[1], w[2], w[0])
        if role == "imu":
            i = parse_imu(data)
            return None if i is None else ImuSample(t_s, i[1], i[2], i[0])
        if role == "odom":
            o = self._fast_odometry.parse(data)
            return None if o is None else tuple.__new__(GroundSpeedSample, (t_s, o[1], o[0]))
        if role == "accel_demand":
            a = parse_accel_demand(data)
            return None if a is None else DemandSample(
                t_s, Demand(t_s=t_s, accel_x_mps2=a[1], yaw_accel_radps2=a[2]), a[0])
        return None

    def _in_order(self, source: str, stamp: float | None, t_s: float) -> bool:
        try:
            self.stamps.check(source, stamp)
        except InputError as exc:
            self._out_of_order(source, stamp, t_s, exc)
            return False
        if stamp is not None:
            self._last_stamp[source] = stamp
        return True

    def _out_of_order(self, source: str, stamp: float | None, t_s: float,
                      exc: InputError) -> None:
        kind = "duplicate_stamp" if stamp == self._last_stamp.get(source) else "backwards"
        self.drop(source.split("#")[0], kind, t_s, str(exc))

    def _decode_role(self, role: str, m: Any, t_s: float, stamp: float | None) -> InputEvent:
        if role == "wheel_states":
            r = self.joints.decode(m)
            return WheelSample(t_s, r.speed_radps, r.torque_nm, stamp)
        if role == "imu":
            i = imu_to_reading(m)
            return ImuSample(t_s, i.accel_mps2, i.gyro_radps, stamp)
        if role == "odom":
            _, v = odometry_ground_speed_mps(m)
            return GroundSpeedSample(t_s, v, stamp)
        if role == "accel_demand":
            return DemandSample(t_s, accel_to_demand(m, t_s), stamp)
        return DemandSample(t_s, wrench_to_demand(m, t_s), stamp)

    def _can(self, frame: Any, t_s: float, topic: str) -> list[InputEvent]:
        import can  # python-can; only CAN bags need it

        stamp = header_time_s(frame)
        if not self._in_order(f"{topic}#{int(frame.id)}", stamp, t_s):
            return []
        dlc = min(int(frame.dlc), 8)
        cm = can.Message(timestamp=t_s, arbitration_id=int(frame.id),
                         is_extended_id=bool(frame.is_extended),
                         is_remote_frame=bool(frame.is_rtr), is_error_frame=bool(frame.is_error),
                         dlc=dlc, data=bytes(bytearray(frame.data[:dlc])), check=False)
        d = self.can_map.decode(cm)
        if d is None:
            return []
        assert self._can_index is not None
        out: list[InputEvent] = []
        n = self.vehicle.n_wheels
        if np.any(np.isfinite(d.wheel_speed_radps)) or np.any(np.isfinite(d.wheel_torque_nm)):
            speed = np.full(n, np.nan)
            torque = np.full(n, np.nan)
            speed[self._can_index] = d.wheel_speed_radps
            torque[self._can_index] = d.wheel_torque_nm
            out.append(WheelSample(t_s, speed, torque, stamp))
        if d.vehicle_speed_mps is not None and "odom" not in self.roles:
            out.append(GroundSpeedSample(t_s, d.vehicle_speed_mps, stamp))
        if "imu" not in self.roles and (d.accel_x_mps2 is not None
                                        or d.yaw_rate_radps is not None):
            ax = d.accel_x_mps2 if d.accel_x_mps2 is not None else math.nan
            accel = (np.array([ax, 0.0, GRAVITY_MPS2]) if math.isfinite(ax) else None)
            gyro = (np.array([0.0, 0.0, d.yaw_rate_radps])
                    if d.yaw_rate_radps is not None else None)
            out.append(ImuSample(t_s, accel, gyro, stamp))
        return out

    def summary(self) -> list[str]:
        """One line per (topic, reason) with dropped messages."""
        what = {"undecodable": "could not be deserialized (corrupt bytes?; not copied to "
                               "the output bag)",
                "invalid": "rejected by the input checks",
                "backwards": "had a header stamp going backwards",
                "duplicate_stamp": "repeated the previous header stamp (duplicate)",
                "receive_backwards": "had a receive time before the previous message"}
        lines = []
        for (topic, kind), t in sorted(self.dropped.items()):
            lines.append(f"{topic}: {t.count} message(s) dropped: {what.get(kind, kind)}; "
                         f"first at bag time {t.first_t_s:.3f} s: {t.first_reason}")
        return lines
