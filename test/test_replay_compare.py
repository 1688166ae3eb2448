"""The replay's comparison strategies in one call with their records made when read
(compare_step.ComparisonStep.compare, pipeline_kernels.compare_cycle, LazyCycle,
pipeline_types.CycleOutputs) against the two calls they replace (``supply_estimate`` then
``step``) and against pipelines that take every step's Python path: record for record, bit
for bit, the pipeline's and the gate's state after every cycle, the books' numbers, the
declines, and whole replays (totals, notes, cycles.csv, every strategy's records read after
the run)."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
import weakref
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_estim_fused import harsh_drive
from test_pipeline_tail import (
    TERRAIN,
    N,
    PythonPathPipeline,
    V,
    _untimed,
    assert_same,
    disturb_gates,
    random_demand,
    random_estimate,
)

import wheel_power_manager.compare_step as compare_step_module
from wheel_power_manager.compare_step import ComparisonStep, LazyCycle, comparison_step_for
from wheel_power_manager.config import load_surfaces, terrain_from_dict
from wheel_power_manager.core.types import Demand, Estimate
from wheel_power_manager.errors import InputError
from wheel_power_manager.estimation import WheelStateEstimator
from wheel_power_manager.pipeline import CycleOutput, Pipeline, PipelineSettings
from wheel_power_manager.pipeline_types import CycleOutputs
from wheel_power_manager.replay.cyclelog import CycleLog
from wheel_power_manager.replay.engine import CycleRecord, ReplayEngine, ReplaySettings
from wheel_power_manager.replay.events import DemandSample, WheelSample


def _same_output(a: CycleOutput, b: CycleOutput, where: str) -> None:
    assert_same(a, b, where)
    assert a.diagnostic_levels == b.diagnostic_levels, where
    assert _untimed(a.diagnostics) == _untimed(b.diagnostics), where


def _books(out: CycleOutput, slot: float) -> tuple[float, ...]:
    """The engine's kernel input slot of ``out`` as ReplayEngine._cycle makes it."""
    b = out.balance
    return (slot, out.estimate.speed_mps, b.engine_w, b.wheel_input_w, b.output_w,
            b.slip_loss_w, b.driveline_loss_w, b.rolling_loss_w,
            out.allocation.unallocated_force_n)


def _state(p: Pipeline) -> tuple[object, ...]:
    g = p.gate
    speeds = None if p._wheel_speed is None else p._wheel_speed.tobytes()
    e = p._estimate
    est = None if e is None else (repr(e.speed_mps), np.asarray(e.slip, float).tobytes(),
                                  np.asarray(e.normal_load_n, float).tobytes())
    return (est, p._new_estimate, p._wheel_rx_t_s, speeds, p._last_t_s, p._demand,
            p._demand_rx_t_s, g._last.tobytes(), g._last_t_s)


@pytest.mark.parametrize("strategy", ["equal_torque", "load_proportional", "locked"])
def test_compare_equals_the_two_calls_and_the_python_path(strategy: str) -> None:
    rng = np.random.default_rng(41)
    cfg = PipelineSettings(strategy=strategy, closed_loop=False)
    lazy_p, fast, ref = (Pipeline(V, TERRAIN, cfg), Pipeline(V, TERRAIN, cfg),
                         PythonPathPipeline(V, TERRAIN, cfg))
    step = comparison_step_for(lazy_p)
    assert step is not None
    base = fast._prior
    t = 0.0
    counts = {"lazy": 0, "declined": 0, "raised": 0, "safe": 0, "estop": 0, "short": 0,
              "force": 0, "stale_speeds": 0, "read_late": 0}
    late: list[tuple[LazyCycle, CycleOutput, str]] = []
    for k in range(700):
        t += float(rng.choice([0.01, 0.01, 0.01, 0.0, -0.01, 0.2, 1.0]))
        rx = t - float(rng.choice([0.0, 0.003, 0.05, 0.3]))
        demand = random_demand(rng, t)
        counts["force"] += demand is not None and demand.force_n is not None
        x = rng.random()
        disturb_gates((lazy_p, fast, ref), x, k)
        counts["estop"] += lazy_p.gate.emergency_stop
        est: Estimate = random_estimate(base, rng)
        y = rng.random()
        if y < 0.03:  # not float64: the intake converts it on its Python path
            est = dataclasses.replace(est, slip=est.slip.astype(np.float32))
        elif y < 0.06:  # the staging finds a bad number
            loads = est.normal_load_n.copy()
            loads[int(rng.integers(N))] = np.nan
            est = dataclasses.replace(est, normal_load_n=loads)
        elif y < 0.08:  # the inverse dynamics declines
            est = dataclasses.replace(est, speed_mps=math.inf)
        elif y < 0.1:  # a length wrong: supply_estimate raises
            est = dataclasses.replace(est, friction_peak=est.friction_peak[:-1])
        speeds: np.ndarray | None = rng.uniform(0.0, 40.0, N)
        assert speeds is not None
        speeds[rng.random(N) < 0.05] = np.nan
        z = rng.random()
        if z < 0.1:
            speeds = None
        elif z < 0.15:
            speeds = np.full(N, np.nan)  # no usable speed: the wheel states age
            counts["stale_speeds"] += 1
        elif z < 0.17:
            speeds = speeds[:-2]  # supply_estimate raises
        got = step.compare(lazy_p, t, rx, est, speeds, demand, 2.0)
        outs: list[CycleOutput | None] = []
        errors: list[str | None] = []
        for p in ((fast, ref) if got is not None else (lazy_p, fast, ref)):
            try:
                p.supply_estimate(rx, est, speeds)
                outs.append(p.step(t, None, demand))
                errors.append(None)
            except InputError as exc:
                outs.append(None)
                errors.append(str(exc))
        assert len(set(errors)) == 1, errors
        want = outs[-1]
        if got is None:
            counts["declined"] += 1
            if want is None:
                counts["raised"] += 1
            else:
                assert outs[0] is not None
                _same_output(outs[0], want, f"declined {k}")
        else:
            counts["lazy"] += 1
            assert want is not None and outs[0] is not None
            _same_output(outs[0], want, f"fast {k}")
            assert got.books == _books(want, 2.0)
            assert got.engine_w == want.balance.engine_w
            assert got.status is want.allocation.status
            assert got.safe_state is want.command.safe_state
            counts["safe"] += got.safe_state
            counts["short"] += got.status is not want.allocation.status.BASELINE
            if k % 3:
                _same_output(got.output(), want, f"lazy {k}")
            else:  # made after later cycles ran (and reused the arrays they could)
                late.append((got, want, f"lazy {k}, read late"))
        assert _state(lazy_p) == _state(ref), k
        assert _state(fast) == _state(ref), k
    for got, want, where in late:
        _same_output(got.output(), want, where)
        counts["read_late"] += 1
    assert all(v > 0 for v in counts.values()), counts
    assert counts["lazy"] > 300 and counts["declined"] > 40, counts


def _comparison(p: Pipeline) -> ComparisonStep:
    step = comparison_step_for(p)
    assert step is not None
    return step


def test_compare_reuses_its_speed_views_only_when_nothing_holds_them() -> None:
    """The wheel speeds the cycle takes (the pipeline's _wheel_speed) are a view of the
    output array made once per ring slot: a view somebody still holds keeps its values,
    the slot gets a new array then, and free slots are used again."""
    rng = np.random.default_rng(7)
    cfg = PipelineSettings(strategy="equal_torque", closed_loop=False)
    lazy_p, ref = Pipeline(V, TERRAIN, cfg), Pipeline(V, TERRAIN, cfg)
    step = _comparison(lazy_p)
    views = [weakref.ref(v) for v in step._views]  # (a reference would hold them)
    held: list[tuple[np.ndarray, bytes]] = []
    t = 0.0
    for k in range(30):
        t += 0.01
        est = dataclasses.replace(random_estimate(lazy_p._prior, rng),
                                  speed_mps=float(rng.uniform(0.0, 20.0)))
        speeds = rng.uniform(0.0, 40.0, N)
        got = step.compare(lazy_p, t, t, est, speeds, None, 1.0)
        assert got is not None
        ref.supply_estimate(t, est, speeds)
        ref.step(t, None, None)
        assert lazy_p._wheel_speed is not None and ref._wheel_speed is not None
        assert lazy_p._wheel_speed.tobytes() == ref._wheel_speed.tobytes(), k
        if k in (10, 11):
            held.append((lazy_p._wheel_speed, lazy_p._wheel_speed.tobytes()))
        del got
    assert all(v.tobytes() == b for v, b in held)  # never written again
    assert all(v.base is c for v, c in zip(step._views, step._ring, strict=True))
    assert sum(r() is v for r, v in zip(views, step._views, strict=True)) >= 1  # reused
    assert not any(v is h for v in step._views for h, _ in held)  # replaced while held


def test_compare_on_an_estimators_rows_equals_the_general_call(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """An estimate its estimator made on the rows of its output array goes in as that
    array (compare_cycle_rows); a twin of it (the same arrays, another record) takes
    compare_cycle: the same answers, cycle arrays, records and pipeline states."""
    calls: list[int] = []
    rows_kernel = compare_step_module.compare_cycle_rows

    def counted(*args: Any) -> Any:
        calls.append(1)
        return rows_kernel(*args)

    monkeypatch.setattr(compare_step_module, "compare_cycle_rows", counted)
    rng = np.random.default_rng(3)
    cfg = PipelineSettings(strategy="equal_torque", closed_loop=False)
    packed_p, general_p = Pipeline(V, TERRAIN, cfg), Pipeline(V, TERRAIN, cfg)
    packed, general = _comparison(packed_p), _comparison(general_p)
    estimator = WheelStateEstimator(V, TERRAIN)
    lazy = 0
    for k, (frame, applied) in enumerate(harsh_drive(V, 4, 400)):
        e = estimator.step(frame, applied)
        twin = dataclasses.replace(e)
        t = frame.t_s
        demand = random_demand(rng, t)
        before = len(calls)
        a = packed.compare(packed_p, t, t, e, frame.wheel_speed_radps, demand, 1.0)
        used = len(calls) - before
        b = general.compare(general_p, t, t, twin, frame.wheel_speed_radps, demand, 1.0)
        assert len(calls) == before + used and used == (estimator._ring.made is not None)
        assert (a is None) == (b is None), k
        if a is not None and b is not None:
            lazy += 1
            assert np.array(a.answer).tobytes() == np.array(b.answer).tobytes(), k
            assert a.cycle.tobytes() == b.cycle.tobytes(), k
            _same_output(a.output(), b.output(), str(k))
        assert _state(packed_p) == _state(general_p), k
    assert len(calls) > 100 and lazy > 200, (len(calls), lazy)


def test_compare_declines_where_the_calls_would_not_both_be_fast() -> None:
    cfg = PipelineSettings(strategy="equal_torque", closed_loop=False)
    demand = Demand(t_s=0.0, accel_x_mps2=1.0)
    speeds = np.full(N, 10.0)
    assert comparison_step_for(Pipeline(V, TERRAIN, PipelineSettings())) is None

    def fresh() -> tuple[Pipeline, ComparisonStep, Estimate]:
        p = Pipeline(V, TERRAIN, cfg)
        return p, _comparison(p), dataclasses.replace(p._prior, speed_mps=4.0)

    p, step, est = fresh()
    assert step.compare(p, 0.0, 0.0, est, speeds, demand, 0.0) is not None
    p._fast_paths = False
    assert step.compare(p, 0.01, 0.01, est, speeds, demand, 0.0) is None
    p, step, est = fresh()
    for t, rx in ((math.nan, 0.0), (0.0, math.inf)):
        assert step.compare(p, t, rx, est, speeds, demand, 0.0) is None
    allocate = p.allocator.allocate
    p.allocator.allocate = allocate  # type: ignore[method-assign]
    assert step.compare(p, 0.0, 0.0, est, speeds, demand, 0.0) is None
    # another pipeline (its own BaselineStep)
    q, step, est = fresh()
    assert step.compare(fresh()[0], 0.0, 0.0, est, speeds, demand, 0.0) is None
    # an estimate the kernel's types refuse (read-only loads), or speeds of another length:
    # nothing changed, the demand not taken either
    for bad in ("read-only", "speeds"):
        q, step, est = fresh()
        loads = est.normal_load_n.copy()
        loads.setflags(write=bad != "read-only")
        before = _state(q)
        assert step.compare(q, 0.0, 0.0, dataclasses.replace(est, normal_load_n=loads),
                            speeds[:3] if bad == "speeds" else speeds, demand, 0.0) is None
        assert _state(q) == before


def _lazy_cycle() -> tuple[LazyCycle, CycleOutput]:
    cfg = PipelineSettings(strategy="equal_torque", closed_loop=False)
    p, ref = Pipeline(V, TERRAIN, cfg), PythonPathPipeline(V, TERRAIN, cfg)
    est = dataclasses.replace(p._prior, speed_mps=4.0)
    demand = Demand(t_s=0.0, accel_x_mps2=1.5)
    speeds = est.speed_mps / np.asarray(V.rolling_radius_m)
    got = _comparison(p).compare(p, 0.5, 0.49, est, speeds, demand, 1.0)
    assert got is not None
    ref.supply_estimate(0.49, est, speeds)
    return got, ref.step(0.5, None, demand)


def test_cycle_outputs_make_a_lazy_entry_once_and_only_when_read() -> None:
    got, want = _lazy_cycle()
    primary = want
    outputs = CycleOutputs({"optimal": primary, "equal_torque": got})
    assert list(outputs) == ["optimal", "equal_torque"] and len(outputs) == 2
    assert "equal_torque" in outputs and "locked" not in outputs
    assert outputs.engine_w("equal_torque") == want.balance.engine_w
    assert outputs.engine_w("optimal") == primary.balance.engine_w
    assert math.isnan(outputs.engine_w("locked"))
    ws = outputs.engine_ws(["equal_torque", "locked", "optimal"])
    assert ws[0] == want.balance.engine_w and math.isnan(ws[1])
    assert ws[2] == primary.balance.engine_w
    assert outputs._entries["equal_torque"] is got  # engine_w made nothing
    made = outputs["equal_torque"]
    _same_output(made, want, "CycleOutputs")
    assert outputs["equal_torque"] is made and outputs.get("equal_torque") is made
    assert outputs.get("locked") is None
    assert dict(outputs.items()) == {"optimal": primary, "equal_torque": made}
    # a copy or a pickle holds made records
    lazy = CycleOutputs({"equal_torque": got})
    for twin in (pickle.loads(pickle.dumps(lazy)), copy.deepcopy(lazy)):
        assert type(twin) is CycleOutputs
        assert isinstance(twin._entries["equal_torque"], CycleOutput)
        _same_output(twin["equal_torque"], want, "copy")
    assert "equal_torque" in repr(lazy)


def _engine_run(strategy: str, baselines: tuple[str, ...], demand: str, csv: Path
                ) -> tuple[ReplayEngine, list[CycleRecord]]:
    terrain = terrain_from_dict({"surface": "concrete"}, load_surfaces(), N)
    settings = ReplaySettings(strategy=strategy, baselines=baselines, demand=demand,
                              pipeline=PipelineSettings(closed_loop=False))
    log = CycleLog(V, settings.strategies, csv, keep_series=True)
    records: list[CycleRecord] = []

    def observe(rec: CycleRecord) -> None:
        log(rec)
        records.append(rec)

    eng = ReplayEngine(V, terrain, settings, on_cycle=observe)
    omega = 8.0 / np.asarray(V.rolling_radius_m)
    t = 0.0
    for k in range(400):
        t += 0.005 if k != 250 else 3.0  # a gap: the control clock restarts
        speed = omega * (1.0 + 0.002 * (k % 50))
        if 100 <= k < 120:
            speed = np.full(N, np.nan)  # no usable speeds: the wheel states go stale
        torque = np.full(N, 900.0 + 10.0 * (k % 7))
        eng.push(WheelSample(t_s=t, speed_radps=speed, torque_nm=torque))
        if k % 20 == 0:
            force = float(2e4 * math.sin(0.05 * k)) if k % 40 else None
            accel = 9.0 if k == 300 else 0.8 * math.cos(0.03 * k)  # one the baselines
            eng.push(DemandSample(t, Demand(t_s=t, accel_x_mps2=accel, force_n=force)))
    log.close()
    return eng, records


@pytest.mark.parametrize(("strategy", "demand"), [("optimal", "recorded"),
                                                  ("optimal", "motion"),
                                                  ("equal_torque", "recorded")])
def test_replay_with_lazy_comparisons_equals_the_usual_calls(
        strategy: str, demand: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    baselines = ("equal_torque", "load_proportional", "locked")
    calls = {"compare": 0, "lazy": 0}
    compare = compare_step_module.ComparisonStep.compare

    def counted(self: compare_step_module.ComparisonStep, *a: object) -> LazyCycle | None:
        calls["compare"] += 1
        got = compare(self, *a)  # type: ignore[arg-type]
        calls["lazy"] += got is not None
        return got

    monkeypatch.setattr(compare_step_module.ComparisonStep, "compare", counted)
    eng_l, recs_l = _engine_run(strategy, baselines, demand, tmp_path / "lazy.csv")
    # every comparison strategy by supply_estimate and step
    monkeypatch.setattr(compare_step_module.ComparisonStep, "compare", lambda *a: None)
    eng_u, recs_u = _engine_run(strategy, baselines, demand, tmp_path / "usual.csv")
    sum_l, sum_u = eng_l.finish(), eng_u.finish()
    assert sum_l == sum_u
    assert (tmp_path / "lazy.csv").read_bytes() == (tmp_path / "usual.csv").read_bytes()
    assert len(recs_l) == len(recs_u) > 300
    lazy_entries = 0
    for a, b in zip(recs_l, recs_u, strict=True):
        assert list(a.outputs) == list(b.outputs)
        assert isinstance(a.outputs, CycleOutputs)
        lazy_entries += sum(isinstance(e, LazyCycle) for e in a.outputs._entries.values())
        for name in b.outputs:  # read after the whole run
            _same_output(a.outputs[name], b.outputs[name], f"{a.t_s} {name}")
    # the comparison baselines went the one-call way on every cycle with a frame (the rest,
    # after the gap, have none: the usual step), the primary never
    n_lazy = len(baselines) - (strategy in baselines)
    with_frame = sum(r.frame is not None for r in recs_l)
    assert lazy_entries == calls["lazy"] == calls["compare"] == n_lazy * with_frame
    assert with_frame > 150
    for name in eng_l.pipelines:
        assert _state(eng_l.pipelines[name]) == _state(eng_u.pipelines[name]), name
