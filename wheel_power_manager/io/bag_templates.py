"""The replay's output messages by hand: CDR templates and encoders, and the values of
each message in its encoder's order (``msg_adapters.ros_outputs``).

A template is the bytes of a message serialized once by the reference path (the encoders,
serialized with the typestore) with the parts that change per cycle (header stamp, the
trailing float64 data) patched in; the status messages are encoded string by string.  The
recorder (:mod:`.bag_outputs`) checks every template against the reference path on the
first cycle, test_replay_io every message of a replay, test_replay_fastpaths the encoders.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np

from ..core.efficiency import MobilityIndices, PowerBalance
from ..core.types import AllocationResult, Estimate
from ..core.vehicle import BoolArray, FloatArray
from ..errors import BagError
from ..ros.trip import TRIP_FIELDS
from .bag_cdr import _STAMP, _U32, CDR_LE


def stamp_bytes(t_s: float) -> bytes:
    """builtin_interfaces/Time of ``t_s``, as ``msg_adapters.ros_outputs.time_msg`` rounds
    it (floor seconds; non-finite → zero)."""
    if not math.isfinite(t_s):
        return _STAMP.pack(0, 0)
    sec = math.floor(t_s)
    return _STAMP.pack(sec, min(round((t_s - sec) * 1e9), 999_999_999))


# --------------------------------------------------------------------------- outputs


class DoublesTemplate:
    """A message whose only changing parts are the header stamp (optional, the first field)
    and the float64 values that end it, e.g. a labelled Float64MultiArray, a JointState
    with only ``effort`` set, a TwistWithCovarianceStamped."""

    def __init__(self, reference: bytes, n_doubles: int, *, stamped: bool) -> None:
        tail = 8 * n_doubles
        if not reference.startswith(CDR_LE) or len(reference) < 4 + tail + 8 * stamped:
            raise BagError("output template: not a little-endian CDR message of that size")
        self.head = reference[:4] if stamped else reference[:len(reference) - tail]
        self.mid = reference[12:len(reference) - tail] if stamped else b""
        self._stamped = stamped
        self.n = n_doubles
        # The reference must be reproduced from its own parts.
        stamp = reference[4:12] if stamped else b""
        if self._join(stamp, reference[len(reference) - tail:]) != reference:
            raise BagError("output template does not reproduce its reference message")

    def _join(self, stamp: bytes, doubles: bytes) -> bytes:
        return b"".join((self.head, stamp, self.mid, doubles))

    def encode(self, doubles: bytes, t_s: float = math.nan) -> bytes:
        """``doubles``: the ``n`` float64 values, little-endian (``ndarray.tobytes()``)."""
        if len(doubles) != 8 * self.n:
            raise BagError(f"output template expects {self.n} values, got {len(doubles) // 8}")
        return self._join(stamp_bytes(t_s) if self._stamped else b"", doubles)


def _string_block(text: str) -> tuple[bytes, int]:
    """A CDR string that starts aligned: length (with the NUL), bytes, NUL, then the padding
    that aligns what follows to 4 — and the size of that padding."""
    raw = text.encode()
    pad = -(len(raw) + 1) & 3
    return _U32.pack(len(raw) + 1) + raw + b"\x00" * (1 + pad), pad


class DiagnosticStatusEncoder:
    """diagnostic_msgs/DiagnosticStatus with a fixed name, hardware id and keys: level byte,
    name, message, hardware_id, then the KeyValue sequence (strings aligned to 4).

    Every string starts aligned (the level byte is followed by 3 bytes of padding), so each
    string's block, padding included, does not depend on where it is; only the message's
    last string goes without its padding."""

    #: encoded value strings kept (values repeat: status names, counts, zeros)
    CACHE = 4096

    def __init__(self, name: str, hardware_id: str, keys: Sequence[str]) -> None:
        if not keys:
            raise BagError("diagnostic status encoder: no keys")
        self._name = _string_block(name)[0]
        self._hardware_id = _string_block(hardware_id)[0] + _U32.pack(len(keys))
        self._keys = [_string_block(k)[0] for k in keys]
        self._blocks: dict[str, tuple[bytes, int]] = {}
        #: value lengths → the struct of the KeyValue sequence and its arguments (the
        #: strings left empty)
        self._packers: dict[tuple[int, ...], tuple[struct.Struct, list[bytes | int]]] = {}

    def _block(self, text: str) -> tuple[bytes, int]:
        b = self._blocks.get(text)
        if b is None:
            if len(self._blocks) >= self.CACHE:
                self._blocks.clear()
            b = self._blocks[text] = _string_block(text)
        return b

    def encode(self, level: int, message: str, values: Sequence[str]) -> bytes:
        keys = self._keys
        if len(values) != len(keys):
            raise BagError(f"diagnostic status: {len(values)} values for "
                           f"{len(keys)} keys")
        # values change every cycle (forces, losses): encoded inline, not cached, in one
        # encode (a value holding a NUL, which would break the split, goes one by one)
        out = self.encode_joined(level, message, "\x00".join(values))
        if out is not None:
            return out
        parts = [CDR_LE, _LEVELS[level], self._name, self._block(message)[0],
                 self._hardware_id]
        extend = parts.extend
        lengths = _LENGTHS
        pad = 0
        for k, raw in zip(keys, [v.encode() for v in values], strict=True):
            n = len(raw) + 1
            pad = -n & 3
            extend((k, lengths[n] if n < 256 else _U32.pack(n), raw, _NULS[pad]))
        out = b"".join(parts)
        return out[:len(out) - pad] if pad else out

    @property
    def key_blocks(self) -> tuple[bytes, ...]:
        """Each key as the CDR string block the KeyValue sequence holds (padding included)."""
        return tuple(self._keys)

    def prefix(self, level: int, message: str) -> bytes:
        """The message up to its KeyValue sequence (level, name, message, hardware id and
        the sequence's length), as :meth:`encode_joined` writes it."""
        return b"".join((CDR_LE, _LEVELS[level], self._name, self._block(message)[0],
                         self._hardware_id))

    def encode_joined(self, level: int, message: str, joined: str) -> bytes | None:
        """:meth:`encode` of the values joined by NULs; None when ``joined`` does not split
        into one value per key (a value holding a NUL: use :meth:`encode`)."""
        raws = joined.encode().split(b"\x00")
        if len(raws) != len(self._keys):
            return None
        # The KeyValue sequence in one struct call: a struct per combination of value
        # lengths (they repeat: the same numbers of digits), its "s" fields padding each
        # string with its NUL and alignment.
        lens = tuple(map(len, raws))
        packer = self._packers.get(lens)
        if packer is None:
            packer = self._packer(lens)
        st, args = packer
        args = args.copy()
        args[2::3] = raws  # (key block, length, string) by value
        return b"".join((CDR_LE, _LEVELS[level], self._name, self._block(message)[0],
                         self._hardware_id, st.pack(*args)))

    def _packer(self, lens: tuple[int, ...]) -> tuple[struct.Struct, list[bytes | int]]:
        if len(self._packers) >= self.CACHE:
            self._packers.clear()
        fields = ["<"]
        last = len(lens) - 1
        for i, (k, n) in enumerate(zip(self._keys, lens, strict=True)):
            # key block, length (with the NUL), the string, its NUL and padding (the
            # message's last string goes without its padding)
            size = n + 1 if i == last else (n + 1 + (-(n + 1) & 3))
            fields.append(f"{len(k)}sI{size}s")
        args: list[bytes | int] = []
        for k, n in zip(self._keys, lens, strict=True):
            args += (k, n + 1, b"")  # the string is this message's
        packer = self._packers[lens] = (struct.Struct("".join(fields)), args)
        return packer


#: CDR string lengths (with the NUL) of the short strings
_LENGTHS = tuple(_U32.pack(n) for n in range(256))
#: a string's NUL and the padding after it, by the size of the padding
_NULS = tuple(b"\x00" * (1 + p) for p in range(4))


def encode_diagnostic_array(t_s: float, frame_id: str,
                            statuses: Sequence[tuple[int, str, str, str,
                                                     Sequence[tuple[str, str]]]]) -> bytes:
    """diagnostic_msgs/DiagnosticArray: header, then every status (level byte, name,
    message, hardware_id, KeyValue sequence); each string aligned to 4 after the level byte
    (which follows the previous string unaligned).

    Every string starts aligned, so each is its cached block with the padding after it
    (:func:`_string_block`), except the one a level byte or the end follows: that one loses
    its padding, and the level byte is padded from where the string ended."""
    block = _array_block
    parts = [CDR_LE, stamp_bytes(t_s), block(frame_id)[0], _U32.pack(len(statuses))]
    append = parts.append
    pad = 0  # the padding after the last string appended (0: ends aligned)
    for level, name, message, hardware_id, values in statuses:
        if pad:
            parts[-1] = parts[-1][:-pad]
        if not 0 <= level < 256:
            raise ValueError("byte must be in range(0, 256)")  # as bytearray.append
        # the level byte where the string ended (4 - pad past alignment), then its padding
        append(_LEVEL_PADS[pad][level])
        append(block(name)[0])
        append(block(message)[0])
        append(block(hardware_id)[0])
        append(_U32.pack(len(values)))
        pad = 0
        for key, value in values:
            append(block(key)[0])
            data, pad = block(value)
            append(data)
    if pad:
        parts[-1] = parts[-1][:-pad]
    return b"".join(parts)


#: the strings of /diagnostics as blocks (names, keys and most values repeat)
_ARRAY_BLOCKS: dict[str, tuple[bytes, int]] = {}


def _array_block(text: str) -> tuple[bytes, int]:
    b = _ARRAY_BLOCKS.get(text)
    if b is None:
        if len(_ARRAY_BLOCKS) >= DiagnosticStatusEncoder.CACHE:
            _ARRAY_BLOCKS.clear()
        b = _ARRAY_BLOCKS[text] = _string_block(text)
    return b


#: a level byte and the padding after it
_LEVELS = tuple(bytes((i, 0, 0, 0)) for i in range(256))
#: a level byte and the padding after it, by the padding the previous string went without
#: (the byte comes 0-3 bytes past a 4-byte boundary)
_LEVEL_PADS = tuple(tuple(bytes((i,)) + b"\x00" * (-(5 - p) & 3) for i in range(256))
                    for p in range(4))


F8 = np.dtype(np.float64)


def f8_bytes(a: FloatArray | BoolArray) -> bytes:
    """The float64 bytes of a 1-D array (a bool array as 0.0/1.0, as concatenate casts)."""
    return (a if a.dtype is F8 else a.astype(F8)).tobytes()


ESTIMATE_SCALARS = struct.Struct("<7d")


def estimate_bytes(e: Estimate) -> bytes:
    """``EstimateCodec.encode``'s data: ESTIMATE_SCALARS, then the wheel table by rows."""
    return b"".join((ESTIMATE_SCALARS.pack(e.t_s, e.speed_mps, e.speed_var, e.accel_mps2,
                                            e.accel_var, e.yaw_rate_radps, e.grade_rad),
                     f8_bytes(e.slip), f8_bytes(e.slip_var), f8_bytes(e.normal_load_n),
                     f8_bytes(e.normal_load_var), f8_bytes(e.rolling_radius_m),
                     f8_bytes(e.friction_utilisation), f8_bytes(e.friction_peak),
                     f8_bytes(e.friction_peak_var), f8_bytes(e.wheel_valid)))


def estimate_values(e: Estimate) -> FloatArray:
    """:func:`estimate_bytes` by concatenation (its test oracle)."""
    return np.concatenate(((e.t_s, e.speed_mps, e.speed_var, e.accel_mps2, e.accel_var,
                            e.yaw_rate_radps, e.grade_rad), e.slip, e.slip_var,
                           e.normal_load_n, e.normal_load_var, e.rolling_radius_m,
                           e.friction_utilisation, e.friction_peak, e.friction_peak_var,
                           e.wheel_valid), dtype=np.float64)


_TWIST = struct.Struct("<7d")
_TWIST_ZEROS = bytes(8 * 34)
_MINUS_ONE = struct.pack("<d", -1.0)


def velocity_bytes(e: Estimate) -> bytes:
    """``velocity_msg``'s twist (linear.x, angular.z) and covariance (speed variance or −1
    in [0], −1 in [35])."""
    var = e.speed_var if math.isfinite(e.speed_var) else -1.0
    return b"".join((_TWIST.pack(e.speed_mps, 0.0, 0.0, 0.0, 0.0, e.yaw_rate_radps, var),
                     _TWIST_ZEROS, _MINUS_ONE))


def wheels_bytes(r: AllocationResult) -> bytes:
    """``AllocationEncoder.wheels_msg``'s ALLOCATION_WHEEL_ROWS × wheels table."""
    return b"".join((f8_bytes(r.torque_nm), f8_bytes(r.force_n), f8_bytes(r.slip),
                     f8_bytes(r.saturated)))


def wheels_values(r: AllocationResult) -> FloatArray:
    """:func:`wheels_bytes` by concatenation (its test oracle)."""
    return np.concatenate((r.torque_nm, r.force_n, r.slip, r.saturated), dtype=np.float64)


EFFICIENCY = struct.Struct("<12d")
MOBILITY = struct.Struct("<5d")
TRIP = struct.Struct(f"<{len(TRIP_FIELDS)}d")


def efficiency_values(b: PowerBalance, consumption: float) -> tuple[float, ...]:
    """``efficiency_msg``'s EFFICIENCY_FIELDS."""
    return (b.slip_efficiency, b.driveline_efficiency, b.running_gear_efficiency,
            b.overall_efficiency, b.wheel_input_w, b.slip_loss_w, b.rolling_loss_w,
            b.driveline_loss_w, b.transmission_loss_w, b.output_w, b.engine_w, consumption)


def mobility_values(m: MobilityIndices) -> tuple[float, ...]:
    """``mobility_msg``'s MOBILITY_FIELDS."""
    return (m.p_x, m.p_mu, m.max_traction_n, m.grip_traction_n, m.resistance_n)


def pack_doubles(values: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(values)}d", *values)
