"""Shared test fixtures.  Paths to the real reference data in ../shared/data."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _shared_data() -> Path:
    env = os.environ.get("WPM_SHARED_DATA")
    if env:
        return Path(env)
    return REPO.parent / "shared" / "data"


SHARED_DATA = _shared_data()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.fail(f"reference data not found at {SHARED_DATA} (set WPM_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture
def no_bus_left_open() -> Iterator[None]:
    """A test that leaves a CAN bus (or its threads) behind fails.  CAN test modules apply it
    to every test with ``pytestmark = pytest.mark.usefixtures("no_bus_left_open")``."""
    from wheel_power_manager.io.can_bus import CanBus  # only CAN tests pay for python-can

    yield
    leaked = CanBus.open_instances()
    for b in leaked:
        b.shutdown()
    assert not leaked, f"test left {len(leaked)} CAN bus(es) open"
    assert not [t for t in threading.enumerate()
                if t.name.startswith(("wpm-can", "wpm-drive-sim"))]
