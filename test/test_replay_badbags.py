"""Bad bags: truncated and corrupted files, unknown types, missing topics, time going
backwards, duplicate stamps, a replay stopped half-way.  Each gives a clear message, goes on
where that makes sense, and leaves an intact output bag (index + metadata.yaml)."""

from __future__ import annotations

import dataclasses
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from replay_helpers import DB3, MCAP, REPO, copy_bag, storage_file, topic_counts
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from wheel_power_manager.errors import BagError
from wheel_power_manager.io import bag_inputs
from wheel_power_manager.io.bag_reader import BagReader
from wheel_power_manager.io.bag_replay import ReplayOptions, ReplayRun, run_replay

SHORT = ReplayOptions(bags=(), duration_s=0.5, baselines=(), plots=False)


def replay(tmp: Path, bags: list[Path], **kw: Any) -> ReplayRun:
    opts = dataclasses.replace(SHORT, bags=tuple(str(b) for b in bags),
                               out_dir=str(tmp / "out"), **kw)
    return run_replay(opts)


def assert_intact(run: ReplayRun) -> dict[str, int]:
    """The output bag opens with rosbags (index and metadata written) and decodes."""
    assert run.out_bag is not None
    bag = Path(run.out_bag)
    assert (bag / "metadata.yaml").is_file()
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as r:
        for c in r.connections:  # what a ROS 2 tool does with a type it does not know
            if c.msgtype not in store.fielddefs:
                store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        n = 0
        for c, _, raw in r.messages():
            store.deserialize_cdr(raw, c.msgtype)
            n += 1
        assert n == r.message_count > 0
    return topic_counts(bag)


@pytest.fixture(scope="module")
def two_chunk_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The whole 16 s drive in one MCAP file: 1.4 MB, two 1 MiB chunks."""
    return copy_bag([DB3, MCAP], tmp_path_factory.mktemp("big") / "drive")


def test_truncated_mcap_is_read_up_to_the_cut(tmp_path: Path, two_chunk_mcap: Path) -> None:
    data = storage_file(two_chunk_mcap).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])  # a recorder killed mid-write
    with BagReader([cut]) as r:
        assert [i.kind for i in r.issues] == ["truncated"]
        assert "recovered" in r.issues[0].message and "runs past the end" in r.issues[0].message
        n = sum(1 for _ in r.messages())
    assert 1000 < n < 2880  # the first chunk (about 12 s of 16) survives
    run = replay(tmp_path, [cut], start_s=7.0)
    assert run.report.cycles > 40
    assert any("rosbags cannot open it" in n for n in run.report.notes)
    assert_intact(run)


def test_truncated_sqlite3_gives_a_clear_error(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "cut_db3"
    shutil.copytree(DB3, bag)
    f = storage_file(bag)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagError, match="damaged or truncated") as err:
        replay(tmp_path, [bag])
    assert str(bag) in str(err.value)
    from wheel_power_manager.cli import main

    assert main(["replay", str(bag), "--out", str(tmp_path / "cli")]) == 1
    err_text = capsys.readouterr().err
    assert "cannot read bag" in err_text and "Traceback" not in err_text


def test_corrupted_chunk_is_skipped_and_the_rest_replayed(tmp_path: Path,
                                                           two_chunk_mcap: Path) -> None:
    bag = tmp_path / "corrupt"
    shutil.copytree(two_chunk_mcap, bag)
    f = storage_file(bag)
    b = bytearray(f.read_bytes())
    b[300_000:302_000] = b"\xff" * 2000  # inside the first chunk
    f.write_bytes(bytes(b))
    run = replay(tmp_path, [bag], start_s=12.0, duration_s=2.0)
    kinds = " ".join(run.report.notes)
    assert "read error" in kinds and "chunk at byte" in kinds and "skipped" in kinds
    assert run.report.cycles > 60  # the second chunk (seconds ~12.7-16) is replayed
    assert_intact(run)


def test_corrupted_message_bytes_are_dropped_and_counted(tmp_path: Path) -> None:
    def damage(topic: str, t_ns: int, data: bytes) -> bytes:
        if topic == "/wheel_states" and (t_ns // 10_000_000) % 10 == 3:
            return data[:12] + b"\xee" * 40 + data[52:]  # the joint names' lengths
        return data

    bag = copy_bag([DB3], tmp_path / "damaged", raw_edit=damage)
    run = replay(tmp_path, [bag], start_s=1.0, duration_s=1.0)
    lines = [n for n in run.report.notes if n.startswith("/wheel_states:")]
    assert len(lines) >= 1 and "dropped" in lines[0]
    dropped = sum(int(n.split(": ")[1].split()[0]) for n in lines)
    assert dropped == 10  # one message in ten over 1 s at 100 Hz
    assert run.report.cycles > 90
    assert run.report.totals["optimal"].safe_state_cycles == 0  # a 10 ms gap is not stale
    counts = assert_intact(run)  # what could not be decoded is not copied
    assert counts["/wheel_states"] == 100 - sum(
        int(n.split(": ")[1].split()[0]) for n in lines if "deserialized" in n)


GIZMO_DEF = "float64 x\nstring label\n"


def _gizmo(w: Any, *, with_definition: bool) -> None:
    rihs = "RIHS01_" + "0" * 64
    if with_definition:
        own = get_typestore(Stores.ROS2_JAZZY)  # the recorder's own store, not the test's
        own.register(get_types_from_msg(GIZMO_DEF, "acme_msgs/msg/Gizmo"))
        raw = own.serialize_cdr(own.types["acme_msgs/msg/Gizmo"](x=1.0, label="abc"),
                                "acme_msgs/msg/Gizmo")
        w.add_topic("/gizmo", "acme_msgs/msg/Gizmo", msgdef=GIZMO_DEF, rihs01=rihs)
        w.write_raw("/gizmo", 1_765_000_000_500_000_000, bytes(raw))
    else:
        w.add_topic("/gizmo", "acme_msgs/msg/Gizmo", msgdef="", rihs01=rihs)
        w.write_raw("/gizmo", 1_765_000_000_500_000_000, b"\x00\x01\x00\x00junk")


def test_unknown_message_type_is_skipped(tmp_path: Path) -> None:
    bag = copy_bag([DB3], tmp_path / "unknown",
                   extra=lambda w: _gizmo(w, with_definition=False))
    run = replay(tmp_path, [bag], start_s=0.2)
    note = next(n for n in run.report.notes if "acme_msgs/msg/Gizmo" in n)
    assert "unknown message type" in note and "topic skipped" in note
    counts = assert_intact(run)
    assert "/gizmo" not in counts and counts["/wheel_states"] == 50


def test_type_defined_in_the_bag_is_registered_and_copied(tmp_path: Path) -> None:
    bag = copy_bag([DB3], tmp_path / "custom", extra=lambda w: _gizmo(w, with_definition=True))
    with BagReader([bag]) as r:
        assert r.topics["/gizmo"].decodable
        gizmo = next(r.deserialize(m) for m in r.messages() if m.topic == "/gizmo")
    assert gizmo.x == 1.0 and gizmo.label == "abc"
    run = replay(tmp_path, [bag], start_s=0.2)
    counts = assert_intact(run)
    assert counts["/gizmo"] == 1
    with Reader(Path(run.out_bag or "")) as r:
        conn = next(c for c in r.connections if c.topic == "/gizmo")
        assert "string label" in conn.msgdef.data  # the definition travels with the bag


def test_missing_wheel_topic_is_a_clear_error(tmp_path: Path) -> None:
    bag = copy_bag([DB3], tmp_path / "imu_only", topics=["/imu/data", "/odom"])
    with pytest.raises(BagError, match="no wheel speed input") as err:
        replay(tmp_path, [bag])
    assert "/imu/data (sensor_msgs/msg/Imu)" in str(err.value)


def test_missing_optional_topics_go_on_with_notes(tmp_path: Path) -> None:
    run = replay(tmp_path, [DB3], start_s=1.0, topics=("/wheel_states", "/no/such/topic"))
    notes = " | ".join(run.report.notes)
    assert "/no/such/topic" in notes and "not in any bag" in notes
    assert "no imu topic" in notes and "no odom topic" in notes
    assert run.report.demand_source == "torques"  # no demand topic: the measured torques
    assert run.report.cycles > 40
    assert_intact(run)


def _edit_stamps(shift: Any) -> Any:
    def edit(topic: str, t_ns: int, msg: Any) -> Any:
        if topic != "/wheel_states":
            return msg
        k = round((t_ns - 1_765_000_000_000_000_000) / 1e7)
        new = shift(k, msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        if new is not None:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(new, 10**9)
        return msg
    return edit


def test_time_going_backwards_is_dropped_and_reported(tmp_path: Path) -> None:
    bag = copy_bag([DB3], tmp_path / "back", edit=_edit_stamps(
        lambda k, ns: ns - 500_000_000 if 300 <= k < 311 else None))
    run = replay(tmp_path, [bag], start_s=2.8)
    line = next(n for n in run.report.notes if "going backwards" in n)
    assert line.startswith("/wheel_states: 11 message(s) dropped")
    assert run.report.cycles > 40
    assert_intact(run)


def test_duplicate_stamps_are_dropped_and_reported(tmp_path: Path) -> None:
    bag = copy_bag([DB3], tmp_path / "dup", edit=_edit_stamps(
        lambda k, ns: ns - 10_000_000 if k in (301, 303, 305, 307, 309) else None))
    run = replay(tmp_path, [bag], start_s=2.8)
    line = next(n for n in run.report.notes if "duplicate" in n)
    assert line.startswith("/wheel_states: 5 message(s) dropped")
    assert_intact(run)


def test_an_error_half_way_keeps_what_was_written(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    original = bag_inputs.InputRouter.decode_parsed
    calls = {"n": 0}

    def failing(self: Any, msg: Any, fast: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 60:
            raise BagError("disk on fire")
        return original(self, msg, fast)

    # the replay decodes each message with decode_parsed (parsed ahead in batches)
    monkeypatch.setattr(bag_inputs.InputRouter, "decode_parsed", failing)
    run = replay(tmp_path, [DB3], start_s=1.0, duration_s=2.0)
    assert run.report.stopped_early == "disk on fire"
    counts = assert_intact(run)
    inputs = ("/wheel_states", "/imu/data", "/odom", "/wheel_power/accel_demand")
    assert sum(counts.get(t, 0) for t in inputs) == 59  # every input before the failure
    assert 0 < counts["/wheel_power/torque_commands"] == run.report.cycles < 40
    assert (Path(run.out_bag or "").parent / "report" / "summary.csv").is_file()


def test_ctrl_c_closes_the_output_bag(tmp_path: Path) -> None:
    out = tmp_path / "int"
    proc = subprocess.Popen([sys.executable, "-m", "wheel_power_manager.cli", "replay",
                             str(DB3), str(MCAP), "--baseline", "none", "--no-plots",
                             # long enough that the signal lands mid-run however fast it is
                             "--loop", "200", "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "bag").exists():
        time.sleep(0.1)
    time.sleep(1.5)  # some cycles replayed
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "STOPPED EARLY: interrupted" in stdout
    with Reader(out / "bag") as r:
        assert r.message_count > 0
        assert {c.topic for c in r.connections} >= {"/wheel_states",
                                                     "/wheel_power/torque_commands"}


def test_directory_without_metadata_is_read_through_its_file(tmp_path: Path) -> None:
    bag = tmp_path / "no_meta"
    shutil.copytree(MCAP, bag)
    (bag / "metadata.yaml").unlink()
    with BagReader([bag]) as r:
        assert [i.kind for i in r.issues] == ["no_metadata"]
        assert r.topics["/wheel_states"].count == 800
    with BagReader([storage_file(MCAP)]) as r:  # a bare storage file works too
        assert r.issues == [] and r.topics["/wheel_states"].count == 800


def test_killed_replay_leaves_a_readable_output(tmp_path: Path) -> None:
    """SIGKILL (no finally runs): the MCAP output keeps every finished 1 MiB chunk, and the
    replay's own reader recovers them from the file without a footer."""
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "wheel_power_manager.cli", "replay",
                             str(DB3), str(MCAP), "--baseline", "none", "--no-plots",
                             # long enough that the signal lands mid-run however fast it is
                             "--loop", "200", "--out", str(out)], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    mcap = out / "bag" / "bag.mcap"
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            if mcap.exists() and mcap.stat().st_size > 1_200_000:  # a chunk is on disk
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the replay finished before it could be killed"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    with BagReader([out / "bag"]) as r:
        kinds = [i.kind for i in r.issues]
        assert kinds == ["no_metadata", "truncated"]
        assert r.topics["/wheel_power/torque_commands"].count > 50
        assert r.topics["/wheel_states"].count > 50
