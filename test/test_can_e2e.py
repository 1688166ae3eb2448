"""E2E protection: the CRC against its published check value, error detection, counters."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msg_adapters.e2e import (
    E2EReceiver,
    E2ESender,
    E2EStatus,
    crc8_j1850,
    frame_crc,
    protect,
    read_counter,
)


def _bitwise_crc8(data: bytes) -> int:
    """Straight from the definition (poly 0x1D, init 0xFF, xor-out 0xFF), to check the table."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc8_sae_j1850_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    # AUTOSAR SWS CRC library examples for CRC8 (SAE J1850)
    assert crc8_j1850(bytes([0x00, 0x00, 0x00, 0x00])) == 0x59
    assert crc8_j1850(bytes([0xF2, 0x01, 0x83])) == 0x37
    assert crc8_j1850(bytes([0x0F, 0xAA, 0x00, 0x55])) == 0x79
    assert crc8_j1850(bytes([0xFF, 0xFF, 0xFF, 0xFF])) == 0x74


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.binary(min_size=0, max_size=64))
def test_table_matches_definition(data: bytes) -> None:
    assert crc8_j1850(data) == _bitwise_crc8(data)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.binary(min_size=8, max_size=8), st.integers(0, 63), st.integers(1, 8))
def test_every_burst_up_to_8_bits_is_detected(payload: bytes, start: int, length: int) -> None:
    good = protect(0x100, payload, 5)
    bits = int.from_bytes(good, "little")
    length = min(length, 64 - start)
    burst = (1 << (length - 1)) | 1  # first and last bit of the burst flipped
    bad = (bits ^ (burst << start)).to_bytes(8, "little")
    assert bad != good
    rx = E2EReceiver(0x100, 8)
    assert rx.check(bad, 0.0) is E2EStatus.BAD_CRC


def test_data_id_is_part_of_the_crc() -> None:
    data = protect(0x100, bytes(8), 3)
    assert E2EReceiver(0x100, 8).check(data, 0.0) is E2EStatus.INITIAL
    assert E2EReceiver(0x101, 8).check(data, 0.0) is E2EStatus.BAD_CRC
    assert data[0] == frame_crc(0x100, data) and read_counter(data) == 3


def test_counter_sequence_rules() -> None:
    tx = E2ESender(0x200)
    rx = E2EReceiver(0x200, 8, max_delta_counter=3, timeout_s=0.1)
    frames = [tx.protect(bytes(8)) for _ in range(40)]
    assert rx.check(frames[0], 0.00) is E2EStatus.INITIAL
    assert rx.check(frames[1], 0.01) is E2EStatus.OK
    assert rx.check(frames[1], 0.02) is E2EStatus.REPEATED
    assert rx.check(frames[3], 0.03) is E2EStatus.OK_SOME_LOST
    assert rx.counters.lost_frames == 1
    assert rx.check(frames[2], 0.04) is E2EStatus.STALE  # an older frame, replayed
    assert rx.check(frames[4], 0.05) is E2EStatus.OK  # the reference was kept
    assert rx.check(frames[11], 0.06) is E2EStatus.WRONG_SEQUENCE  # jump of 7
    assert rx.check(frames[12], 0.07) is E2EStatus.OK
    # wrap-around 15 → 0 is a step of 1
    for k in range(13, 17):
        assert rx.check(frames[k], 0.07 + 0.001 * k).accepted
    assert read_counter(frames[15]) == 15 and read_counter(frames[16]) == 0
    # after a timeout the next good frame starts a new sequence
    assert rx.timed_out(0.5)
    assert rx.check(frames[30], 0.5) is E2EStatus.INITIAL
    assert rx.check(frames[30][:7], 0.51) is E2EStatus.BAD_LENGTH
    by = rx.counters.by_status
    assert by[E2EStatus.REPEATED] == 1 and by[E2EStatus.STALE] == 1
    assert by[E2EStatus.WRONG_SEQUENCE] == 1
    assert rx.counters.rejected == 4


def test_receiver_arguments_checked() -> None:
    with pytest.raises(ValueError):
        E2EReceiver(1, 8, max_delta_counter=0)
    with pytest.raises(ValueError):
        protect(1, b"\x00", 0)
