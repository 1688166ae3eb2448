"""``wpm replay BAG... [options]``: replay rosbag2 recordings through the suite.

``--fast`` (default): in one process, as fast as possible, time from the bag, the same output
every run: a new bag with the inputs and every output topic, a report (table, CSV, PNG).
``--rate R``: publish the recorded inputs on real ROS topics with /clock at R × real time, so
a running suite (use_sim_time) processes them as live; its outputs are recorded.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..config import load_yaml
from ..errors import ConfigError, InputError

#: keys a --config YAML may set (the same names as the options, with underscores)
CONFIG_KEYS = {"vehicle", "terrain", "strategy", "baselines", "demand", "control_rate_hz",
               "topics", "remap", "inputs", "can_map", "storage", "status_rate_hz",
               "diagnostics_rate_hz", "ignore_unknown_joints", "start", "duration"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="+", metavar="BAG",
                   help="rosbag2 directories or .mcap/.db3 files (merged in time order)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--fast", action="store_true",
                      help="deterministic offline replay, as fast as possible (default)")
    mode.add_argument("--rate", type=float, metavar="R",
                      help="publish on ROS topics with /clock at R x real time")
    p.add_argument("--out", metavar="DIR", help="output directory (bag/ and report/); "
                   "default out/replay/<first bag name>")
    p.add_argument("--force", action="store_true", help="replace DIR/bag and DIR/report")
    p.add_argument("--config", metavar="YAML", help="replay settings file (keys: "
                   + ", ".join(sorted(CONFIG_KEYS)) + ")")
    p.add_argument("--vehicle", help="vehicle name or YAML (default man_10t_8x8)")
    p.add_argument("--surface", help="surface under every wheel (terrains.yaml name; "
                   "default concrete)")
    p.add_argument("--strategy", help="strategy whose commands are recorded: optimal, "
                   "equal_torque, load_proportional, locked")
    p.add_argument("--baseline", action="append", metavar="STRATEGY",
                   help="comparison strategy (repeatable; 'none' for none; default "
                   "equal_torque)")
    p.add_argument("--demand", choices=("auto", "recorded", "torques", "motion"),
                   help="the demand: the bag's demand topic (recorded), the measured wheel "
                   "torques' total force (torques: same traction, another split), or the "
                   "recorded motion; auto = recorded if the bag has a demand topic, else motion")
    p.add_argument("--start", type=float, metavar="S", help="skip the first S seconds")
    p.add_argument("--duration", type=float, metavar="S", help="replay only S seconds")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="read only these topics")
    p.add_argument("--remap", action="append", metavar="FROM:=TO", default=[],
                   help="rename a recorded topic (repeatable)")
    p.add_argument("--input", action="append", metavar="ROLE:=TOPIC", default=[],
                   help="which topic feeds an input: wheel_states, imu, odom, accel_demand, "
                   "wrench_demand, can (repeatable)")
    p.add_argument("--loop", nargs="?", type=int, const=0, metavar="N",
                   help="play the bags N times (--rate: no N = until Ctrl-C)")
    p.add_argument("--can-map", metavar="YAML", help="DBC signal map for can_msgs/Frame "
                   "topics (e.g. config/can/rav4_wheel_speeds_map.yaml)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), help="output bag storage "
                   "(default mcap)")
    p.add_argument("--control-rate-hz", type=float, help="control cycle rate (default 100)")
    p.add_argument("--delay", type=float, default=0.0, metavar="S",
                   help="--rate: wait S seconds after discovery before playing")
    p.add_argument("--jobs", type=int, metavar="N",
                   help="replay each BAG separately, N at a time, with one merged report")
    p.add_argument("--no-inputs", action="store_true", help="do not copy the inputs")
    p.add_argument("--no-plots", action="store_true", help="no PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _pairs(items: Sequence[str], what: str) -> dict[str, str]:
    out = {}
    for item in items:
        if ":=" not in item:
            raise InputError(f"{what} {item!r}: expected FROM:=TO")
        a, b = item.split(":=", 1)
        if not a or not b:
            raise InputError(f"{what} {item!r}: expected FROM:=TO")
        out[a] = b
    return out


def _config(path: str | None) -> Mapping[str, Any]:
    if not path:
        return {}
    data, source = load_yaml(path)
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(source, "<root>", "expected a mapping")
    unknown = set(data) - CONFIG_KEYS
    if unknown:
        raise ConfigError(source, sorted(unknown)[0], f"unknown key; known: "
                          f"{sorted(CONFIG_KEYS)}")
    return data


def build_options(args: argparse.Namespace) -> Any:
    from ..io.bag_replay import ReplayOptions, check_strategy

    cfg = _config(args.config)

    def pick(name: str, default: Any) -> Any:
        val = getattr(args, name, None)
        return val if val is not None else cfg.get(name, default)

    terrain = cfg.get("terrain", {"surface": "concrete"})
    if args.surface:
        terrain = {"surface": args.surface}
    baselines = args.baseline if args.baseline else cfg.get("baselines", ["equal_torque"])
    baselines = tuple(b for b in baselines if b != "none")
    strategy = check_strategy(pick("strategy", "optimal"))
    for b in baselines:
        check_strategy(b)
    remap = {**dict(cfg.get("remap", {})), **_pairs(args.remap, "--remap")}
    inputs = {**dict(cfg.get("inputs", {})), **_pairs(args.input, "--input")}
    out = args.out or str(Path("out") / "replay" / Path(args.bags[0]).name.split(".")[0])
    topics = args.topics if args.topics else cfg.get("topics")
    return ReplayOptions(
        bags=tuple(args.bags), out_dir=out, vehicle=pick("vehicle", "man_10t_8x8"),
        terrain=terrain, strategy=strategy, baselines=baselines,
        demand=pick("demand", "auto"), control_rate_hz=float(pick("control_rate_hz", 100.0)),
        start_s=float(args.start if args.start is not None else cfg.get("start", 0.0)),
        duration_s=(args.duration if args.duration is not None else cfg.get("duration")),
        topics=tuple(topics) if topics else None, remap=remap, inputs=inputs,
        can_map=pick("can_map", None), loops=max(args.loop or 1, 1),
        storage=pick("storage", "mcap"), record_inputs=not args.no_inputs,
        status_rate_hz=float(cfg.get("status_rate_hz", 50.0)),
        diagnostics_rate_hz=float(cfg.get("diagnostics_rate_hz", 2.0)),
        ignore_unknown_joints=bool(cfg.get("ignore_unknown_joints", False)),
        plots=not args.no_plots, progress=not args.no_progress and sys.stderr.isatty())


def _prepare_out(out: Path, force: bool) -> None:
    for sub in ("bag", "report"):
        target = out / sub
        if target.exists():
            if not force:
                raise InputError(f"{target} exists already; choose another --out or pass "
                                 "--force to replace it")
            shutil.rmtree(target)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    opts = build_options(args)
    if args.rate is not None:
        from ..io.rate_player import play

        if not args.rate > 0:
            raise InputError("--rate must be > 0")
        return play(opts, rate=args.rate, loop_forever=args.loop == 0, force=args.force,
                    delay_s=args.delay)
    if args.loop == 0:
        raise InputError("--fast needs a number of loops: --loop N")
    out = Path(opts.out_dir)
    if args.jobs is not None:
        from ..io.bag_batch import run_batch
        from ..replay.report import format_table

        if args.jobs < 1:
            raise InputError("--jobs must be >= 1")
        if args.force:
            for b in args.bags:
                _prepare_out(out / Path(b).name.split(".")[0], True)
            _prepare_out(out, True)
        merged, runs = run_batch(opts, jobs=args.jobs, out_dir=out)
        print(format_table(merged))
        for r in runs:
            print(f"{r.report.name}: output bag {r.out_bag}")
        return 1 if merged.stopped_early else 0
    _prepare_out(out, args.force)
    from ..io.bag_replay import run_replay
    from ..replay.report import format_table

    result = run_replay(replace(opts, out_dir=str(out)))
    print(format_table(result.report))
    if result.out_bag:
        print(f"output bag: {result.out_bag}")
    for f in result.report.files:
        print(f"report: {f}")
    if result.report.stopped_early:
        return 130 if "Ctrl-C" in result.report.stopped_early else 1
    return 0
