"""``--fast`` replay of the committed test bags (sqlite3 + MCAP, merged) through the real
pipeline: the output bag, determinism, what-if strategies, options, batch and CLI."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from replay_helpers import DB3, MCAP, TYPESTORE, decode_topic, read_all, topic_counts
from rosbags.rosbag2 import Reader

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.errors import ConfigError
from wheel_power_manager.io.bag_batch import run_batch
from wheel_power_manager.io.bag_outputs import OUTPUT_TOPICS
from wheel_power_manager.io.bag_reader import BagReader
from wheel_power_manager.io.bag_replay import ReplayOptions, ReplayRun, run_replay
from wheel_power_manager.replay.report import format_table, merge_reports

VEHICLE = load_vehicle("man_10t_8x8")
INPUT_TOPICS = ("/wheel_states", "/imu/data", "/odom", "/wheel_power/accel_demand")
#: 1.5 s of bag across the boundary between the two files (db3 ends at 8 s)
BASE = ReplayOptions(bags=(str(DB3), str(MCAP)), start_s=7.0, duration_s=1.5, plots=False)


@pytest.fixture(scope="module")
def merged_run(tmp_path_factory: pytest.TempPathFactory) -> ReplayRun:
    out = tmp_path_factory.mktemp("merged")
    return run_replay(dataclasses.replace(BASE, out_dir=str(out), plots=True))


def test_reader_merges_sqlite3_and_mcap_in_time_order() -> None:
    with BagReader([DB3, MCAP]) as r:
        assert set(r.topics) == set(INPUT_TOPICS)
        assert r.topics["/wheel_states"].count == 1600
        msgs = list(r.messages())
    times = [m.t_ns for m in msgs]
    assert times == sorted(times)
    assert len(msgs) == 2 * (800 + 400 + 160 + 80)
    sources = [m.source for m in msgs]
    # The db3 part comes first, then the MCAP part: the merge interleaves by time only.
    assert sources == sorted(sources)
    assert r.issues == []


def test_output_bag_has_inputs_and_every_output_topic(merged_run: ReplayRun) -> None:
    assert merged_run.out_bag is not None
    bag = Path(merged_run.out_bag)
    assert (bag / "metadata.yaml").is_file()
    counts = topic_counts(bag)
    for topic, _ in OUTPUT_TOPICS:
        assert counts.get(topic, 0) > 0, topic
    for topic in INPUT_TOPICS:
        assert counts[topic] > 0
    # 1.5 s at 100 Hz: one command per control cycle
    cycles = merged_run.report.cycles
    assert 140 <= cycles <= 151
    assert counts["/wheel_power/torque_commands"] == cycles
    with Reader(bag) as r:
        for c, _, raw in r.messages():
            TYPESTORE.deserialize_cdr(raw, c.msgtype)  # every message decodes
        assert {c.msgtype for c in r.connections} <= set(TYPESTORE.fielddefs)


def test_output_bag_is_readable_by_rclpy(merged_run: ReplayRun) -> None:
    """Any ROS 2 tool: the rclpy (C) deserializer reads the recorded commands back."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    assert merged_run.out_bag is not None
    bag = Path(merged_run.out_bag)
    with Reader(bag) as r:
        conns = [c for c in r.connections if c.topic in ("/wheel_power/torque_commands",
                                                          "/diagnostics")]
        n = 0
        for c, _, raw in r.messages(connections=conns):
            cls = Float64MultiArray if c.topic.endswith("commands") else DiagnosticArray
            msg = deserialize_message(raw, cls)
            if cls is Float64MultiArray:
                torque = np.asarray(msg.data)
                assert torque.shape == (8,)
                assert np.all(np.isfinite(torque))
                assert np.all(torque <= VEHICLE.max_torque_nm + 1e-6)
                assert np.all(torque >= VEHICLE.min_torque_nm - 1e-6)
                n += 1
            else:
                assert any("allocator" in s.name for s in msg.status)
        assert n > 100


def test_recorded_commands_drive_the_vehicle(merged_run: ReplayRun) -> None:
    """The bag holds a demand of 1.2 m/s² (db3 part, up to 6 s) then 0: at 7–8.5 s the
    suite commands cruise torque, left and right alike on this uniform surface (the vehicle
    is symmetric; front and rear differ with the axle loads)."""
    assert merged_run.out_bag is not None
    cmds = decode_topic(Path(merged_run.out_bag), "/wheel_power/torque_commands")
    torque = np.array([np.asarray(m.data) for _, m in cmds])
    late = torque[len(torque) // 2:]
    assert np.all(late.sum(axis=1) > 0.0)  # driving, against rolling resistance and drag
    mean = late.mean(axis=0)
    assert np.allclose(mean[0::2], mean[1::2], rtol=0.05)


def test_report_has_the_three_rows_and_files(merged_run: ReplayRun) -> None:
    rep = merged_run.report
    assert rep.demand_source == "recorded"
    assert set(rep.totals) == {"recorded", "optimal", "equal_torque"}
    for t in rep.totals.values():
        assert t.distance_km > 0.005
        assert 0.0 < t.running_gear_efficiency < 1.0
    table = format_table(rep)
    assert "recorded" in table and "optimal *" in table and "equal_torque" in table
    names = {Path(f).name for f in rep.files}
    assert {"summary.csv", "wheels.csv", "mobility_events.csv", "timeline.png",
            "energy.png"} <= names
    for f in rep.files:
        if f.endswith(".png"):
            assert Path(f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = (Path(rep.files[0]).parent / "cycles.csv").read_text().splitlines()
    assert len(lines) == rep.cycles + 1


def test_fast_replay_is_deterministic(tmp_path: Path) -> None:
    runs = []
    for k in range(2):
        opts = dataclasses.replace(BASE, duration_s=0.6, baselines=(),
                                   out_dir=str(tmp_path / f"r{k}"))
        runs.append(run_replay(opts))
    a, b = (Path(r.out_bag or "") for r in runs)
    assert read_all(a) == read_all(b)
    # byte for byte, index and metadata included
    assert (a / "bag.mcap").read_bytes() == (b / "bag.mcap").read_bytes()
    assert (a.parent / "report" / "cycles.csv").read_text() == \
        (b.parent / "report" / "cycles.csv").read_text()


def test_what_if_strategy_is_recorded_and_compared(tmp_path: Path) -> None:
    """Seconds 10–13 of the drive: ice under the left wheels while accelerating.  Recording
    the equal-torque baseline instead of the optimal split changes the commands and the
    allocation status in the bag; both runs judge both strategies on the same inputs."""
    base = dataclasses.replace(BASE, bags=(str(MCAP),), start_s=2.5, duration_s=1.0,
                               baselines=("equal_torque",))
    runs = {s: run_replay(dataclasses.replace(base, strategy=s, out_dir=str(tmp_path / s)))
            for s in ("optimal", "equal_torque")}
    torque = {}
    for s, r in runs.items():
        bag = Path(r.out_bag or "")
        torque[s] = np.array([np.asarray(m.data) for _, m in
                              decode_topic(bag, "/wheel_power/torque_commands")])
        status = [{kv.key: kv.value for kv in m.values}
                  for _, m in decode_topic(bag, "/wheel_power/allocation/status")]
        assert {st["strategy"] for st in status} == {s}
        kinds = {st["status"] for st in status}
        mine = "optimal" if s == "optimal" else "baseline"
        assert mine in kinds and kinds <= {mine, "saturated", "fallback"}
    assert torque["optimal"].shape == torque["equal_torque"].shape
    assert np.max(np.abs(torque["optimal"] - torque["equal_torque"])) > 100.0
    a, b = runs["optimal"].report, runs["equal_torque"].report
    assert a.totals["equal_torque"] == b.totals["equal_torque"]
    assert a.totals["optimal"] == b.totals["optimal"]
    assert a.totals["optimal"] != a.totals["equal_torque"]
    assert a.strategy == "optimal" and b.strategy == "equal_torque"


def test_open_loop_strategies_share_one_estimator() -> None:
    """Open loop, the recorded frames are all an estimator sees: the first pipeline's
    estimate is given to the others, and it is the one each would have made itself."""
    from wheel_power_manager.config import load_surfaces, terrain_from_dict
    from wheel_power_manager.pipeline import PipelineSettings
    from wheel_power_manager.replay.engine import CycleRecord, ReplayEngine, ReplaySettings
    from wheel_power_manager.replay.events import WheelSample

    terrain = terrain_from_dict({"surface": "concrete"}, load_surfaces(), VEHICLE.n_wheels)
    records: list[CycleRecord] = []
    engines = {}
    for strategy in ("optimal", "equal_torque"):
        settings = ReplaySettings(strategy=strategy, baselines=("equal_torque",),
                                  pipeline=PipelineSettings(closed_loop=False))
        eng = ReplayEngine(VEHICLE, terrain, settings, on_cycle=records.append)
        omega = 10.0 / np.asarray(VEHICLE.rolling_radius_m)
        for k in range(60):
            eng.push(WheelSample(t_s=0.01 * k, speed_radps=omega * (1.0 + 0.002 * k),
                                 torque_nm=np.full(VEHICLE.n_wheels, np.nan)))
        eng.finish()
        engines[strategy] = eng
    first, other = engines["optimal"].pipelines.values()
    assert first.estimator._t_last is not None and other.estimator._t_last is None
    a, b = records[:len(records) // 2], records[len(records) // 2:]
    assert len(a) == len(b) > 50
    for ra, rb in zip(a, b, strict=True):
        # each run's estimating pipeline is the other run's comparison pipeline
        assert ra.outputs["equal_torque"].estimate is ra.outputs["optimal"].estimate
        for name in ("optimal", "equal_torque"):
            np.testing.assert_array_equal(ra.outputs[name].command.torque_nm,
                                          rb.outputs[name].command.torque_nm)
            assert ra.outputs[name].estimate.speed_mps == rb.outputs[name].estimate.speed_mps


def test_start_duration_topics_and_remap(tmp_path: Path) -> None:
    opts = dataclasses.replace(
        BASE, bags=(str(DB3),), start_s=2.0, duration_s=0.5, baselines=(),
        topics=("/wheel_states", "/odom", "/wheel_power/accel_demand"),
        remap={"/odom": "/gnss/odom"}, out_dir=str(tmp_path / "o"))
    run = run_replay(opts)
    counts = topic_counts(Path(run.out_bag or ""))
    assert "/imu/data" not in counts
    assert counts["/gnss/odom"] == 10  # 20 Hz for 0.5 s, found by type under its new name
    assert counts["/wheel_states"] == 50
    with BagReader([DB3]) as r:
        t0 = r.start_ns
    times = [t for topic, t, _ in read_all(Path(run.out_bag or "")) if topic == "/wheel_states"]
    assert min(times) >= t0 + 2_000_000_000 and max(times) < t0 + 2_500_000_000
    assert any("no imu topic" in n for n in run.report.notes)


def test_loop_replays_twice_with_time_running_forward(tmp_path: Path) -> None:
    opts = dataclasses.replace(BASE, bags=(str(DB3),), start_s=1.0, duration_s=0.4,
                               baselines=(), loops=2, record_outputs=False,
                               out_dir=str(tmp_path / "l"))
    run = run_replay(opts)
    msgs = read_all(Path(run.out_bag or ""))
    wheel_times = [t for topic, t, _ in msgs if topic == "/wheel_states"]
    assert len(wheel_times) == 80
    assert wheel_times == sorted(wheel_times)
    assert 75 <= run.report.cycles <= 81
    assert not any("backwards" in n for n in run.report.notes)


def test_jobs_gives_one_merged_report(tmp_path: Path) -> None:
    opts = dataclasses.replace(BASE, start_s=1.0, duration_s=0.5, baselines=())
    merged, runs = run_batch(opts, jobs=2, out_dir=tmp_path / "batch")
    assert [r.report.name for r in runs] == ["drive_8x8_db3", "drive_8x8_mcap"]
    assert merged.cycles == sum(r.report.cycles for r in runs)
    dist = sum(r.report.totals["optimal"].distance_m for r in runs)
    assert merged.totals["optimal"].distance_m == pytest.approx(dist)
    again = merge_reports([r.report for r in runs], name=merged.name)
    assert dataclasses.replace(again, files=()) == dataclasses.replace(merged, files=())
    assert (tmp_path / "batch" / "summary.csv").is_file()
    for r in runs:
        assert r.out_bag is not None and (Path(r.out_bag) / "metadata.yaml").is_file()


def test_cli_prints_the_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from wheel_power_manager.cli import main

    out = tmp_path / "cli"
    argv = ["replay", str(DB3), "--fast", "--start", "3", "--duration", "0.5", "--baseline",
            "none", "--no-plots", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "optimal *" in printed and "g/km" in printed and "recorded" in printed
    assert (out / "bag" / "metadata.yaml").is_file()
    # a second run refuses to overwrite, with a clear message and no traceback
    assert main(argv) == 1
    assert "exists already" in capsys.readouterr().err


def test_same_traction_split_optimally_costs_less_than_the_recorded_driveline() -> None:
    """``--demand torques`` on the split-μ stretch: the optimal split delivers the traction
    the recorded standard driveline (LSD, ice under the left wheels) delivered, for less
    source energy — the paper's point, on a simulated recording."""
    opts = dataclasses.replace(BASE, bags=(str(MCAP),), start_s=2.2, duration_s=2.5,
                               baselines=(), demand="torques")
    rep = run_replay(opts).report
    opt, rec = rep.totals["optimal"], rep.totals["recorded"]
    assert rep.demand_source == "torques"
    assert opt.traction_j == pytest.approx(rec.traction_j, rel=0.02)
    assert opt.unmet_j < 0.01 * opt.traction_j
    assert opt.source_per_traction < 0.99 * rec.source_per_traction
    assert rep.saving_vs("recorded") > 0.01


def test_config_file_and_options(tmp_path: Path) -> None:
    import argparse

    from wheel_power_manager.cli.replay import add_arguments, build_options

    cfg = tmp_path / "replay.yaml"
    cfg.write_text("vehicle: man_10t_8x8\nterrain: {left: ice, right: concrete}\n"
                   "strategy: locked\nbaselines: [load_proportional]\nduration: 2.5\n"
                   "remap: {/odom: /gnss}\ninputs: {odom: /gnss}\n")
    p = argparse.ArgumentParser()
    add_arguments(p)
    opts = build_options(p.parse_args([str(DB3), "--config", str(cfg), "--remap",
                                       "/imu/data:=/imu", "--start", "1"]))
    assert opts.strategy == "locked" and opts.baselines == ("load_proportional",)
    assert opts.terrain == {"left": "ice", "right": "concrete"}
    assert opts.duration_s == 2.5 and opts.start_s == 1.0
    assert opts.remap == {"/odom": "/gnss", "/imu/data": "/imu"}
    opts = build_options(p.parse_args([str(DB3), "--config", str(cfg), "--strategy", "optimal",
                                       "--baseline", "none"]))
    assert opts.strategy == "optimal" and opts.baselines == ()  # options override the file
    cfg.write_text("stratgey: optimal\n")
    with pytest.raises(ConfigError, match="stratgey"):
        build_options(p.parse_args([str(DB3), "--config", str(cfg)]))
    with pytest.raises(ConfigError, match="unknown strategy"):
        build_options(p.parse_args([str(DB3), "--strategy", "fastest"]))


def test_progress_bar_draws_on_its_stream() -> None:
    import io

    from wheel_power_manager.replay.progress import ProgressBar

    buf = io.StringIO()
    bar = ProgressBar(10.0, label="drive", stream=buf, width=10)
    bar.update(5.0)
    bar.close()
    text = buf.getvalue()
    assert "drive [#####.....]  50%" in text and "10.0 s bag" in text
    assert text.endswith("\n")


def test_cli_jobs_prints_the_merged_table(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    from wheel_power_manager.cli import main

    out = tmp_path / "batch"
    assert main(["replay", str(DB3), str(MCAP), "--jobs", "1", "--start", "2", "--duration",
                 "0.3", "--baseline", "none", "--no-plots", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "replay of 2 bags (drive_8x8_db3, drive_8x8_mcap)" in printed
    assert (out / "summary.csv").is_file()
    assert (out / "drive_8x8_db3" / "bag" / "metadata.yaml").is_file()
    assert (out / "drive_8x8_mcap" / "report" / "summary.csv").is_file()
