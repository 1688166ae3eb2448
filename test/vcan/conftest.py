"""Fixtures of the real-SocketCAN suite. It runs where a vcan interface exists: on a Linux
host (``ip link add dev vcan0 type vcan && ip link set vcan0 up``) or inside the QEMU guest
of ``tools/vcan_qemu/run.sh`` (this machine's kernel has no CAN at all). Elsewhere every test
is skipped with the reason; the default ``pytest`` run ignores this folder (pytest.ini)."""

from __future__ import annotations

import os
import shutil
import threading
from collections.abc import Iterator

import pytest

from wheel_power_manager.io.can_bus import CanBus

from .vcan_env import socketcan_problem


@pytest.fixture(autouse=True)
def no_bus_left_open() -> Iterator[None]:
    yield
    leaked = CanBus.open_instances()
    for b in leaked:
        b.shutdown()
    assert not leaked, f"test left {len(leaked)} CAN bus(es) open"
    assert not [t for t in threading.enumerate() if t.name.startswith("wpm-can")]


@pytest.fixture(scope="session")
def vcan0() -> str:
    why = socketcan_problem("vcan0")
    if why:
        if os.environ.get("WPM_VCAN_REQUIRED"):  # the QEMU harness: a skip would hide a bug
            pytest.fail(f"WPM_VCAN_REQUIRED is set but: {why}")
        pytest.skip(why)
    return "vcan0"


@pytest.fixture(scope="session")
def scratch_vcan(vcan0: str) -> str:
    """The interface the destructive tests (down/up, delete, tiny queue) may break: vcan1
    when it exists (the QEMU harness makes one), else vcan0."""
    return "vcan1" if socketcan_problem("vcan1") is None else vcan0


@pytest.fixture
def net_admin() -> None:
    """Tests that reconfigure interfaces need root and iproute2."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        if os.environ.get("WPM_VCAN_REQUIRED"):
            pytest.fail("WPM_VCAN_REQUIRED is set but this is not root with iproute2")
        pytest.skip("needs root and iproute2 to reconfigure the vcan interface "
                    "(the QEMU harness runs as root)")
