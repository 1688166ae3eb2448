"""Bus state and its report (what the ROS layer puts on /diagnostics), the decoding of
SocketCAN error frames (linux/can/error.h) into that state, the counters and send report a
CanBus keeps, and the link state read from sysfs."""

from __future__ import annotations

import enum
import errno
from dataclasses import dataclass, field
from pathlib import Path

import can

# linux/can/error.h: error class bits in the CAN ID of an error frame
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
# data[1] for CAN_ERR_CRTL
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

_CLASS_NAMES = {
    CAN_ERR_TX_TIMEOUT: "tx-timeout", CAN_ERR_LOSTARB: "lost-arbitration",
    CAN_ERR_CRTL: "controller", CAN_ERR_PROT: "protocol", CAN_ERR_TRX: "transceiver",
    CAN_ERR_ACK: "no-ack", CAN_ERR_BUSOFF: "bus-off", CAN_ERR_BUSERROR: "bus-error",
    CAN_ERR_RESTARTED: "restarted",
}


class BusState(enum.StrEnum):
    ACTIVE = "active"
    #: error counters above 96 (error warning)
    WARNING = "warning"
    #: error passive (counters above 127): still sending, but something is wrong
    PASSIVE = "passive"
    BUS_OFF = "bus_off"
    #: the interface is down or gone; reopening with backoff
    DOWN = "down"
    CLOSED = "closed"


@dataclass(frozen=True)
class ErrorFrameInfo:
    """One SocketCAN error frame, decoded."""

    error_class: int
    controller: int

    @property
    def bus_off(self) -> bool:
        return bool(self.error_class & CAN_ERR_BUSOFF)

    @property
    def restarted(self) -> bool:
        return bool(self.error_class & CAN_ERR_RESTARTED)

    @property
    def back_to_active(self) -> bool:
        return bool(self.error_class & CAN_ERR_CRTL and self.controller & CAN_ERR_CRTL_ACTIVE)

    @property
    def passive(self) -> bool:
        mask = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
        return bool(self.error_class & CAN_ERR_CRTL and self.controller & mask)

    @property
    def warning(self) -> bool:
        mask = CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING
        return bool(self.error_class & CAN_ERR_CRTL and self.controller & mask)

    def describe(self) -> str:
        names = [n for bit, n in _CLASS_NAMES.items() if self.error_class & bit] or ["unknown"]
        return f"error frame: {'+'.join(names)} (class 0x{self.error_class:03X}, " \
               f"controller 0x{self.controller:02X})"


def parse_error_frame(msg: can.Message) -> ErrorFrameInfo:
    """python-can puts the error class in ``arbitration_id`` and the details in ``data``."""
    data = bytes(msg.data or b"")
    return ErrorFrameInfo(int(msg.arbitration_id) & 0x1FFFFFFF, data[1] if len(data) > 1 else 0)


def error_frame(error_class: int, controller: int = 0) -> can.Message:
    """Build an error frame as SocketCAN delivers it (for tests and fault injection)."""
    data = bytearray(8)
    data[1] = controller & 0xFF
    return can.Message(arbitration_id=error_class, is_error_frame=True, data=data,
                       is_extended_id=False)


@dataclass(frozen=True)
class CanBusStatus:
    """A snapshot of one bus: its state and every counter since it was opened."""

    state: BusState
    interface: str
    channel: str
    tx_frames: int = 0
    tx_failures: int = 0
    tx_retries: int = 0
    #: sends that met a full transmit queue (ENOBUFS / "Transmit buffer full")
    tx_buffer_full: int = 0
    #: pending frames replaced by a newer one with the same ID (only the newest is kept)
    tx_superseded: int = 0
    tx_pending: int = 0
    rx_frames: int = 0
    rx_overflow: int = 0
    rx_errors: int = 0
    error_frames: int = 0
    bus_off_events: int = 0
    reopen_count: int = 0
    reopen_failures: int = 0
    recoveries: int = 0
    #: frames received with one of *our* transmit IDs: another node is sending them
    foreign_tx_frames: int = 0
    foreign_tx_ids: tuple[int, ...] = ()
    last_error: str = ""

    @property
    def level(self) -> int:
        """diagnostic_msgs level: 0 OK, 1 WARN, 2 ERROR."""
        if self.state in (BusState.BUS_OFF, BusState.DOWN, BusState.CLOSED):
            return 2
        if self.foreign_tx_frames:
            return 2
        if self.state is not BusState.ACTIVE or self.tx_pending:
            return 1
        return 0

    @property
    def message(self) -> str:
        if self.foreign_tx_frames:
            ids = ", ".join(f"0x{i:03X}" for i in self.foreign_tx_ids)
            return f"{self.state.value}; another node sends our IDs {ids}"
        if self.state is BusState.ACTIVE and self.tx_pending:
            return f"active; {self.tx_pending} frame(s) pending (transmit queue full)"
        return self.state.value if not self.last_error or self.level == 0 \
            else f"{self.state.value}: {self.last_error}"

    def values(self) -> tuple[tuple[str, str], ...]:
        """Key/value pairs for a diagnostic_msgs/DiagnosticStatus."""
        skip = {"state", "foreign_tx_ids", "last_error"}
        out = [("state", self.state.value), ("interface", f"{self.interface}:{self.channel}")]
        out += [(k, str(v)) for k, v in self.__dict__.items() if k not in skip
                and k not in ("interface", "channel")]
        out.append(("foreign_tx_ids", " ".join(f"0x{i:03X}" for i in self.foreign_tx_ids)))
        out.append(("last_error", self.last_error))
        return tuple(out)


#: errno values of a send that mean the interface is down or gone (not a full queue)
LINK_DOWN_ERRNOS = {errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.ENETUNREACH, errno.EBADF}


@dataclass(frozen=True)
class TxReport:
    """What one :meth:`CanBus.send` did."""

    sent: int = 0
    failed: int = 0
    retries: int = 0
    #: pending frames from an earlier cycle replaced by a newer frame with the same ID
    superseded: int = 0
    errors: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.failed == 0


@dataclass
class BusCounters:
    """What a CanBus has counted since it was made (copied into CanBusStatus)."""

    tx_frames: int = 0
    tx_failures: int = 0
    tx_retries: int = 0
    tx_buffer_full: int = 0
    tx_superseded: int = 0
    rx_frames: int = 0
    rx_overflow: int = 0
    rx_errors: int = 0
    error_frames: int = 0
    bus_off_events: int = 0
    reopen_count: int = 0
    reopen_failures: int = 0
    recoveries: int = 0
    foreign_tx_frames: int = 0
    foreign_ids: set[int] = field(default_factory=set)
    last_error: str = ""


def link_info(channel: str) -> tuple[int, bool] | None:
    """(ifindex, administratively up) of a network interface, None when it does not exist."""
    base = Path("/sys/class/net") / channel
    try:
        ifindex = int((base / "ifindex").read_text())
        flags = int((base / "flags").read_text(), 16)
    except (OSError, ValueError):
        return None
    return ifindex, bool(flags & 0x1)
