"""The optimal pipeline's packed call (optimal_kernels.optimal_step_rows: the estimator's
output array for the estimate's per-wheel arrays, the outputs as the rows of one reused
array) against its general call (optimal_step, each array apart), record for record, on
the pipeline's own estimator with demands, dropouts, the e-stop and limit changes; and the
reused output arrays: nothing a kept record holds ever changes."""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import numpy as np
import pytest
from test_estim_fused import harsh_drive
from test_pipeline_tail import TERRAIN, V, _untimed, assert_same, disturb_gates, random_demand

import wheel_power_manager.optimal_step as optimal_step_module
from wheel_power_manager import optimal_kernels
from wheel_power_manager.core.types import Demand
from wheel_power_manager.pipeline import CycleOutput, Pipeline, PipelineSettings


def _counting(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    calls = {"rows": 0, "general": 0}
    rows, general = optimal_kernels.optimal_step_rows, optimal_kernels.optimal_step

    def counted_rows(*args: Any) -> tuple[float, ...]:
        calls["rows"] += 1
        return rows(*args)

    def counted_general(*args: Any) -> tuple[float, ...]:
        calls["general"] += 1
        return general(*args)

    monkeypatch.setattr(optimal_step_module, "optimal_step_rows", counted_rows)
    monkeypatch.setattr(optimal_step_module, "optimal_step", counted_general)
    return calls


def test_the_packed_call_equals_the_general_one(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _counting(monkeypatch)
    cfg = PipelineSettings(strategy="optimal", closed_loop=False)
    packed, general = Pipeline(V, TERRAIN, cfg), Pipeline(V, TERRAIN, cfg)
    step = general._optimal_step
    assert step is not None and packed._optimal_step is not None
    # another estimator than its own: the estimate's arrays go in one by one
    step._estimator = Pipeline(V, TERRAIN, cfg).estimator
    rng = np.random.default_rng(5)
    demand: Demand | None = None
    safe = 0
    for k, (frame, _) in enumerate(harsh_drive(V, 3, steps=700)):
        t = 0.01 * (k + 1)  # (the pipeline's clock; the frames' own times have faults)
        if k % 5 == 0:
            demand = random_demand(rng, t)
        disturb_gates((packed, general), float(rng.random()), k)
        watchdog = k % 11 == 0  # a cycle without a frame, on the last estimate
        before = calls["rows"]
        a = packed.step(t, None if watchdog else frame, demand)
        ran_packed = calls["rows"] > before
        b = general.step(t, None if watchdog else frame, demand)
        assert calls["rows"] == before + ran_packed  # the general pipeline never packs
        assert_same(a, b, f"cycle {k}")
        assert a.diagnostic_levels == b.diagnostic_levels
        assert _untimed(a.diagnostics) == _untimed(b.diagnostics)
        assert packed.gate._last.tobytes() == general.gate._last.tobytes()
        assert packed.gate._last_t_s == general.gate._last_t_s
        speeds = (packed._wheel_speed, general._wheel_speed)
        assert (speeds[0] is None) == (speeds[1] is None)
        if speeds[0] is not None and speeds[1] is not None:
            assert speeds[0].tobytes() == speeds[1].tobytes()
        safe += a.command.safe_state
    assert calls["rows"] > 150 and calls["general"] > 400, calls
    assert safe > 0


def _arrays(out: CycleOutput) -> list[np.ndarray]:
    al = out.allocation
    return [al.torque_nm, al.force_n, al.slip, al.saturated, out.command.torque_nm,
            out.estimate.slip, out.estimate.normal_load_n]


def test_kept_outputs_never_change_and_free_arrays_are_reused(
        monkeypatch: pytest.MonkeyPatch) -> None:
    made = {"sets": 0}
    new_set = optimal_step_module.OptimalStep._new_set

    def counted(self: optimal_step_module.OptimalStep) -> object:
        made["sets"] += 1
        return new_set(self)

    monkeypatch.setattr(optimal_step_module.OptimalStep, "_new_set", counted)
    calls = _counting(monkeypatch)
    p = Pipeline(V, TERRAIN, PipelineSettings(strategy="optimal", closed_loop=False))
    demand = Demand(t_s=0.0, accel_x_mps2=0.8, yaw_accel_radps2=0.1)
    kept: list[tuple[object, list[np.ndarray]]] = []
    speeds_kept: list[tuple[np.ndarray, np.ndarray]] = []
    for k, (frame, _) in enumerate(harsh_drive(V, 4, steps=600)):
        out = p.step(0.01 * (k + 1), frame, demand)
        # keep a few in different ways: the record, one array, a view of one
        holder: object = (out if k % 9 == 0 else out.allocation.torque_nm if k % 9 == 1
                          else out.command.torque_nm[3:] if k % 9 == 2
                          else out.allocation.saturated if k % 9 == 3 else None)
        if holder is not None:
            kept.append((holder, [a.copy() for a in _arrays(out)]))
        if k % 50 == 7 and p._wheel_speed is not None:
            speeds_kept.append((p._wheel_speed, p._wheel_speed.copy()))
        del out, holder
    assert calls["rows"] > 150
    for holder, copies in kept:
        if isinstance(holder, CycleOutput):
            assert all(a.tobytes() == c.tobytes()
                       for a, c in zip(_arrays(holder), copies, strict=True))
        else:
            assert isinstance(holder, np.ndarray)
            assert any(holder.tobytes() in (c.tobytes(), c[3:].tobytes()) for c in copies)
    for speeds, saved in speeds_kept:
        assert speeds.tobytes() == saved.tobytes()
    # nothing kept: the sets are handed out again (a few more made while some were held)
    kept.clear()
    speeds_kept.clear()
    before, packed = made["sets"], calls["rows"]
    for k, (frame, _) in enumerate(harsh_drive(V, 6, steps=300)):
        p.step(10.0 + 0.01 * k, dataclasses.replace(frame, t_s=frame.t_s + 10.0), demand)
    assert calls["rows"] - packed > 100
    assert made["sets"] - before <= 2, made


def test_a_copied_step_makes_new_linked_sets() -> None:
    p = Pipeline(V, TERRAIN, PipelineSettings(strategy="optimal"))
    step = p._optimal_step
    assert step is not None
    twin = copy.copy(step)  # (a deep copy: the allocator's solver refuses it)
    assert twin._sets[0][0] is not step._sets[0][0]
    for outs, rows, saturated, template in twin._sets:
        assert all(r.base is outs for r in rows) and saturated.shape == (V.n_wheels,)
        assert template["torque_nm"] is rows[0] and template["saturated"] is saturated
