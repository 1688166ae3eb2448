"""The bus wrapper on python-can ``virtual`` (two buses back to back), with fault injection.

Faults a virtual bus cannot produce are injected by named fakes: ``TxQueueFullBus`` raises
``can.CanOperationError(ENOBUFS)`` on send like a full SocketCAN queue, ``LinkControlBus``
fails like an interface that went down. The same cases run against a real kernel in
test/vcan (QEMU guest).
"""

from __future__ import annotations

import errno
import time
from collections.abc import Callable
from typing import Any, ClassVar

import can
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from msg_adapters.can_codec import CommandFrame, DrivelineCodec, SuiteState, default_map_path
from wheel_power_manager.errors import CanError, ConfigError
from wheel_power_manager.io.can_bus import BusState, CanBus, CanBusConfig
from wheel_power_manager.io.can_status import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_CRTL_TX_WARNING,
    CAN_ERR_RESTARTED,
    error_frame,
)

_channel_seq = iter(range(1_000_000))


pytestmark = pytest.mark.usefixtures("no_bus_left_open")


@pytest.fixture
def channel() -> str:
    return f"test-bus-{next(_channel_seq)}"


def _wait(pred: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


class TxQueueFullBus(VirtualBus):
    """A virtual bus whose transmit queue is full for the next ``full_sends`` sends."""

    def __init__(self, channel: str, **kw: Any) -> None:
        super().__init__(channel=channel, **kw)
        self.full_sends = 0
        self.attempts = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts += 1
        if self.full_sends > 0:
            self.full_sends -= 1
            raise can.CanOperationError("Failed to transmit: No buffer space available",
                                        errno.ENOBUFS)
        super().send(msg, timeout)


class LinkControlBus(VirtualBus):
    """A virtual bus on a link that can go down (sends fail ENETDOWN) or vanish."""

    link: ClassVar[dict[str, str]] = {}

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.link.get(str(self.channel_id), "up") != "up":
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        super().send(msg, timeout)


def _factory(cls: type[VirtualBus], made: list[VirtualBus]) -> Callable[[CanBusConfig], Any]:
    def make(cfg: CanBusConfig) -> VirtualBus:
        if cls is LinkControlBus and LinkControlBus.link.get(cfg.channel) == "gone":
            raise CanError(f"no such device {cfg.channel}")
        bus = cls(channel=cfg.channel)
        made.append(bus)
        return bus
    return make


def _cfg(channel: str, **kw: Any) -> CanBusConfig:
    return CanBusConfig(interface="virtual", channel=channel, **kw)


def test_send_receive_back_to_back(channel: str) -> None:
    codec = DrivelineCodec.from_yaml(default_map_path())
    with CanBus(_cfg(channel), tx_ids=codec.command_ids) as a, CanBus(_cfg(channel)) as b:
        report = a.send(codec.encode_command(np.arange(8.0)))
        assert report.ok and report.sent == 3
        got = b.receive(timeout_s=1.0, min_frames=3)
        assert [m.arbitration_id for m in got] == [0x100, 0x101, 0x102]
        assert a.receive() == []  # own frames are not received
        st = a.status()
        assert st.state is BusState.ACTIVE and st.tx_frames == 3 and st.level == 0
        assert b.status().rx_frames == 3


def test_shutdown_is_idempotent_and_send_after_is_an_error(channel: str) -> None:
    bus = CanBus(_cfg(channel))
    bus.shutdown()
    bus.shutdown()
    assert not bus.is_open and bus.status().state is BusState.CLOSED
    with pytest.raises(CanError):
        bus.send([can.Message(arbitration_id=1, data=b"", is_extended_id=False)])


def test_no_implicit_configuration(channel: str, monkeypatch: pytest.MonkeyPatch,
                                   tmp_path: Any) -> None:
    # python-can would read these; our bus must not
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can42")
    monkeypatch.setenv("CAN_CONFIG", '{"receive_own_messages": true}')
    (tmp_path / "can.ini").write_text("[default]\ninterface = socketcan\nchannel = can42\n")
    monkeypatch.chdir(tmp_path)
    with CanBus(_cfg(channel)) as a, CanBus(_cfg(channel)) as b:
        a.send([can.Message(arbitration_id=5, data=b"\x01", is_extended_id=False)])
        assert len(b.receive(timeout_s=1.0)) == 1
        assert a.receive(timeout_s=0.1) == []  # receive_own_messages stayed off
    with pytest.raises(ConfigError):
        CanBusConfig(interface="no-such-interface")


def test_open_failure_leaves_nothing_open() -> None:
    def broken(cfg: CanBusConfig) -> can.BusABC:
        raise CanError("cannot open")
    with pytest.raises(CanError):
        CanBus(_cfg("x"), bus_factory=broken)


def test_transmit_queue_full_retries_inside_the_cycle(channel: str) -> None:
    made: list[VirtualBus] = []
    codec = DrivelineCodec.from_yaml(default_map_path())
    with CanBus(_cfg(channel, tx_budget_s=0.05), bus_factory=_factory(TxQueueFullBus, made),
                tx_ids=codec.command_ids) as a, CanBus(_cfg(channel)) as b:
        fake = made[0]
        assert isinstance(fake, TxQueueFullBus)
        fake.full_sends = 2  # the queue drains after two attempts
        report = a.send(codec.encode_command(np.full(8, 5.0)))
        assert report.ok and report.retries == 2 and report.sent == 3
        assert len(b.receive(timeout_s=1.0, min_frames=3)) == 3
        st = a.status()
        assert st.tx_buffer_full == 2 and st.tx_retries == 2 and st.state is BusState.ACTIVE


def test_transmit_queue_full_keeps_only_the_newest_command(channel: str) -> None:
    made: list[VirtualBus] = []
    codec = DrivelineCodec.from_yaml(default_map_path())
    rx_codec = DrivelineCodec.from_yaml(default_map_path())
    with CanBus(_cfg(channel, tx_budget_s=0.002), bus_factory=_factory(TxQueueFullBus, made),
                tx_ids=codec.command_ids) as a, CanBus(_cfg(channel)) as b:
        fake = made[0]
        assert isinstance(fake, TxQueueFullBus)
        fake.full_sends = 10**6  # full for the whole cycle
        r1 = a.send(codec.encode_command(np.full(8, 1.0)))
        assert r1.failed == 3 and r1.sent == 0 and len(a.pending) == 3
        assert "No buffer space" in r1.errors[0]
        st = a.status()
        assert st.tx_pending == 3 and st.level == 1 and "pending" in st.message
        fake.full_sends = 10**6
        r2 = a.send(codec.encode_command(np.full(8, 2.0)))
        assert r2.superseded == 3 and len(a.pending) == 3
        fake.full_sends = 0  # the queue drains
        r3 = a.send(codec.encode_command(np.full(8, 3.0)))
        assert r3.ok and r3.superseded == 3 and not a.pending
        got = b.receive(timeout_s=1.0, min_frames=3)
        decoded = [rx_codec.decode(m, 0.0) for m in got]
        # only the newest command went out; the counter gap is within the accepted delta
        assert [d.torque_nm[0] for d in decoded if d is not None] == [3.0, 3.0, 3.0]
        assert a.status().tx_superseded == 6 and a.status().tx_buffer_full > 6


def test_interface_down_and_back_reopens_with_backoff(channel: str) -> None:
    made: list[VirtualBus] = []
    cfg = _cfg(channel, reopen_backoff_s=0.02, reopen_backoff_max_s=0.08,
               supervisor_period_s=0.005)
    frame = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    LinkControlBus.link[channel] = "up"
    with CanBus(cfg, bus_factory=_factory(LinkControlBus, made)) as a, \
            CanBus(_cfg(channel)) as b:
        assert a.send([frame]).ok
        LinkControlBus.link[channel] = "gone"  # down, and reopening fails
        r = a.send([frame])
        assert not r.ok and "Network is down" in r.errors[0]
        assert a.status().state is BusState.DOWN and a.status().level == 2
        assert _wait(lambda: a.status().reopen_failures >= 2)
        LinkControlBus.link[channel] = "down"  # device exists again, link still down
        assert _wait(lambda: a.status().reopen_count >= 1)
        assert a.status().state is BusState.DOWN
        LinkControlBus.link[channel] = "up"
        assert _wait(lambda: a.send([frame]).ok)
        st = a.status()
        assert st.state is BusState.ACTIVE and st.recoveries >= 1
        assert len(b.receive(timeout_s=1.0)) >= 1
    assert all(m._is_shutdown for m in made)  # every reopened bus was closed
    LinkControlBus.link.pop(channel)


def test_bus_off_and_error_frames_reported_and_recovered(channel: str) -> None:
    with CanBus(_cfg(channel)) as a, CanBus(_cfg(channel)) as peer:
        peer.send([error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_WARNING)])
        assert _wait(lambda: a.status().state is BusState.WARNING)
        peer.send([error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE)])
        assert _wait(lambda: a.status().state is BusState.PASSIVE)
        peer.send([error_frame(CAN_ERR_BUSOFF)])
        assert _wait(lambda: a.status().state is BusState.BUS_OFF)
        st = a.status()
        assert st.bus_off_events == 1 and st.level == 2 and "bus-off" in st.last_error
        assert a.receive() == []  # error frames never reach the data queue
        peer.send([error_frame(CAN_ERR_RESTARTED)])
        assert _wait(lambda: a.status().state is BusState.ACTIVE)
        # a second bus-off, cleared this time by traffic from another node
        peer.send([error_frame(CAN_ERR_BUSOFF)])
        assert _wait(lambda: a.status().state is BusState.BUS_OFF)
        peer.send([can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False)])
        assert _wait(lambda: a.status().state is BusState.ACTIVE)
        peer.send([error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE)])
        st = a.status()
        assert st.bus_off_events == 2 and st.recoveries >= 2
        assert _wait(lambda: a.status().error_frames == 6)
        values = dict(a.status().values())
        assert values["bus_off_events"] == "2" and values["state"] == "active"


def test_another_node_sending_our_ids_is_detected(channel: str) -> None:
    codec = DrivelineCodec.from_yaml(default_map_path())
    intruder = DrivelineCodec.from_yaml(default_map_path())
    with CanBus(_cfg(channel), tx_ids=codec.command_ids) as a, CanBus(_cfg(channel)) as b:
        a.send(codec.encode_command(np.zeros(8)))
        assert a.status().foreign_tx_frames == 0
        b.send(intruder.encode_command(np.full(8, 100.0))[:2])
        assert _wait(lambda: a.status().foreign_tx_frames == 2)
        st = a.status()
        assert st.foreign_tx_ids == (0x100, 0x101) and st.level == 2
        assert "another node sends our IDs 0x100, 0x101" in st.message


def test_heartbeat_is_periodic(channel: str) -> None:
    codec = DrivelineCodec.from_yaml(default_map_path())
    rx = DrivelineCodec.from_yaml(default_map_path())
    with CanBus(_cfg(channel, supervisor_period_s=0.005)) as a, CanBus(_cfg(channel)) as b:
        a.start_heartbeat(lambda: codec.encode_heartbeat(SuiteState.RUN), 0.02)
        time.sleep(0.3)
        a.stop_heartbeat()
        got = b.receive(timeout_s=0.1)
        # ~15 expected; a loaded 2-core machine may stretch the thread's sleeps
        assert 5 <= len(got) <= 17
        beats = [rx.decode(m, 0.0) for m in got]
        assert all(h is not None for h in beats[1:])  # consecutive counters: all accepted
        with pytest.raises(ConfigError):
            a.start_heartbeat(lambda: codec.encode_heartbeat(SuiteState.RUN), 0.0)


def test_receive_queue_overflow_keeps_the_newest(channel: str) -> None:
    with CanBus(_cfg(channel, rx_queue_size=5)) as a, CanBus(_cfg(channel)) as b:
        b.send([can.Message(arbitration_id=0x300, data=bytes([k]), is_extended_id=False)
                for k in range(20)])
        assert _wait(lambda: a.status().rx_frames == 20)
        got = a.receive()
        assert [m.data[0] for m in got] == [15, 16, 17, 18, 19]
        assert a.status().rx_overflow == 15


def test_burst_of_frames_is_received_in_order(channel: str) -> None:
    with CanBus(_cfg(channel)) as a, CanBus(_cfg(channel)) as b:
        for k in range(10):
            b.send([can.Message(arbitration_id=0x300, data=bytes([k, j]),
                                is_extended_id=False) for j in range(50)])
        got = a.receive(timeout_s=2.0, min_frames=500)
        assert [tuple(m.data) for m in got] == [(k, j) for k in range(10) for j in range(50)]
        assert a.status().rx_overflow == 0


def test_fd_frames_on_a_virtual_fd_bus(channel: str) -> None:
    tx = DrivelineCodec.from_yaml(default_map_path(), fd=True)
    rx = DrivelineCodec.from_yaml(default_map_path())
    with CanBus(_cfg(channel, fd=True)) as a, CanBus(_cfg(channel, fd=True)) as b:
        assert a.send(tx.encode_command(np.arange(8.0) * 10.0)).ok
        got = b.receive(timeout_s=1.0)
        assert len(got) == 1 and got[0].is_fd and len(got[0].data) == 20
        d = rx.decode(got[0], 0.0)
        assert isinstance(d, CommandFrame) and d.torque_nm == tuple(np.arange(8.0) * 10.0)
