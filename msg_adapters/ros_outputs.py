"""Core records → ROS output messages (rclpy types), and the few decoders the split nodes
need to read each other's outputs back (estimate, torque commands).

Labelled arrays use std_msgs/Float64MultiArray: each ``MultiArrayDimension.label`` is the
comma-separated list of what the entries along that dimension are (wheel names, quantity
names), so a message is self-describing without a custom message package (none can be built
here).  doc/ros.md gives every layout.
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
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, MultiArrayLayout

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
    if not math.isfinite(t_s):
        return Time(sec=0, nanosec=0)
    sec = math.floor(t_s)
    nsec = min(round((t_s - sec) * 1e9), 999_999_999)
    return Time(sec=int(sec), nanosec=nsec)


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

    def array_msg(self, torque_nm: FloatArray) -> Float64MultiArray:
        self._check(torque_nm)
        return Float64MultiArray(layout=self._layout, data=_doubles(torque_nm))

    def joint_state_msg(self, torque_nm: FloatArray, t_s: float) -> JointState:
        self._check(torque_nm)
        msg = JointState()
        msg.header.stamp = time_msg(t_s)
        msg.name = self.joint_names
        msg.effort = _doubles(torque_nm)
        return msg

    def _check(self, torque_nm: FloatArray) -> None:
        if torque_nm.shape != (len(self.wheel_names),):
            raise InputError(f"torque vector has shape {torque_nm.shape}, "
                             f"expected ({len(self.wheel_names)},)")
        if not np.all(np.isfinite(torque_nm)):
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

    def encode(self, e: Estimate) -> Float64MultiArray:
        scalars = np.array([e.t_s, e.speed_mps, e.speed_var, e.accel_mps2, e.accel_var,
                            e.yaw_rate_radps, e.grade_rad])
        table = np.stack([e.slip, e.slip_var, e.normal_load_n, e.normal_load_var,
                          e.rolling_radius_m, e.friction_utilisation, e.friction_peak,
                          e.friction_peak_var, e.wheel_valid.astype(float)])
        return Float64MultiArray(layout=self._layout,
                                 data=_doubles(np.concatenate([scalars, table.ravel()])))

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


def velocity_msg(e: Estimate, frame_id: str = "base_link") -> TwistWithCovarianceStamped:
    """The estimated vehicle speed (linear.x, m/s) and yaw rate (angular.z, rad/s) with the
    speed variance in covariance[0]; unestimated entries have variance −1."""
    msg = TwistWithCovarianceStamped()
    msg.header = Header(stamp=time_msg(e.t_s), frame_id=frame_id)
    msg.twist.twist.linear.x = float(e.speed_mps)
    msg.twist.twist.angular.z = float(e.yaw_rate_radps)
    cov = np.full(36, 0.0)
    cov[0] = e.speed_var if math.isfinite(e.speed_var) else -1.0
    cov[35] = -1.0
    msg.twist.covariance = cov
    return msg


# --------------------------------------------------------------------------- allocation


_ALLOCATION_LEVEL = {"optimal": 0, "baseline": 0, "saturated": 1, "fallback": 1}


class AllocationEncoder:
    """AllocationResult → ``wheel_power/allocation/status`` (DiagnosticStatus: level from
    the status, key/values for the scalars) and ``wheel_power/allocation/wheels``
    (Float64MultiArray [ALLOCATION_WHEEL_ROWS × wheels], before the safety gate)."""

    def __init__(self, wheel_names: Sequence[str]) -> None:
        self.wheel_names = tuple(wheel_names)
        self._layout = table_layout(ALLOCATION_WHEEL_ROWS, self.wheel_names)

    def wheels_msg(self, r: AllocationResult) -> Float64MultiArray:
        table = np.stack([r.torque_nm, r.force_n, r.slip, r.saturated.astype(float)])
        return Float64MultiArray(layout=self._layout, data=_doubles(table.ravel()))

    def status_msg(self, r: AllocationResult, strategy: str) -> DiagnosticStatus:
        sat = [n for n, s in zip(self.wheel_names, r.saturated, strict=True) if s]
        level = _ALLOCATION_LEVEL.get(str(r.status), 2)
        pairs = (("strategy", strategy), ("status", str(r.status)),
                 ("total_force_n", f"{r.total_force_n:.1f}"),
                 ("unallocated_force_n", f"{r.unallocated_force_n:.1f}"),
                 ("yaw_moment_nm", f"{r.yaw_moment_nm:.1f}"),
                 ("unallocated_yaw_moment_nm", f"{r.unallocated_yaw_moment_nm:.1f}"),
                 ("saturated_wheels", ",".join(sat)),
                 ("solve_time_us", f"{r.solve_time_us:.1f}"),
                 ("iterations", str(r.iterations)),
                 ("slip_loss_w", f"{r.slip_loss_w:.1f}"),
                 ("driveline_loss_w", f"{r.driveline_loss_w:.1f}"),
                 ("p_x", f"{r.p_x:.4f}"), ("p_mu", f"{r.p_mu:.4f}"))
        return DiagnosticStatus(level=bytes([level]), name="wheel_power: allocation",
                                message=f"{r.status}" + (f": {r.message}" if r.message else ""),
                                hardware_id="", values=[KeyValue(key=k, value=v)
                                                        for k, v in pairs])


# --------------------------------------------------------------------------- monitor


def efficiency_msg(b: PowerBalance, consumption_per_km: float) -> Float64MultiArray:
    """EFFICIENCY_FIELDS: efficiencies (1), powers (W), consumption (g/km fuel or Wh/km
    electric; NaN at standstill)."""
    vals = [b.slip_efficiency, b.driveline_efficiency, b.running_gear_efficiency,
            b.overall_efficiency, b.wheel_input_w, b.slip_loss_w, b.rolling_loss_w,
            b.driveline_loss_w, b.transmission_loss_w, b.output_w, b.engine_w,
            consumption_per_km]
    return Float64MultiArray(layout=vector_layout(EFFICIENCY_FIELDS), data=_doubles(vals))


def mobility_msg(m: MobilityIndices) -> Float64MultiArray:
    """MOBILITY_FIELDS: p_x, p_μ (1; ≥ 0 means the vehicle can move), forces N."""
    vals = [m.p_x, m.p_mu, m.max_traction_n, m.grip_traction_n, m.resistance_n]
    return Float64MultiArray(layout=vector_layout(MOBILITY_FIELDS), data=_doubles(vals))


def labelled_vector_msg(labels: Sequence[str], values: Iterable[float]) -> Float64MultiArray:
    vals = list(values)
    if len(vals) != len(labels):
        raise InputError("labels and values differ in length")
    return Float64MultiArray(layout=vector_layout(labels), data=_doubles(vals))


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
    msg.header.stamp = time_msg(t_s)
    return msg
