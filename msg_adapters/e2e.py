"""End-to-end protection of CAN payloads, in the spirit of AUTOSAR E2E profiles 1/2.

Layout used by every protected frame of the default driveline DBC: byte 0 is a CRC-8
SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF, not reflected) and the low nibble of byte 1
is a 4-bit alive counter. The CRC covers the 16-bit *data ID* (the arbitration ID, low byte
first — it is not transmitted, so a frame copied onto another ID fails the check) followed by
bytes 1..n-1 of the payload.

The receiver (:class:`E2EReceiver`) checks length, CRC and the counter step (mod 16): a
repeated counter (delta 0), an older one (delta 9..15: a delayed or replayed frame, STALE,
the reference is kept) or a forward jump larger than ``max_delta_counter`` is rejected;
deltas 2..max are accepted with the lost frames counted. After a forward jump the new counter
becomes the reference, so the next consecutive frame is accepted again (re-synchronisation,
as AUTOSAR profile 1 does). After a timeout with no
valid frame, the next valid-CRC frame starts a new sequence (status ``INITIAL``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF
COUNTER_MODULO = 16


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()


def crc8_j1850(data: bytes | bytearray | memoryview, init: int = CRC8_INIT) -> int:
    """CRC-8 SAE J1850 of ``data`` (check value for b"123456789" is 0x4B)."""
    crc = init & 0xFF
    for b in bytes(data):
        crc = _TABLE[crc ^ b]
    return crc ^ CRC8_XOR_OUT


def data_id_seed(data_id: int) -> int:
    """The CRC register after the data ID (2 bytes, LE): a constant per ID, computed once."""
    t = _TABLE
    return t[t[CRC8_INIT ^ (data_id & 0xFF)] ^ ((data_id >> 8) & 0xFF)]


def _payload_crc(seed: int, payload: bytes | bytearray) -> int:
    crc, t = seed, _TABLE
    for b in payload[1:]:
        crc = t[crc ^ b]
    return crc ^ CRC8_XOR_OUT


def frame_crc(data_id: int, payload: bytes | bytearray) -> int:
    """The CRC of a protected payload: over the data ID (2 bytes, LE) then ``payload[1:]``."""
    return _payload_crc(data_id_seed(data_id), payload)


def protect(data_id: int, payload: bytes | bytearray, counter: int) -> bytes:
    """Write ``counter`` (mod 16) into byte 1's low nibble and the CRC into byte 0."""
    return _protect(data_id_seed(data_id), payload, counter)


def _protect(seed: int, payload: bytes | bytearray, counter: int) -> bytes:
    if len(payload) < 2:
        raise ValueError("a protected payload has at least 2 bytes")
    buf = bytearray(payload)
    buf[1] = (buf[1] & 0xF0) | (counter % COUNTER_MODULO)
    buf[0] = _payload_crc(seed, buf)
    return bytes(buf)


def read_counter(payload: bytes | bytearray) -> int:
    return payload[1] & 0x0F


class E2EStatus(enum.StrEnum):
    """Outcome of one receive check (accepted: OK, OK_SOME_LOST, INITIAL)."""

    OK = "ok"
    OK_SOME_LOST = "ok_some_lost"
    INITIAL = "initial"
    REPEATED = "repeated"
    #: an older counter (a delayed or replayed frame): rejected, reference kept
    STALE = "stale"
    WRONG_SEQUENCE = "wrong_sequence"
    BAD_CRC = "bad_crc"
    BAD_LENGTH = "bad_length"

    @property
    def accepted(self) -> bool:
        return self in ACCEPTED


#: the accepted statuses (``status in ACCEPTED`` is the cheap form of ``status.accepted``)
ACCEPTED = frozenset((E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL))


@dataclass
class E2ECounters:
    """How many frames ended in each status, plus frames lost inside accepted gaps."""

    by_status: dict[E2EStatus, int] = field(default_factory=dict)
    lost_frames: int = 0

    @property
    def rejected(self) -> int:
        return sum(n for s, n in self.by_status.items() if not s.accepted)

    @property
    def accepted(self) -> int:
        return sum(n for s, n in self.by_status.items() if s.accepted)


class E2ESender:
    """Keeps the alive counter of one data ID and protects payloads with it."""

    def __init__(self, data_id: int) -> None:
        self.data_id = data_id
        self._seed = data_id_seed(data_id)
        self._counter = 0

    def protect(self, payload: bytes | bytearray) -> bytes:
        out = _protect(self._seed, payload, self._counter)
        self._counter = (self._counter + 1) % COUNTER_MODULO
        return out

    def reset(self) -> None:
        self._counter = 0


class E2EReceiver:
    """Checks the frames of one data ID (state: the last accepted counter and its time)."""

    def __init__(
        self, data_id: int, length: int, *, max_delta_counter: int = 3, timeout_s: float = 0.1
    ) -> None:
        if not 1 <= max_delta_counter < COUNTER_MODULO:
            raise ValueError("max_delta_counter must be in 1..15")
        self.data_id = data_id
        self._seed = data_id_seed(data_id)
        self.length = length
        self.max_delta_counter = max_delta_counter
        self.timeout_s = timeout_s
        self.counters = E2ECounters()
        self._last_counter: int | None = None
        self._last_ok_t_s: float | None = None

    def reset(self) -> None:
        self._last_counter = None
        self._last_ok_t_s = None

    def timed_out(self, t_s: float) -> bool:
        """True when no frame was accepted within ``timeout_s`` before ``t_s`` (or ever)."""
        return self._last_ok_t_s is None or t_s - self._last_ok_t_s > self.timeout_s

    @property
    def last_ok_t_s(self) -> float | None:
        return self._last_ok_t_s

    def check(self, payload: bytes | bytearray, t_s: float) -> E2EStatus:
        status = self._check(payload, t_s)
        by_status = self.counters.by_status
        by_status[status] = by_status.get(status, 0) + 1
        return status

    def _check(self, payload: bytes | bytearray, t_s: float) -> E2EStatus:
        if len(payload) != self.length:
            return E2EStatus.BAD_LENGTH
        if payload[0] != _payload_crc(self._seed, payload):
            return E2EStatus.BAD_CRC
        counter = payload[1] & 0x0F
        last = self._last_counter
        # timed_out(t_s), inlined: this runs for every received frame
        if last is None or self._last_ok_t_s is None or t_s - self._last_ok_t_s > self.timeout_s:
            self._accept(counter, t_s)
            return E2EStatus.INITIAL
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta > COUNTER_MODULO // 2:
            return E2EStatus.STALE
        if delta > self.max_delta_counter:
            # re-synchronise on the new sequence, but do not trust this frame
            self._last_counter = counter
            return E2EStatus.WRONG_SEQUENCE
        self._accept(counter, t_s)
        if delta > 1:
            self.counters.lost_frames += delta - 1
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.OK

    def _accept(self, counter: int, t_s: float) -> None:
        self._last_counter = counter
        self._last_ok_t_s = t_s
