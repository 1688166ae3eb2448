"""Fixtures of the real-SocketCAN suite. It runs where a vcan interface exists: on a Linux
host (``ip link add dev vcan0 type vcan && ip link set vcan0 up``) or inside the QEMU guest
of ``tools/vcan_qemu/run.sh`` (this machine's kernel has no CAN at all). Elsewhere every test
is skipped with the reason; the default ``pytest`` run ignores this folder (pytest.ini)."""

from __future__ import annotations

import os
import shutil

import pytest

from .vcan_env import socketcan_problem


@pytest.fixture(autouse=True)
def _no_bus_left_open(no_bus_left_open: None) -> None:
    """Every vcan test checks for leaked buses (the fixture is in test/conftest.py)."""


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
