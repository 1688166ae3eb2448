"""The output messages framed by compiled code (io/mcap_kernels, io/cdr_kernels,
io/bag_staged) against the Python path they replace: the number formats against Python's
``%``, the stamps against ``stamp_bytes``, whole recordings byte for byte, and every decline
(a bad torque, a NUL in a status, a closed bag, a record that differs from the check)."""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from replay_helpers import DB3, MCAP, TYPESTORE

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core.types import AllocationStatus
from wheel_power_manager.errors import BagError, InputError
from wheel_power_manager.io import bag_staged
from wheel_power_manager.io.bag_outputs import OutputRecorder
from wheel_power_manager.io.bag_replay import ReplayOptions, run_replay
from wheel_power_manager.io.bag_status import AllocationStatusCdr
from wheel_power_manager.io.bag_templates import efficiency_values, mobility_values, stamp_bytes
from wheel_power_manager.io.bag_writer import BagWriter, _by_channel
from wheel_power_manager.io.cdr_kernels import (
    put_bytes,
    put_f8,
    put_fixed,
    put_head,
    put_int,
    put_uint,
)
from wheel_power_manager.io.mcap_kernels import put_stamp
from wheel_power_manager.replay.engine import CycleRecord

VEHICLE = load_vehicle("man_10t_8x8")
RNG = np.random.default_rng(20261213)


def _fixed(x: float, d: int) -> str | None:
    buf = np.zeros(64, dtype=np.uint8)
    end = put_fixed(buf, 0, x, d)
    return None if end < 0 else buf[:end].tobytes().decode()


def test_fixed_point_numbers_are_pythons_digits() -> None:
    values = [0.0, -0.0, 0.05, 0.15, 0.25, 0.35, -0.25, 2.5, 1e-7, -1e-7, 0.00005, 0.00015,
              123456.78125, -98765.4321, 4.4e14, math.nan, math.inf, -math.inf]
    values += RNG.normal(0.0, 1e4, 20000).tolist() + RNG.uniform(-1.0, 1.0, 20000).tolist()
    # exact ties in binary (k / 2^m) are where rounding half to even shows
    values += (RNG.integers(-10**6, 10**6, 5000) / 2.0 ** RNG.integers(1, 12, 5000)).tolist()
    for d in (1, 4):
        for x in values:
            got = _fixed(x, d)
            if math.isfinite(x) and abs(x) * 10.0**d >= 2.0**52:  # (declined: out of range)
                assert got is None, (x, d, got)
            else:
                assert got == f"%.{d}f" % x, (x, d, got)


def test_fixed_point_declines_out_of_its_exact_range() -> None:
    assert _fixed(1e15, 1) is None and _fixed(-3e12, 4) is None
    assert _fixed(4e14, 1) == f"{4e14:.1f}"


def test_integers_are_str() -> None:
    buf = np.zeros(32, dtype=np.uint8)
    for k in [0, 7, -7, 10, 1234567890123, -(2**62), *RNG.integers(-10**9, 10**9, 500)]:
        end = put_int(buf, 0, int(k))
        assert buf[:end].tobytes().decode() == str(int(k))


def test_stamps_are_stamp_bytes() -> None:
    times = [0.0, -0.0, 1.5, -1.25, 1.7e9 + 0.9999999996, 1.7e9 + 0.5e-9, -1e-10, 2.0**31 - 1,
             math.nan, math.inf, -math.inf]
    times += (1.7e9 + RNG.uniform(0.0, 3600.0, 5000)).tolist() + RNG.normal(0, 1e3, 500).tolist()
    buf = np.zeros(16, dtype=np.uint8)
    for t in times:
        assert put_stamp(buf, 0, t) == 8
        assert buf[:8].tobytes() == stamp_bytes(t), t
    assert put_stamp(buf, 0, 2.0**31) < 0 and put_stamp(buf, 0, -(2.0**31) - 1.0) < 0
    with pytest.raises(struct.error):
        stamp_bytes(2.0**31)  # (where the Python path refuses too)


# --------------------------------------------------------------------------- recordings


@pytest.fixture(scope="module")
def cycles() -> list[CycleRecord]:
    """Every cycle of the whole committed drive (start-up, cruise, split-μ: saturated and
    other statuses), as the replay hands them to its recorder."""
    seen: list[CycleRecord] = []
    run_replay(ReplayOptions(bags=(str(DB3), str(MCAP)), plots=False, baselines=()),
               seen.append)
    assert len(seen) > 1000
    return seen


def _record(path: Path, cycles: list[CycleRecord], *, staging: bool,
            repeat: int = 1) -> OutputRecorder:
    """A recording of ``cycles`` in ``path``/bag (the same name: the same metadata)."""
    path.mkdir()
    with BagWriter(path / "bag", typestore=TYPESTORE) as w:
        rec = OutputRecorder(w, VEHICLE, "optimal")
        rec.staging = staging
        for k in range(repeat):
            for c in cycles:
                # (later passes shifted in time: one long recording of several chunks)
                rec.record(c if not k else _shifted(c, 100.0 * k))
    return rec


def _shifted(c: CycleRecord, dt: float) -> CycleRecord:
    out = dataclasses.replace(c.primary, t_s=c.primary.t_s + dt)
    return c._replace(t_s=c.t_s + dt, primary=out)


def test_staged_recording_is_the_python_paths(tmp_path: Path, cycles: list[CycleRecord]
                                              ) -> None:
    staged = _record(tmp_path / "staged", cycles, staging=True, repeat=3)
    plain = _record(tmp_path / "plain", cycles, staging=False, repeat=3)
    assert staged._staged is not None and staged._staged.active
    assert plain._staged is None
    got = (tmp_path / "staged" / "bag" / "bag.mcap").read_bytes()
    assert len(got) > 3 * 2**20  # several chunks, closed in the middle of a cycle's puts
    assert got == (tmp_path / "plain" / "bag" / "bag.mcap").read_bytes()
    assert ((tmp_path / "staged" / "bag" / "metadata.yaml").read_text()
            == (tmp_path / "plain" / "bag" / "metadata.yaml").read_text())


def test_a_record_that_differs_from_the_check_stops_staging(
        tmp_path: Path, cycles: list[CycleRecord], monkeypatch: pytest.MonkeyPatch) -> None:
    made: list[bag_staged.StagedOutputs] = []
    for_writer = bag_staged.StagedOutputs.for_writer

    def corrupt(*a: object, **k: object) -> bag_staged.StagedOutputs | None:
        s = for_writer(*a, **k)  # type: ignore[arg-type]
        assert s is not None
        s._heads = s._heads.copy()
        s._heads[-1] ^= 0xFF  # a wrong byte in the strategy's text: in every status
        made.append(s)
        return s

    monkeypatch.setattr(bag_staged.StagedOutputs, "for_writer", corrupt)
    _record(tmp_path / "bad", cycles[:50], staging=True)
    monkeypatch.undo()
    _record(tmp_path / "plain", cycles[:50], staging=False)
    assert made and not made[0].active
    assert ((tmp_path / "bad" / "bag" / "bag.mcap").read_bytes()
            == (tmp_path / "plain" / "bag" / "bag.mcap").read_bytes())


def test_declined_cycles_go_the_python_way(tmp_path: Path, cycles: list[CycleRecord]) -> None:
    """A NUL in the status message and an allocation of another type go through the Python
    path (same bytes); a non-finite torque raises as it does there; so does a closed bag."""
    odd = []
    for k, c in enumerate(cycles[:40]):
        out = c.primary
        if k % 3 == 1:
            out = dataclasses.replace(out, allocation=dataclasses.replace(
                out.allocation, message="a\x00b"))
        elif k % 3 == 2:
            out = dataclasses.replace(out, allocation=dataclasses.replace(
                out.allocation, torque_nm=out.allocation.torque_nm.astype(np.float32)))
        odd.append(c._replace(primary=out))
    staged = _record(tmp_path / "staged", odd, staging=True)
    _record(tmp_path / "plain", odd, staging=False)
    assert staged._staged is not None and staged._staged.active
    assert ((tmp_path / "staged" / "bag" / "bag.mcap").read_bytes()
            == (tmp_path / "plain" / "bag" / "bag.mcap").read_bytes())
    bad = cycles[10]
    torque = bad.primary.command.torque_nm.copy()
    torque[3] = math.nan
    nan_cycle = bad._replace(primary=dataclasses.replace(
        bad.primary, command=dataclasses.replace(bad.primary.command, torque_nm=torque)))
    with BagWriter(tmp_path / "nan" / "bag", typestore=TYPESTORE) as w:
        rec = OutputRecorder(w, VEHICLE, "optimal")
        for c in cycles[:10]:
            rec.record(c)
        assert rec._staged is not None and rec._staged.active
        with pytest.raises(InputError, match="non-finite torque"):
            rec.record(nan_cycle)
    with pytest.raises(BagError, match="not open"):
        rec.record(cycles[11])


def test_another_rosbags_release_writes_through_rosbags_the_same_bag(
        tmp_path: Path, cycles: list[CycleRecord], monkeypatch: pytest.MonkeyPatch) -> None:
    """Under a rosbags release other than the pinned one the writer stands aside (rosbags'
    own Writer.write, the recorder's Python path): the same bag, byte for byte."""
    from wheel_power_manager.io import rosbags_internals

    staged = _record(tmp_path / "staged", cycles[:300], staging=True)
    assert staged._staged is not None
    monkeypatch.setattr(rosbags_internals, "USABLE", False)
    plain = _record(tmp_path / "rosbags", cycles[:300], staging=True)
    assert plain._staged is None and plain.fast
    assert ((tmp_path / "staged" / "bag" / "bag.mcap").read_bytes()
            == (tmp_path / "rosbags" / "bag" / "bag.mcap").read_bytes())


# --------------------------------------------------------------------------- the pieces


def test_single_stores_are_the_bytes_little_endian() -> None:
    """put_uint's one-store sizes (2, 4, 8) and its byte loop (the others) against
    ``int.to_bytes``, at every alignment; the bytes around are left as they were."""
    values = [0, 1, 2**64 - 1, 0x0123456789ABCDEF, 2**63, *RNG.integers(0, 2**63, 200).tolist()]
    for size in range(1, 9):
        for p in range(8):
            for v in values:
                buf = np.full(24, 0xA5, dtype=np.uint8)
                assert put_uint(buf, p, np.uint64(v), size) == p + size
                want = (v % 2 ** (8 * size)).to_bytes(size, "little")
                assert buf[p:p + size].tobytes() == want, (v, size, p)
                assert (buf[:p] == 0xA5).all() and (buf[p + size:] == 0xA5).all()
    buf = np.zeros(16, dtype=np.uint8)
    for x in [0.0, -0.0, 1.5, -1e300, math.inf, math.nan, *RNG.normal(0, 1e3, 100).tolist()]:
        for p in (0, 3):
            assert put_f8(buf, p, x) == p + 8
            assert buf[p:p + 8].tobytes() == struct.pack("<d", x)


def test_template_parts_and_texts_are_copied_as_they_are() -> None:
    parts = [RNG.integers(0, 256, k).astype(np.uint8).tobytes() for k in (0, 1, 7, 300, 64)]
    heads = np.frombuffer(b"".join(parts), dtype=np.uint8)
    offsets = np.cumsum([0, *map(len, parts)], dtype=np.int64)
    for k, part in enumerate(parts):
        for p in (0, 1, 5):
            buf = np.full(400, 0x5A, dtype=np.uint8)
            assert put_head(buf, p, heads, offsets, k) == p + len(part)
            assert buf[p:p + len(part)].tobytes() == part
            assert (buf[:p] == 0x5A).all() and (buf[p + len(part):] == 0x5A).all()
            buf[:] = 0x5A
            assert put_bytes(buf, p, part) == p + len(part)
            assert buf[p:p + len(part)].tobytes() == part
            assert (buf[:p] == 0x5A).all() and (buf[p + len(part):] == 0x5A).all()


class _Shouting(str):
    """A status text that prints otherwise than it compares."""

    def __str__(self) -> str:
        return self.upper()


def test_allocation_status_parts_found_again_are_made_afresh(
        cycles: list[CycleRecord]) -> None:
    """AllocationStatusCdr.parts of a status and message seen before (found by them)
    against those a fresh encoder makes, saturated wheels and all; a status of another
    type that compares equal is not taken for the one seen."""
    def encoder() -> AllocationStatusCdr:
        return AllocationStatusCdr(VEHICLE.wheel_names, "optimal", True, lambda r: 1)

    seen = encoder()
    allocations = [c.primary.allocation for c in cycles[::7]]
    assert any(a.saturated.any() for a in allocations)
    # (other statuses and messages, the same ones again later)
    allocations += [dataclasses.replace(a, status=s, message=m) for a in allocations[:40]
                    for s in AllocationStatus for m in ("", "a reason")] * 2
    for a in allocations:
        first = seen.parts(a)
        again = seen.parts(a)  # (found by its status and message)
        assert first == again == encoder().parts(a)
        odd = dataclasses.replace(a, status=_Shouting(a.status.value))  # type: ignore[arg-type]
        assert seen.parts(odd) == encoder().parts(odd) != first


def test_staged_scalars_are_the_python_paths_values(tmp_path: Path,
                                                    cycles: list[CycleRecord]) -> None:
    """The scalars a status cycle hands the kernel (packed inline) are the Python path's:
    the estimate's, efficiency_values, mobility_values, the allocation's, the trip's."""
    with BagWriter(tmp_path / "bag", typestore=TYPESTORE) as w:
        rec = OutputRecorder(w, VEHICLE, "optimal")
        for c in cycles[:20]:
            rec.record(c)
        staged = rec._staged
        assert staged is not None and staged.active
        out = cycles[20].primary
        e, a = out.estimate, out.allocation
        parts = rec._alloc.parts(a)
        assert parts is not None
        trip = rec.trip.values()
        assert staged.status(out, round(out.t_s * 1e6) * 1000, parts, trip,
                             lambda: rec._fast_bytes(out, True))
        want = [out.t_s, e.t_s, e.speed_mps, e.speed_var, e.accel_mps2, e.accel_var,
                e.yaw_rate_radps, e.grade_rad,
                *efficiency_values(out.balance, out.consumption_per_km),
                *mobility_values(out.mobility), a.total_force_n, a.unallocated_force_n,
                a.yaw_moment_nm, a.unallocated_yaw_moment_nm, parts[4], a.slip_loss_w,
                a.driveline_loss_w, a.p_x, a.p_mu, *trip]
        assert staged._sc.tobytes() == struct.pack(f"<{len(want)}d", *want)
        # a value struct cannot pack: declined (nothing staged), as the Python path would
        pos = int(staged._q.state[0])
        bad = dataclasses.replace(out, consumption_per_km="1.5")  # type: ignore[arg-type]
        assert not staged.status(bad, 0, parts, trip, lambda: ())
        assert int(staged._q.state[0]) == pos


def test_a_channel_takes_bytes_like_data_and_refuses_a_closed_bag(tmp_path: Path) -> None:
    """A channel's put (its usual case inline): a memoryview or bytearray is written as
    its bytes, the same bag as bytes give; a closed bag raises."""
    msgs = [RNG.integers(0, 256, k).astype(np.uint8).tobytes() for k in (12, 400, 3000)]
    for name, kind in (("bytes", bytes), ("view", memoryview), ("array", bytearray)):
        with BagWriter(tmp_path / name / "bag", typestore=TYPESTORE) as w:
            w.add_topic("/x", "std_msgs/msg/String")
            put = w.channel("/x")
            for k, m in enumerate(msgs * 400):  # (over a chunk: one closes on the way)
                put(1_000_000_000 + k, kind(m))  # type: ignore[arg-type]
    first = (tmp_path / "bytes" / "bag" / "bag.mcap").read_bytes()
    assert len(first) > 2**20
    assert (tmp_path / "view" / "bag" / "bag.mcap").read_bytes() == first
    assert (tmp_path / "array" / "bag" / "bag.mcap").read_bytes() == first
    with pytest.raises(BagError, match="not open"):
        put(2_000_000_000, msgs[0])


def _by_channel_masks(cids: np.ndarray, ts: np.ndarray, offs: np.ndarray
                      ) -> list[tuple[int, bytes]]:
    """The message index as rosbags builds it: a channel at a time, in first-seen order."""
    seen = list(dict.fromkeys(cids.tolist()))
    return [(c, np.stack((ts[cids == c], offs[cids == c]), axis=1).astype("<u8").tobytes())
            for c in seen]


def test_a_chunks_message_index_is_rosbags_channel_by_channel() -> None:
    """close_mcap_chunk's grouping (a radix sort of uint16 channel ids, or masks for ids
    out of that range) against a channel at a time."""
    for n, top in ((1, 3), (5, 2), (9000, 29), (4000, 2**16 - 1), (300, 2**20)):
        cids = RNG.integers(1, top, n).astype(np.int64)
        ts = np.sort(RNG.integers(0, 2**62, n))
        offs = np.arange(n, dtype=np.int64) * 37
        got = [(c, p.tobytes()) for c, p in _by_channel(cids, ts, offs)]
        assert got == _by_channel_masks(cids, ts, offs)
    assert _by_channel(*(np.zeros(0, dtype=np.int64),) * 3) == []
