"""Fast encode/decode of plain DBC messages with integer arithmetic, cantools as the reference.

cantools spends tens of µs per frame (bitstruct formats, strict checks through several
layers of calls). At load time :func:`build_layout` derives from cantools' message model
(start bit, length, byte order, signedness, conversion, min/max) a compact layout whose
``encode``/``decode`` use one ``int.from_bytes``/``to_bytes`` and a shift and mask per
signal. It reproduces cantools' results exactly (``encode(..., scaling=True, strict=True,
padding=False)`` and ``decode(..., decode_choices=False, scaling=True)``): the raw value
comes from the signal's own conversion method (the same rounding), computed first as in
cantools (NaN → ValueError, ±inf → OverflowError); the range check uses cantools' tolerance
(``min − |scale|·1e-6``, ``max + |scale|·1e-6``) and, like cantools, exempts value-table
entries; a range error is an ``EncodeError``, a wrong length a ``DecodeError`` (the layout
never trims excess bytes: callers check the length first).

Only what it can do exactly is covered; :func:`build_layout` returns ``None`` for anything
else and the caller keeps cantools for that message (never silently different):
multiplexed or container messages, float signals, overlapping signals, scale 0. Encoding
(``can_encode``) additionally needs every signal bounded (min and max set) and every raw
value that passes the check (DBC range, table entries) to fit the signal's bits, so that
nothing can wrap.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)
from cantools.database.errors import DecodeError, EncodeError

#: conversions whose formulas the layout reproduces (a value table wraps one of them)
_CONVERSIONS = (IdentityConversion, LinearConversion, LinearIntegerConversion)


class LayoutEncodeError(EncodeError):
    """A value outside the signal's DBC range, or a wrong set of signal names."""


class LayoutDecodeError(DecodeError):
    """A payload whose length is not the message's."""


@dataclass(frozen=True, slots=True)
class _Signal:
    name: str
    #: bit position of the LSB in the payload read as one integer (little-endian signals:
    #: ``int.from_bytes(data, "little")``; big-endian: ``int.from_bytes(data, "big")``)
    shift: int
    mask: int
    #: 1 << (length − 1) for signed signals (two's complement), else 0
    sign_bit: int
    big_endian: bool
    #: raw → physical: identity (cantools returns the raw int) or raw·scale + offset
    identity: bool
    scale: Any
    offset: Any
    #: physical → raw exactly as cantools computes it
    to_raw: Callable[[float], int | float]
    lo: float
    hi: float
    #: raw values of the value table: cantools skips the range check for them
    choices: frozenset[int]
    minimum: Any
    maximum: Any


class MessageLayout:
    """Encoder/decoder of one non-multiplexed message (build with :func:`build_layout`)."""

    def __init__(self, message: Any, signals: tuple[_Signal, ...], can_encode: bool) -> None:
        self.name = str(message.name)
        self.length = int(message.length)
        self.can_encode = can_encode
        self._signals = signals
        # plain tuples: unpacking them in the loop is several times cheaper than attributes
        self._enc = tuple((s.name, s.to_raw, s.lo, s.hi, s.choices, s.mask, s.shift,
                           s.big_endian) for s in signals)
        self._dec = tuple((s.name, s.big_endian, s.shift, s.mask, s.sign_bit, s.identity,
                           s.scale, s.offset) for s in signals)
        self._names = frozenset(s.name for s in signals)
        self._has_big = any(s.big_endian for s in signals)
        self._has_little = any(not s.big_endian for s in signals)

    def encode(self, values: Mapping[str, float]) -> bytes:
        """Strict encode: every signal exactly once, each within its DBC range."""
        if not self.can_encode:
            raise LayoutEncodeError(f"{self.name}: not covered by the fast layout")
        if values.keys() != self._names:
            raise LayoutEncodeError(f"{self.name}: signals {sorted(values)} given, "
                                    f"expected {sorted(self._names)}")
        little = big = 0
        for name, to_raw, lo, hi, choices, mask, shift, is_big in self._enc:
            v = values[name]
            # the raw value first, as cantools: NaN → ValueError, ±inf → OverflowError
            raw: int = to_raw(v)  # type: ignore[assignment]  # round(): not is_float
            if not lo <= v <= hi and raw not in choices:
                self._range_error(name, v)
            raw &= mask  # two's complement; _encodable proved that nothing wraps
            if is_big:
                big |= raw << shift
            else:
                little |= raw << shift
        n = self.length
        if not self._has_big:
            return little.to_bytes(n, "little")
        if self._has_little:
            big |= int.from_bytes(little.to_bytes(n, "little"), "big")
        return big.to_bytes(n, "big")

    def decode(self, data: bytes | bytearray) -> dict[str, int | float]:
        """Physical values of every signal (raw int where cantools returns one)."""
        if len(data) != self.length:
            raise LayoutDecodeError(f"{self.name}: wrong data size: {len(data)} instead of "
                                    f"{self.length} bytes")
        little = int.from_bytes(data, "little") if self._has_little else 0
        big = int.from_bytes(data, "big") if self._has_big else 0
        out: dict[str, int | float] = {}
        for name, is_big, shift, mask, sign_bit, identity, scale, offset in self._dec:
            raw = ((big if is_big else little) >> shift) & mask
            if raw & sign_bit:
                raw -= mask + 1
            out[name] = raw if identity else raw * scale + offset
        return out

    def reader(self, names: Sequence[str]) -> Callable[[bytes | bytearray], list[int | float]]:
        """A decoder of just ``names`` (in that order) for hot paths that need a few signals:
        no dict, values as :meth:`decode` gives them. The caller checks the length (E2E)."""
        pos = {e[0]: e for e in self._dec}
        entries = tuple(pos[n][1:] for n in names)  # KeyError for an unknown name
        has_big, has_little = self._has_big, self._has_little

        def read(data: bytes | bytearray) -> list[int | float]:
            little = int.from_bytes(data, "little") if has_little else 0
            big = int.from_bytes(data, "big") if has_big else 0
            out: list[int | float] = []
            for is_big, shift, mask, sign_bit, identity, scale, offset in entries:
                raw = ((big if is_big else little) >> shift) & mask
                if raw & sign_bit:
                    raw -= mask + 1
                out.append(raw if identity else raw * scale + offset)
            return out

        return read

    def _range_error(self, name: str, v: float) -> None:
        s = next(s for s in self._signals if s.name == name)
        raise LayoutEncodeError(f'Expected signal "{name}" value in [{s.minimum}, '
                                f'{s.maximum}] in message "{self.name}", but got {v}.')


def build_layout(message: Any) -> MessageLayout | None:
    """The fast layout of a cantools message, or None if it cannot reproduce cantools."""
    if (message.is_container or message.is_multiplexed()
            or any(s.is_multiplexer or s.multiplexer_ids for s in message.signals)):
        return None
    n_bits = 8 * int(message.length)
    used = 0
    sigs = []
    can_encode = True
    for sg in message.signals:
        conv = sg.conversion
        # with decode_choices=False a value table only forwards to the plain conversion
        plain = getattr(conv, "_conversion", None) if isinstance(
            conv, NamedSignalConversion) else conv
        if conv.is_float or sg.length <= 0 or type(plain) not in _CONVERSIONS:
            return None
        scale, offset = plain.scale, plain.offset  # type: ignore[union-attr]
        if scale == 0:
            return None
        if sg.byte_order == "little_endian":
            big, shift = False, int(sg.start)
        else:
            # cantools' start of a Motorola signal is its MSB in sawtooth numbering
            network_msb = 8 * (sg.start // 8) + (7 - sg.start % 8)
            big, shift = True, n_bits - network_msb - sg.length
            if shift < 0:
                return None
        if not big and shift + sg.length > n_bits:
            return None
        mask = (1 << sg.length) - 1
        # the bits in network order (bit 0 = MSB of byte 0) to detect overlaps
        net = (mask << shift if big else _le_to_network(mask << shift, message.length))
        if used & net:
            return None  # overlapping signals (strict=False files): leave them to cantools
        used |= net
        tol = abs(scale) * 1e-6
        lo = sg.minimum - tol if sg.minimum is not None else float("-inf")
        hi = sg.maximum + tol if sg.maximum is not None else float("inf")
        can_encode = can_encode and _encodable(sg, conv, lo, hi)
        sigs.append(_Signal(str(sg.name), shift, mask, 1 << (sg.length - 1) if sg.is_signed
                            else 0, big, isinstance(plain, IdentityConversion), scale, offset,
                            conv.numeric_scaled_to_raw, lo, hi,
                            frozenset(conv.choices or ()), sg.minimum, sg.maximum))
    return MessageLayout(message, tuple(sigs), can_encode)


def _encodable(sg: Any, conv: Any, lo: float, hi: float) -> bool:
    """Bounded, and every raw value that passes the range check (or is a value-table
    entry) fits the signal's bits."""
    if sg.minimum is None or sg.maximum is None:
        return False
    rmin, rmax = ((-(1 << (sg.length - 1)), (1 << (sg.length - 1)) - 1) if sg.is_signed
                  else (0, (1 << sg.length) - 1))
    try:
        ends = (conv.numeric_scaled_to_raw(lo), conv.numeric_scaled_to_raw(hi),
                *(conv.choices or ()))
    except (ValueError, OverflowError):
        return False
    # the conversion is monotonic (linear), so both ends inside → everything inside
    return all(rmin <= r <= rmax for r in ends)


def _le_to_network(bits: int, length: int) -> int:
    return int.from_bytes(bits.to_bytes(length, "little"), "big")
