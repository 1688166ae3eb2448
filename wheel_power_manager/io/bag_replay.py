"""``--fast`` replay: bags → adapters → the vehicle's pipeline → a new bag and a report.

One process, time from the bag, no ROS graph: the same bags and options give the same
output every run.  Whatever happens half-way (a damaged bag, Ctrl-C, a full disk), the output
bag is closed with its index and metadata, and the report covers what was replayed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..allocation import AllocatorSettings
from ..config import load_surfaces, load_vehicle, terrain_from_dict
from ..core.terrain import TerrainSpec
from ..core.vehicle import VehicleParams
from ..errors import BagError, ConfigError, InputError, WpmError
from ..pipeline import PipelineSettings
from ..replay.engine import CycleRecord, ReplayEngine, ReplaySettings
from ..replay.progress import ProgressBar
from ..replay.report import (
    CycleLog,
    ReplayReport,
    report_from_engine,
    write_plots,
    write_summary_csv,
)
from .bag_inputs import InputRouter
from .bag_outputs import OutputRecorder
from .bag_reader import BagMessage, BagReader
from .bag_writer import BagWriter, ChannelWriter


@dataclass(frozen=True)
class ReplayOptions:
    """Everything one replay run needs (the CLI and the batch runner build these)."""

    bags: tuple[str, ...]
    out_dir: str | None = None
    vehicle: str = "man_10t_8x8"
    #: a scenario-style terrain block: {"surface": "concrete"}, {"left":..., "right":...}
    terrain: Mapping[str, Any] = field(default_factory=lambda: {"surface": "concrete"})
    strategy: str = "optimal"
    baselines: tuple[str, ...] = ("equal_torque",)
    demand: str = "auto"
    control_rate_hz: float = 100.0
    start_s: float = 0.0
    duration_s: float | None = None
    topics: tuple[str, ...] | None = None
    remap: Mapping[str, str] = field(default_factory=dict)
    #: input role → topic (wheel_states, imu, odom, accel_demand, wrench_demand, can)
    inputs: Mapping[str, str] = field(default_factory=dict)
    can_map: str | None = None
    #: number of passes over the bags (time keeps running forward between passes)
    loops: int = 1
    storage: str = "mcap"
    record_inputs: bool = True
    record_outputs: bool = True
    status_rate_hz: float = 50.0
    diagnostics_rate_hz: float = 2.0
    ignore_unknown_joints: bool = False
    plots: bool = True
    progress: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        if self.loops < 1:
            raise InputError(f"--fast needs a finite number of loops (>= 1), got {self.loops}")
        if self.start_s < 0 or (self.duration_s is not None and not self.duration_s > 0):
            raise InputError("--start must be >= 0 and --duration > 0")


@dataclass(frozen=True)
class ReplayRun:
    report: ReplayReport
    out_bag: str | None
    #: topic → messages written to the output bag
    written: Mapping[str, int]


#: OSQP's per-solve wall-clock limit on the vehicle (2 ms) makes a solve's result depend on
#: the CPU load; offline the iteration limit alone bounds a solve, so runs repeat exactly.
OFFLINE_OSQP_TIME_LIMIT_S = 1000.0


def deterministic_allocator_settings() -> AllocatorSettings:
    return AllocatorSettings(osqp_time_limit_s=OFFLINE_OSQP_TIME_LIMIT_S)


def load_context(opts: ReplayOptions) -> tuple[VehicleParams, TerrainSpec, Any]:
    vehicle = load_vehicle(opts.vehicle)
    terrain = terrain_from_dict(dict(opts.terrain), load_surfaces(), vehicle.n_wheels,
                                source="replay options")
    can_map = None
    if opts.can_map:
        from msg_adapters.can_map import load_can_map

        can_map = load_can_map(opts.can_map)
    return vehicle, terrain, can_map


def run_replay(opts: ReplayOptions,
               observer: Callable[[CycleRecord], None] | None = None) -> ReplayRun:
    """Replay ``opts.bags`` (merged in time order) once, or ``opts.loops`` times;
    ``observer`` sees every cycle (benchmarks, tools)."""
    vehicle, terrain, can_map = load_context(opts)
    name = opts.name or ", ".join(Path(b).name for b in opts.bags)
    out = Path(opts.out_dir) if opts.out_dir else None
    if out is not None and (out / "bag").exists():
        raise BagError(f"{out / 'bag'} exists already; choose another --out or remove it")
    with BagReader(opts.bags, topics=opts.topics, remap=opts.remap) as reader:
        router = InputRouter(vehicle, reader.topics, deserialize=reader.deserialize,
                             overrides=opts.inputs, can_map=can_map,
                             ignore_unknown_joints=opts.ignore_unknown_joints)
        demand = opts.demand
        if demand == "auto":
            demand = ("recorded" if router.has_demand
                      else "torques" if _has_measured_torques(reader, router) else "motion")
        elif demand == "recorded" and not router.has_demand:
            raise BagError("--demand recorded: the bags have no AccelStamped/WrenchStamped "
                           "demand topic")
        elif demand == "torques" and "wheel_states" not in router.roles \
                and router.can_map is None:
            raise BagError("--demand torques: no measured wheel torques in the bags")
        settings = ReplaySettings(
            strategy=opts.strategy, baselines=opts.baselines, demand=demand,
            pipeline=PipelineSettings(strategy=opts.strategy,
                                      control_rate_hz=opts.control_rate_hz,
                                      # open loop: the recording never saw our commands
                                      closed_loop=False,
                                      allocator=deterministic_allocator_settings()))
        log = CycleLog(vehicle, settings.strategies,
                       out / "report" / "cycles.csv" if out is not None else None,
                       keep_series=opts.plots)
        writer = None
        if out is not None and (opts.record_inputs or opts.record_outputs):
            writer = BagWriter(out / "bag", storage=opts.storage, typestore=reader.typestore,
                               custom_data={"wpm.strategy": opts.strategy,
                                            "wpm.vehicle": vehicle.name,
                                            "wpm.sources": ",".join(opts.bags)})
        try:
            return _replay(opts, reader, router, settings, vehicle, terrain, writer, log, name,
                           out, observer)
        finally:
            log.close()
            if writer is not None:
                writer.close()


#: messages read and parsed together (a bounded read-ahead: numpy parses a few hundred
#: messages at a time for about the price of a few dozen, bag_cdr_batch)
_BATCH = 256


def _replay(opts: ReplayOptions, reader: BagReader, router: InputRouter,
            settings: ReplaySettings, vehicle: VehicleParams, terrain: TerrainSpec,
            writer: BagWriter | None, log: CycleLog, name: str, out: Path | None,
            observer: Callable[[CycleRecord], None] | None) -> ReplayRun:
    recorder: OutputRecorder | None = None
    #: recorded topic → its writer in the output bag (inputs are copied byte for byte)
    copy: dict[str, ChannelWriter] = {}
    if writer is not None:
        writer.open()
        if opts.record_inputs:
            for t in reader.topics.values():
                if t.decodable:
                    writer.add_topic(t.name, t.msgtype, msgdef=t.msgdef or None,
                                     rihs01=t.rihs01 or None)
                    copy[t.name] = writer.channel(t.name)
        if opts.record_outputs:
            recorder = OutputRecorder(writer, vehicle, opts.strategy,
                                      status_rate_hz=opts.status_rate_hz,
                                      diagnostics_rate_hz=opts.diagnostics_rate_hz)

    def on_cycle(rec: CycleRecord) -> None:
        log(rec)
        if recorder is not None:
            recorder.record(rec)
        if observer is not None:
            observer(rec)

    engine = ReplayEngine(vehicle, terrain, settings, on_cycle=on_cycle)
    start = reader.start_ns + round(opts.start_s * 1e9)
    stop = None if opts.duration_s is None else start + round(opts.duration_s * 1e9)
    span_ns = (stop if stop is not None else reader.end_ns) - start
    progress = ProgressBar(opts.loops * max(span_ns, 0) / 1e9, label=name[:30],
                           enabled=opts.progress)
    stopped = ""
    offset_ns = 0
    last_ns = -(2**63)
    decode, push, update = router.decode_parsed, engine.push, progress.update
    try:
        for _ in range(opts.loops):
            for batch in _read_ahead(reader.batches(start, stop)):
                if offset_ns:
                    batch = [type(m)(m.t_ns + offset_ns, m.topic, m.msgtype, m.data, m.source)
                             for m in batch]
                # the parsing (no state) of a batch in one loop: faster than one message
                # between two control cycles
                for shifted, fast in zip(batch, router.parse_ahead(batch), strict=True):
                    t_ns = shifted.t_ns
                    events = decode(shifted, fast)
                    if copy and not router.last_undecodable:
                        copy[shifted.topic](t_ns, shifted.data)
                    if t_ns < last_ns:
                        router.drop(shifted.topic, "receive_backwards", t_ns * 1e-9,
                                    f"{(last_ns - t_ns) * 1e-9:.6f} s before the previous "
                                    "message")
                        continue
                    last_ns = t_ns
                    for ev in events:
                        push(ev)
                update((last_ns - start) * 1e-9)
            # The next pass starts one control period after this one ended, on a fresh
            # stamp sequence (a bag loop restarts the sender's stamps).
            offset_ns = max(last_ns, start) - start + round(1e9 / opts.control_rate_hz)
            router.stamps.reset()
    except KeyboardInterrupt:
        stopped = "interrupted (Ctrl-C)"
    except WpmError as exc:
        stopped = str(exc)
    finally:
        progress.close()
    summary = engine.finish()
    notes = [str(i) for i in reader.issues] + router.notes + router.summary()
    if summary.cycles == 0:
        notes.append("no control cycle ran: no usable input in the selected time range")
    report = report_from_engine(name, vehicle, summary, notes, stopped)
    files: list[str] = []
    if out is not None:
        files += [str(p) for p in write_summary_csv(report, out / "report")]
        if opts.plots and not math.isnan(summary.first_t_s):
            files += [str(p) for p in write_plots(report, log, out / "report")]
    report = replace(report, files=tuple(files))
    if writer is None:
        return ReplayRun(report=report, out_bag=None, written={})
    return ReplayRun(report=report, out_bag=str(writer.path), written=dict(writer.counts))


def _read_ahead(batches: Iterator[list[BagMessage]]) -> Iterator[list[BagMessage]]:
    """The messages in read-ahead batches of at most _BATCH.  The first batches are small
    (1, 2, 4...): the input parsers learn a topic's layout from its first message, and a
    message parsed ahead of that takes the slow path (same result, ~100 µs)."""
    size = 1
    for batch in batches:
        for i in range(0, len(batch), _BATCH):
            part = batch[i:i + _BATCH] if i or len(batch) > _BATCH else batch
            while len(part) > size:
                yield part[:size]
                part = part[size:]
                size = min(2 * size, _BATCH)
            yield part


def _has_measured_torques(reader: BagReader, router: InputRouter) -> bool:
    """Whether the first wheel-state messages carry torques (JointState ``effort``)."""
    topic = router.roles.get("wheel_states")
    if topic is None:
        return False
    for i, msg in enumerate(reader.messages()):
        if i > 2000:
            return False
        if msg.topic == topic:
            try:
                return len(reader.deserialize(msg).effort) > 0
            except Exception:  # a damaged first message: look at the next one
                continue
    return False


def check_strategy(name: str) -> str:
    from ..allocation import STRATEGIES

    if name not in STRATEGIES:
        raise ConfigError("--strategy", name, f"unknown strategy; one of {list(STRATEGIES)}")
    return name
