"""Core records → ROS output messages (rclpy types), and the few decoders the split nodes
need to read each other's outputs back (estimate, torque commands).

Labelled arrays use std_msgs/Float64MultiArray: each ``MultiArrayDimension.label`` is the
comma-separated list of what the entries along that dimension are (wheel names, quantity
names), so a message is self-describing without a custom message package (none can be built
here).  doc/ros.md gives every layout.

Encoders build a fresh message per call, or with ``reuse=True`` fill and return one message
they own (valid until their next call).  rclpy converts and serializes a message inside
``publish()``, so a publisher can reuse one: building an rclpy message costs as much as
publishing it (15-30 µs for these types), and the control node publishes every cycle.
"""

from __future__ import annotations

import array
import math
from collections.abc import Iterable, Sequence
from typing import Any, Protocol

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistWithCovarianceStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from wheel_power_manager.core.efficiency import MobilityIndices, PowerBalance
from wheel_power_manager.core.types import AllocationResult, Estimate
from wheel_power_manager.core.vehicle import FloatArray
from wheel_power_manager.errors import InputError

#: per-wheel rows of ``wheel_power/estimate`` (after ESTIMATE_SCALARS, see data_offset)
ESTIMATE_WHEEL_ROWS = ("slip", "slip_var", "normal_load_n", "normal_load_var",
                       "rolling_radius_m", "friction_utilisation", "friction_peak",
                       "friction_peak_var", "wheel_valid")
#: the scalars in front of the table (``layout.data_offset`` of them)
ESTIMATE_SCALARS = ("t_s", "speed_mps", "speed_var", "accel_mps2", "accel_var",
                    "yaw_rate_radps", "grade_rad")
ALLOCATION_WHEEL_ROWS = ("torque_nm", "force_n", "slip", "saturated")
EFFICIENCY_FIELDS = ("slip_efficiency", "driveline_efficiency", "running_gear_efficiency",
                     "overall_efficiency", "wheel_input_w", "slip_loss_w", "rolling_loss_w",
                     "driveline_loss_w", "transmission_loss_w", "output_w", "engine_w",
                     "consumption_per_km")
MOBILITY_FIELDS = ("p_x", "p_mu", "max_traction_n", "grip_traction_n", "resistance_n")


class DiagnosticLike(Protocol):
    """What :func:`diagnostic_array` needs (pipeline.Diagnostic has these fields)."""

    @property
    def name(self) -> str: ...
    @property
    def level(self) -> int: ...
    @property
    def message(self) -> str: ...
    @property
    def values(self) -> tuple[tuple[str, str], ...]: ...


def time_msg(t_s: float) -> Time:
    """Seconds → builtin_interfaces/Time (floor, so negative times stay well-formed; a
    non-finite time — a clock already shut down — becomes zero, "unset")."""
    return set_stamp(Time(), t_s)


def set_stamp(stamp: Time, t_s: float) -> Time:
    """Write ``t_s`` into ``stamp`` in place (as :func:`time_msg`) and return it."""
    if not math.isfinite(t_s):
        stamp.sec, stamp.nanosec = 0, 0
        return stamp
    sec = math.floor(t_s)
    stamp.sec = int(sec)
    stamp.nanosec = min(round((t_s - sec) * 1e9), 999_999_999)
    return stamp


def _doubles(values: Any) -> array.array[float]:
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def _dim(labels: Sequence[str], size: int, stride: int) -> MultiArrayDimension:
    return MultiArrayDimension(label=",".join(labels), size=size, stride=stride)


def vector_layout(labels: Sequence[str]) -> MultiArrayLayout:
    """A 1-D layout whose one dimension is labelled with ``labels``."""
    n = len(labels)
    return MultiArrayLayout(dim=[_dim(labels, n, n)], data_offset=0)


def table_layout(rows: Sequence[str], cols: Sequence[str], data_offset: int = 0
                 ) -> MultiArrayLayout:
    """A row-major [rows × cols] layout (rows: quantities, cols: wheels)."""
    r, c = len(rows), len(cols)
    return MultiArrayLayout(dim=[_dim(rows, r, r * c), _dim(cols, c, c)],
                            data_offset=data_offset)


def labels_of(dim: Any) -> tuple[str, ...]:
    label = str(dim.label)
    return tuple(label.split(",")) if label else ()


# --------------------------------------------------------------------------- commands


class TorqueCommandEncoder:
    """Torque commands → ``wheel_power/torque_commands`` (Float64MultiArray, N·m in the
    config's wheel order — what ros2_control's JointGroupEffortController takes) and
    ``wheel_power/wheel_commands`` (JointState, name = wheel joints, effort = torque)."""

    def __init__(self, wheel_names: Sequence[str], joint_names: Sequence[str]) -> None:
        if len(wheel_names) != len(joint_names):
            raise InputError("wheel and joint name lists differ in length")
        self.wheel_names = tuple(wheel_names)
        self.joint_names = list(joint_names)
        self._layout = vector_layout(self.wheel_names)
        self._array = Float64MultiArray(layout=self._layout)
        self._joint = JointState(name=self.joint_names)

    def array_msg(self, torque_nm: FloatArray, *, reuse: bool = False) -> Float64MultiArray:
        self._check(torque_nm)
        msg = self._array if reuse else Float64MultiArray(layout=self._layout)
        msg.data = _doubles(torque_nm)
        return msg

    def joint_state_msg(self, torque_nm: FloatArray, t_s: float, *, reuse: bool = False
                        ) -> JointState:
        self._check(torque_nm)
        msg = self._joint if reuse else JointState(name=self.joint_names)
        set_stamp(msg.header.stamp, t_s)
        msg.effort = _doubles(torque_nm)
        return msg

    def messages(self, torque_nm: FloatArray, t_s: float
                 ) -> tuple[Float64MultiArray, JointState]:
        """Both command messages, reused (one check, one conversion: the per-cycle path)."""
        self._check(torque_nm)
        data = _doubles(torque_nm)
        self._array.data = data
        set_stamp(self._joint.header.stamp, t_s)
        self._joint.effort = data
        return self._array, self._joint

    def _check(self, torque_nm: FloatArray) -> None:
        if torque_nm.shape != (len(self.wheel_names),):
            raise InputError(f"torque vector has shape {torque_nm.shape}, "
                             f"expected ({len(self.wheel_names)},)")
        if not np.isfinite(torque_nm).all():
            # The gate guarantees finiteness; publishing NaN would reach the drives.
            raise InputError("refusing to publish a non-finite torque command")


def torque_from_array_msg(msg: Any, wheel_names: Sequence[str]) -> FloatArray:
    """Float64MultiArray torque command → array in wheel order.  When the layout is labelled
    the labels must equal ``wheel_names`` (a message for another vehicle is rejected)."""
    data = np.asarray(msg.data, dtype=float)
    n = len(wheel_names)
    if data.shape != (n,):
        raise InputError(f"torque command has {data.size} values, the vehicle {n} wheels")
    dims = list(msg.layout.dim)
    if dims and labels_of(dims[0]) and labels_of(dims[0]) != tuple(wheel_names):
        raise InputError(f"torque command labelled {labels_of(dims[0])}, expected "
                         f"{tuple(wheel_names)}")
    if not np.all(np.isfinite(data)):
        raise InputError("torque command contains a non-finite value")
    return data


# --------------------------------------------------------------------------- estimate


class EstimateCodec:
    """Estimate ↔ ``wheel_power/estimate`` (Float64MultiArray).

    ``data[:7]`` are ESTIMATE_SCALARS (``layout.data_offset = 7``), then a row-major
    [ESTIMATE_WHEEL_ROWS × wheels] table; ``wheel_valid`` is 1.0 / 0.0.
    """

    def __init__(self, wheel_names: Sequence[str]) -> None:
        self.wheel_names = tuple(wheel_names)
        self._layout = table_layout(ESTIMATE_WHEEL_ROWS, self.wheel_names,
                                    data_offset=len(ESTIMATE_SCALARS))
        k, n = len(ESTIMATE_SCALARS), len(self.wheel_names)
        self._buf = np.empty(k + len(ESTIMATE_WHEEL_ROWS) * n)
        # row views of the table part, in ESTIMATE_WHEEL_ROWS order
        self._rows = self._buf[k:].reshape(len(ESTIMATE_WHEEL_ROWS), n)
        self._msg = Float64MultiArray(layout=self._layout)

    def encode(self, e: Estimate, *, reuse: bool = False) -> Float64MultiArray:
        buf, rows = self._buf, self._rows
        buf[:len(ESTIMATE_SCALARS)] = (e.t_s, e.speed_mps, e.speed_var, e.accel_mps2,
                                       e.accel_var, e.yaw_rate_radps, e.grade_rad)
        for row, values in zip(rows, (e.slip, e.slip_var, e.normal_load_n, e.normal_load_var,
                                      e.rolling_radius_m, e.friction_utilisation,
                                      e.friction_peak, e.friction_peak_var, e.wheel_valid),
                               strict=True):
            row[:] = values  # wheel_valid: bool → 1.0 / 0.0
        msg = self._msg if reuse else Float64MultiArray(layout=self._layout)
        msg.data = _doubles(buf)
        return msg

    def decode(self, msg: Any) -> Estimate:
        n = len(self.wheel_names)
        k = len(ESTIMATE_SCALARS)
        data = np.asarray(msg.data, dtype=float)
        if data.size != k + len(ESTIMATE_WHEEL_ROWS) * n or int(msg.layout.data_offset) != k:
            raise InputError(f"estimate message has {data.size} values (offset "
                             f"{msg.layout.data_offset}); expected {k} + "
                             f"{len(ESTIMATE_WHEEL_ROWS)}×{n}")
        dims = list(msg.layout.dim)
        if len(dims) == 2 and labels_of(dims[1]) != self.wheel_names:
            raise InputError(f"estimate is for wheels {labels_of(dims[1])}, expected "
                             f"{self.wheel_names}")
        s = data[:k]
        t = data[k:].reshape(len(ESTIMATE_WHEEL_ROWS), n)
        if not np.all(np.isfinite(s[:3])):
            raise InputError("estimate has a non-finite time or speed")
        return Estimate(t_s=float(s[0]), speed_mps=float(s[1]), speed_var=float(s[2]),
                        accel_mps2=float(s[3]), accel_var=float(s[4]),
                        yaw_rate_radps=float(s[5]), grade_rad=float(s[6]),
                        slip=t[0].copy(), slip_var=t[1].copy(), normal_load_n=t[2].copy(),
                        normal_load_var=t[3].copy(), rolling_radius_m=t[4].copy(),
                        friction_utilisation=t[5].copy(), friction_peak=t[6].copy(),
                        friction_peak_var=t[7].copy(), wheel_valid=t[8] > 0.5)


def velocity_msg(e: Estimate, frame_id: str = "base_link",
                 out: TwistWithCovarianceStamped | None = None) -> TwistWithCovarianceStamped:
    """The estimated vehicle speed (linear.x, m/s) and yaw rate (angular.z, rad/s) with the
    speed variance in covariance[0]; unestimated entries have variance −1.  ``out``: a
    message to fill (reused by a publisher) instead of a new one."""
    msg = out if out is not None else TwistWithCovarianceStamped()
    set_stamp(msg.header.stamp, e.t_s)
    msg.header.frame_id = frame_id
    msg.twist.twist.linear.x = float(e.speed_mps)
    msg.twist.twist.angular.z = float(e.yaw_rate_radps)
    cov = msg.twist.covariance  # a float64[36] numpy array owned by the message
    cov[:] = 0.0
    cov[0] = e.speed_var if math.isfinite(e.speed_var) else -1.0
    cov[35] = -1.0
    return msg


# --------------------------------------------------------------------------- allocation


_ALLOCATION_LEVEL = {"optimal": 0, "baseline": 0, "saturated": 1, "fallback": 1}
_ALLOCATION_NAME = "wheel_power: allocation"
#: the key/values of ``wheel_power/allocation/status``, in order
ALLOCATION_KEYS = ("strategy", "status", "total_force_n", "unallocated_force_n",
                   "yaw_moment_nm", "unallocated_yaw_moment_nm", "saturated_wheels",
                   "solve_time_us", "iterations", "slip_loss_w", "driveline_loss_w", "p_x",
                   "p_mu")


class AllocationEncoder:
    """AllocationResult → ``wheel_power/allocation/status`` (DiagnosticStatus: level from
    the status, key/values for the scalars) and ``wheel_power/allocation/wheels``
    (Float64MultiArray [ALLOCATION_WHEEL_ROWS × wheels], before the safety gate)."""

    def __init__(self, wheel_names: Sequence[str]) -> None:
        self.wheel_names = tuple(wheel_names)
        self._layout = table_layout(ALLOCATION_WHEEL_ROWS, self.wheel_names)
        self._buf = np.empty((len(ALLOCATION_WHEEL_ROWS), len(self.wheel_names)))
        self._wheels = Float64MultiArray(layout=self._layout)
        self._status = DiagnosticStatus(name=_ALLOCATION_NAME, hardware_id="",
                                        values=[KeyValue(key=k) for k in ALLOCATION_KEYS])

    def wheels_msg(self, r: AllocationResult, *, reuse: bool = False) -> Float64MultiArray:
        buf = self._buf
        buf[0], buf[1], buf[2], buf[3] = r.torque_nm, r.force_n, r.slip, r.saturated
        msg = self._wheels if reuse else Float64MultiArray(layout=self._layout)
        msg.data = _doubles(buf)
        return msg

    def status_msg(self, r: AllocationResult, strategy: str, *, reuse: bool = False
                   ) -> DiagnosticStatus:
        sat = [n for n, s in zip(self.wheel_names, r.saturated, strict=True) if s]
        level = _ALLOCATION_LEVEL.get(str(r.status), 2)
        values = (strategy, str(r.status), f"{r.total_force_n:.1f}",
                  f"{r.unallocated_force_n:.1f}", f"{r.yaw_moment_nm:.1f}",
                  f"{r.unallocated_yaw_moment_nm:.1f}", ",".join(sat),
                  f"{r.solve_time_us:.1f}", str(r.iterations), f"{r.slip_loss_w:.1f}",
                  f"{r.driveline_loss_w:.1f}", f"{r.p_x:.4f}", f"{r.p_mu:.4f}")
        msg = self._status if reuse else DiagnosticStatus(
            name=_ALLOCATION_NAME, hardware_id="",
            values=[KeyValue(key=k) for k in ALLOCATION_KEYS])
        msg.level = bytes([level])
        msg.message = f"{r.status}" + (f": {r.message}" if r.message else "")
        for kv, v in zip(msg.values, values, strict=True):
            kv.value = v
        return msg


# --------------------------------------------------------------------------- monitor


def efficiency_msg(b: PowerBalance, consumption_per_km: float,
                   out: Float64MultiArray | None = None) -> Float64MultiArray:
    """EFFICIENCY_FIELDS: efficiencies (1), powers (W), consumption (g/km fuel or Wh/km
    electric; NaN at standstill).  ``out``: a message to fill (see
    :func:`labelled_vector_msg`)."""
    vals = (b.slip_efficiency, b.driveline_efficiency, b.running_gear_efficiency,
            b.overall_efficiency, b.wheel_input_w, b.slip_loss_w, b.rolling_loss_w,
            b.driveline_loss_w, b.transmission_loss_w, b.output_w, b.engine_w,
            consumption_per_km)
    return labelled_vector_msg(EFFICIENCY_FIELDS, vals, out)


def mobility_msg(m: MobilityIndices, out: Float64MultiArray | None = None
                 ) -> Float64MultiArray:
    """MOBILITY_FIELDS: p_x, p_μ (1; ≥ 0 means the vehicle can move), forces N."""
    vals = (m.p_x, m.p_mu, m.max_traction_n, m.grip_traction_n, m.resistance_n)
    return labelled_vector_msg(MOBILITY_FIELDS, vals, out)


def labelled_vector_msg(labels: Sequence[str], values: Iterable[float],
                        out: Float64MultiArray | None = None) -> Float64MultiArray:
    """A 1-D labelled vector.  ``out``: a message made by an earlier call with the same
    labels, filled again (its layout is kept) instead of building a new one."""
    vals = array.array("d", values)
    if len(vals) != len(labels):
        raise InputError("labels and values differ in length")
    if out is None:
        return Float64MultiArray(layout=vector_layout(labels), data=vals)
    out.data = vals
    return out


def labelled_vector_from_msg(msg: Any) -> dict[str, float]:
    """Read a 1-D labelled Float64MultiArray back (tests, tools)."""
    dims = list(msg.layout.dim)
    if not dims:
        raise InputError("array has no labelled dimension")
    labels = labels_of(dims[0])
    data = [float(x) for x in msg.data]
    if len(labels) != len(data):
        raise InputError(f"{len(labels)} labels for {len(data)} values")
    return dict(zip(labels, data, strict=True))


# --------------------------------------------------------------------------- diagnostics


def diagnostic_status(d: DiagnosticLike, hardware_id: str = "") -> DiagnosticStatus:
    level = min(max(int(d.level), 0), 3)
    return DiagnosticStatus(level=bytes([level]), name=d.name, message=d.message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in d.values])


def diagnostic_array(diags: Iterable[DiagnosticLike | DiagnosticStatus], t_s: float,
                     hardware_id: str = "") -> DiagnosticArray:
    """Diagnostics → /diagnostics (diagnostic_msgs/DiagnosticArray)."""
    status = [d if isinstance(d, DiagnosticStatus) else diagnostic_status(d, hardware_id)
              for d in diags]
    msg = DiagnosticArray(status=status)
    set_stamp(msg.header.stamp, t_s)
    return msg
