"""Faults that need a real kernel: a full transmit queue (ENOBUFS), the interface going down
and coming back, the interface deleted and re-created, another node sending our IDs."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import numpy as np
import pytest

from msg_adapters.can_codec import CommandFrame, DrivelineCodec
from wheel_power_manager.io.can_bus import BusState, CanBus, CanBusConfig

from .vcan_env import ip


def _wait(pred: Callable[[], bool], timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture
def restore(scratch_vcan: str) -> Iterator[str]:
    """Whatever a test does to the interface, it is a plain vcan that is up afterwards."""
    yield scratch_vcan
    with contextlib.suppress(RuntimeError):  # no qdisc to delete
        ip("tc", "qdisc", "del", "dev", scratch_vcan, "root")
    try:
        ip("link", "show", scratch_vcan)
    except RuntimeError:
        ip("link", "add", "dev", scratch_vcan, "type", "vcan")
    ip("link", "set", scratch_vcan, "down")
    ip("link", "set", scratch_vcan, "txqueuelen", "10")
    ip("link", "set", scratch_vcan, "up")


def test_foreign_sender_of_our_ids_detected(vcan0: str) -> None:
    codec = DrivelineCodec.from_yaml()
    other = DrivelineCodec.from_yaml()
    cfg = CanBusConfig(interface="socketcan", channel=vcan0)
    with CanBus(cfg, tx_ids=codec.command_ids) as ours, CanBus(cfg) as theirs:
        assert ours.send(codec.encode_command(np.zeros(8))).ok
        time.sleep(0.2)
        assert ours.status().foreign_tx_frames == 0
        assert theirs.send(other.encode_command(np.full(8, 50.0))).ok
        assert _wait(lambda: ours.status().foreign_tx_frames == 3)
        assert ours.status().foreign_tx_ids == codec.command_ids
        assert ours.status().level == 2


def test_transmit_queue_full_is_counted_and_survived(net_admin: None, restore: str) -> None:
    """txqueuelen 1 and a token bucket that lets ~100 frames/s through: a flood meets
    ENOBUFS (or python-can's "Transmit buffer full" once the socket buffer is full)."""
    chan = restore
    ip("link", "set", chan, "down")
    ip("link", "set", chan, "txqueuelen", "1")
    ip("link", "set", chan, "up")
    ip("tc", "qdisc", "replace", "dev", chan, "root", "tbf", "rate", "16kbit",
       "burst", "64", "limit", "64")
    codec = DrivelineCodec.from_yaml()
    rx_codec = DrivelineCodec.from_yaml()
    cfg = CanBusConfig(interface="socketcan", channel=chan, tx_budget_s=0.002)
    with CanBus(cfg, tx_ids=codec.command_ids) as bus, \
            CanBus(CanBusConfig(interface="socketcan", channel=chan)) as rx:
        failed = 0
        for k in range(300):  # 300 cycles × 3 frames, far beyond the bucket
            report = bus.send(codec.encode_command(np.full(8, float(k))))
            failed += report.failed
            assert len(bus.pending) <= 3  # only the newest frame per ID is kept
        st = bus.status()
        assert failed > 0 and st.tx_buffer_full > 0 and st.tx_retries > 0
        assert st.tx_superseded > 0
        assert st.state is BusState.ACTIVE  # a full queue is not a dead bus
        ip("tc", "qdisc", "del", "dev", chan, "root")
        ip("link", "set", chan, "txqueuelen", "10")
        time.sleep(0.2)
        assert _wait(lambda: bus.send(codec.encode_command(np.full(8, 999.0))).ok)
        assert not bus.pending and bus.status().level == 0
        # The backlog the token bucket held drains first; in the emulated guest that can take
        # seconds, so read until every ID's newest frame has come (bounded), then drain a
        # little more so a late stale frame would still be caught.
        newest = dict.fromkeys(codec.command_ids, 999.0)
        got: list[can.Message] = []
        last: dict[int, float] = {}
        deadline = time.monotonic() + 20.0
        while last != newest and time.monotonic() < deadline:
            batch = rx.receive(timeout_s=0.5, min_frames=1)
            got += batch
            last.update({m.arbitration_id: _torque_a(codec, m) for m in batch})
        tail = rx.receive(timeout_s=0.5)
        got += tail
        last.update({m.arbitration_id: _torque_a(codec, m) for m in tail})
        # the last frame through on every ID is the newest command (the receiver's E2E check
        # may reject the first of them: the counter jumped over the dropped frames)
        assert last == dict.fromkeys(codec.command_ids, 999.0)
        accepted = [d for d in (rx_codec.decode(m, 0.0) for m in got)
                    if isinstance(d, CommandFrame)]
        assert accepted and rx_codec.rx_rejected >= 0
        print(f"queue full: {failed} failed sends, {st.tx_buffer_full} full, "
              f"{st.tx_retries} retries, {st.tx_superseded} superseded; last error "
              f"{st.last_error!r}")


def _torque_a(codec: DrivelineCodec, msg: can.Message) -> float:
    """TORQUE_A of a command frame, decoded without the E2E check."""
    m: Any = codec.map.db.get_message_by_frame_id(msg.arbitration_id)
    return float(m.decode(bytes(msg.data), decode_choices=False)["TORQUE_A"])


def test_interface_down_and_back(net_admin: None, restore: str) -> None:
    chan = restore
    frame = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    cfg = CanBusConfig(interface="socketcan", channel=chan, reopen_backoff_s=0.05,
                       reopen_backoff_max_s=0.2)
    with CanBus(cfg) as bus, CanBus(CanBusConfig(interface="socketcan", channel=chan)) as rx:
        assert bus.send([frame]).ok
        ip("link", "set", chan, "down")
        assert _wait(lambda: not bus.send([frame]).ok)
        st = bus.status()
        assert st.state is BusState.DOWN and st.level == 2
        assert "down" in st.last_error.lower()
        ip("link", "set", chan, "up")
        assert _wait(lambda: bus.send([frame]).ok)
        st = bus.status()
        assert st.state is BusState.ACTIVE and st.recoveries >= 1
        rx.receive(timeout_s=0.2)
        assert bus.send([frame]).ok
        assert len(rx.receive(timeout_s=2.0)) >= 1  # frames flow again


def test_interface_deleted_and_recreated_is_reopened(net_admin: None, restore: str) -> None:
    chan = restore
    frame = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    cfg = CanBusConfig(interface="socketcan", channel=chan, reopen_backoff_s=0.05,
                       reopen_backoff_max_s=0.2)
    with CanBus(cfg) as bus:
        assert bus.send([frame]).ok
        ip("link", "del", "dev", chan)
        assert _wait(lambda: not bus.send([frame]).ok)
        assert bus.status().state is BusState.DOWN
        assert _wait(lambda: bus.status().reopen_failures >= 1)  # no such device yet
        ip("link", "add", "dev", chan, "type", "vcan")
        ip("link", "set", chan, "up")
        assert _wait(lambda: bus.status().reopen_count >= 1)
        assert _wait(lambda: bus.send([frame]).ok)
        assert bus.status().state is BusState.ACTIVE
