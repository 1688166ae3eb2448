"""``--rate R``: play bags on real ROS topics with /clock, so a running suite started with
``use_sim_time:=true`` processes them as live, and record what the suite publishes.

Like ``ros2 bag play --clock`` (not available here): every recorded message is published as
its CDR bytes on its (remapped) topic at ``R`` × real time, with ``rosgraph_msgs/Clock`` on
``/clock`` at ``clock_hz`` (wall) and at every message.  The suite's outputs are recorded by
the suite's own recorder node (:class:`wheel_power_manager.ros.recorder.BagRecorder`,
stamped with the sim clock) into ``OUT/bag`` next to an exact copy of the inputs.  Loops keep
the clock running forward.  This is the only replay module that imports rclpy.
"""

from __future__ import annotations

import importlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import try_shutdown
from rosgraph_msgs.msg import Clock

from ..errors import BagError
from ..ros import topics
from ..ros.outputs import RateGate
from ..ros.recorder import SUITE_TOPICS, BagRecorder
from ..ros.runtime import freeze_heap, make_executor
from .bag_reader import BagReader, BagTopic
from .bag_replay import ReplayOptions

#: topics the suite publishes (recorded from the suite, not copied from the bag)
OUTPUT_NAMES = {topics.TORQUE_COMMANDS, topics.WHEEL_COMMANDS, topics.ESTIMATE,
                topics.VELOCITY, topics.ALLOCATION_STATUS, topics.ALLOCATION_WHEELS,
                topics.EFFICIENCY, topics.MOBILITY, topics.TRIP, topics.DIAGNOSTICS}


@dataclass(frozen=True)
class PlayResult:
    published: dict[str, int]
    recorded: dict[str, int]
    clock_messages: int
    skipped_topics: tuple[str, ...]
    bag_s: float
    #: wall time of the playback (without the final drain of the suite's answers)
    wall_s: float


def _msg_class(msgtype: str) -> Any:
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _reliable(depth: int) -> QoSProfile:
    # Reliable publishers match best-effort and reliable subscribers alike.
    return QoSProfile(  # type: ignore[no-untyped-call]
        depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class RatePlayer:
    """Publishes one bag set at ``rate`` × real time; spin it with :meth:`play`."""

    def __init__(self, reader: BagReader, *, rate: float, clock_hz: float = 100.0,
                 out_bag: Path | None = None, node_name: str = "wpm_replay") -> None:
        if not rate > 0:
            raise BagError("--rate must be > 0")
        self.reader = reader
        self.rate = rate
        self.node = Node(node_name)
        self.clock_pub = self.node.create_publisher(Clock, "/clock", _reliable(10))
        self.pubs: dict[str, Any] = {}
        self.skipped: list[str] = []
        for t in reader.topics.values():
            self._publisher(t)
        self.executor = make_executor()
        self.executor.add_node(self.node)
        self.recorder: BagRecorder | None = None
        if out_bag is not None:
            outputs = tuple(x for x in SUITE_TOPICS if x[0] in OUTPUT_NAMES)
            self.recorder = BagRecorder(out_bag, node_name=f"{node_name}_recorder",
                                        topic_list=outputs, parameter_overrides=[
                                            Parameter("use_sim_time",  # type: ignore[no-untyped-call]
                                                      value=True)])
            for t in reader.topics.values():
                if t.decodable and t.name in self.pubs:
                    self.recorder.writer.add_topic(t.name, t.msgtype, msgdef=t.msgdef or None,
                                                   rihs01=t.rihs01 or None)
            self.executor.add_node(self.recorder)
        self.published: dict[str, int] = {}
        self.clock_messages = 0
        self._clock_gate = RateGate(clock_hz)

    def _publisher(self, t: BagTopic) -> None:
        if not t.decodable:
            return
        try:
            cls = _msg_class(t.msgtype)
        except (ImportError, AttributeError, ValueError):
            self.skipped.append(f"{t.name} ({t.msgtype}: no Python message package for rclpy)")
            return
        self.pubs[t.name] = self.node.create_publisher(cls, t.name, _reliable(100))

    def wait_for_subscribers(self, timeout_s: float, settle_s: float = 0.5) -> bool:
        """Up to ``timeout_s`` for DDS discovery: until an input topic has a reader and the
        matched readers (inputs and /clock) have not changed for ``settle_s``."""
        end = time.monotonic() + timeout_s
        last: tuple[int, ...] = ()
        stable_since = time.monotonic()
        while time.monotonic() < end:
            counts = tuple(p.get_subscription_count() for p in
                           (self.clock_pub, *self.pubs.values()))
            if counts != last:
                last, stable_since = counts, time.monotonic()
            elif any(counts[1:]) and time.monotonic() - stable_since >= settle_s:
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return any(last[1:])

    def spin_for(self, wall_s: float) -> None:
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def _clock(self, t_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 10**9)
        self.clock_pub.publish(msg)
        self.clock_messages += 1

    def _wait_until(self, wall: float, bag_ns_at: Any) -> None:
        """Spin (recorder callbacks) until ``wall``, with /clock ticks on the way."""
        while True:
            now = time.monotonic()
            if now >= wall:
                return
            if self._clock_gate.due(now):
                self._clock(bag_ns_at(now))
            self.executor.spin_once(timeout_sec=min(wall - now, 0.002))

    def play(self, start_ns: int, stop_ns: int | None, loops: int | None) -> PlayResult:
        """``loops`` passes (None = until Ctrl-C); the clock runs on across passes."""
        wall0 = time.monotonic()
        span_ns = (stop_ns if stop_ns is not None else self.reader.end_ns) - start_ns
        offset_ns = 0
        last_ns = start_ns
        n = 0
        while loops is None or n < loops:
            base_wall = time.monotonic()
            base_ns = start_ns + offset_ns

            def bag_ns_at(wall: float, base_wall: float = base_wall,
                          base_ns: int = base_ns) -> int:
                return base_ns + round((wall - base_wall) * self.rate * 1e9)

            for m in self.reader.messages(start_ns, stop_ns):
                t_ns = m.t_ns + offset_ns
                self._wait_until(base_wall + (t_ns - base_ns) / (self.rate * 1e9), bag_ns_at)
                self._clock(t_ns)
                pub = self.pubs.get(m.topic)
                if pub is not None:
                    pub.publish(m.data)
                    self.published[m.topic] = self.published.get(m.topic, 0) + 1
                    if self.recorder is not None:
                        self.recorder.writer.write_raw(m.topic, t_ns, m.data)
                last_ns = t_ns
            n += 1
            offset_ns = last_ns - start_ns + 10_000_000
            if span_ns <= 0:
                break
        # The suite's answer to the last inputs is still on its way: keep the clock alive.
        drain_from = time.monotonic()

        def after_end(wall: float) -> int:
            return last_ns + round((wall - drain_from) * self.rate * 1e9)

        self._wait_until(drain_from + 0.5, after_end)
        recorded = self.recorder.counts if self.recorder is not None else {}
        return PlayResult(dict(self.published), {k: v for k, v in recorded.items()
                                                 if k not in self.published},
                          self.clock_messages, tuple(self.skipped),
                          (last_ns - start_ns) / 1e9, drain_from - wall0)

    def close(self) -> None:
        # first: the executor holds its nodes' handles between wake-ups (ControlExecutor)
        self.executor.shutdown(timeout_sec=1.0)
        if self.recorder is not None:
            self.recorder.close()
            self.recorder.destroy_node()  # type: ignore[no-untyped-call]
        self.node.destroy_node()  # type: ignore[no-untyped-call]


def play(opts: ReplayOptions, *, rate: float, loop_forever: bool = False,
         force: bool = False, wait_s: float = 3.0, delay_s: float = 0.0) -> int:
    """The ``wpm replay --rate`` entry point; prints a summary, returns the exit code."""
    out = Path(opts.out_dir) / "bag" if opts.out_dir else None
    if out is not None and out.exists():
        if not force:
            raise BagError(f"{out} exists already; choose another --out or pass --force")
        import shutil

        shutil.rmtree(out)
    rclpy.init(args=None)
    player: RatePlayer | None = None
    try:
        with BagReader(opts.bags, topics=opts.topics, remap=opts.remap) as reader:
            player = RatePlayer(reader, rate=rate, out_bag=out)
            for note in player.skipped:
                print(f"wpm replay: not published: {note}", file=sys.stderr)
            for issue in reader.issues:
                print(f"wpm replay: {issue}", file=sys.stderr)
            if not player.wait_for_subscribers(wait_s):
                print("wpm replay: no subscriber yet on any input topic; playing anyway",
                      file=sys.stderr)
            if delay_s > 0:
                player.spin_for(delay_s)
            readers = {name: p.get_subscription_count() for name, p in player.pubs.items()}
            print(f"wpm replay: readers: /clock {player.clock_pub.get_subscription_count()}, "
                  + ", ".join(f"{k} {v}" for k, v in sorted(readers.items())),
                  file=sys.stderr)
            start = reader.start_ns + round(opts.start_s * 1e9)
            stop = None if opts.duration_s is None else start + round(opts.duration_s * 1e9)
            freeze_heap()  # no full collection pausing the pacing
            try:
                res = player.play(start, stop, None if loop_forever else opts.loops)
            except KeyboardInterrupt:
                print("wpm replay: interrupted", file=sys.stderr)
                return 130
            print(f"played {res.bag_s:.2f} s of bag in {res.wall_s:.2f} s wall "
                  f"({res.bag_s / max(res.wall_s, 1e-9):.1f}x), {res.clock_messages} /clock "
                  "messages")
            for k, v in sorted(res.published.items()):
                print(f"  published {k}: {v}")
            for k, v in sorted(res.recorded.items()):
                print(f"  recorded {k}: {v}")
            if out is not None:
                print(f"output bag: {out}")
        return 0
    finally:
        if player is not None:
            player.close()
        try_shutdown()
