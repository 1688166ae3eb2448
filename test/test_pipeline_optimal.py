"""The optimal pipeline's one-call cycle (optimal_step.py, optimal_kernels.optimal_step)
against pipelines that take every step's Python path (and the allocator's own compiled
path), record for record, bit for bit: the split deployment's intake and the pipeline's own
estimator, demands by acceleration and by force (with and without a yaw moment, beyond
capacity), stale inputs, the e-stop, run-time limit and rate changes, time going backwards,
estimates it declines (not float64, not finite, a wrong length), SQP cycles with notes
(OSQP stopped early) that finish on the pipeline's own path, and the allocators it must
leave alone (a subclass, a patched instance, a closed solver)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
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

import wheel_power_manager.optimal_step as optimal_step_module
from wheel_power_manager.allocation import AllocatorSettings
from wheel_power_manager.allocation.qp import OptimalAllocator
from wheel_power_manager.core.types import AllocationProblem, AllocationResult, Demand, SensorFrame
from wheel_power_manager.errors import InputError
from wheel_power_manager.pipeline import CycleOutput, Pipeline, PipelineSettings


def _counting(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    ran = {"fused": 0, "declined": 0, "rare": 0}
    run = optimal_step_module.OptimalStep.run
    finish = optimal_step_module.finish_rare

    def counted(self: optimal_step_module.OptimalStep, *args: object) -> CycleOutput | None:
        out = run(self, *args)  # type: ignore[arg-type]
        ran["fused" if out is not None else "declined"] += 1
        return out

    def counted_finish(*args: object) -> AllocationResult:
        ran["rare"] += 1
        return finish(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(optimal_step_module.OptimalStep, "run", counted)
    monkeypatch.setattr(optimal_step_module, "finish_rare", counted_finish)
    return ran


# the default tuning, and one whose OSQP solves stop early (notes, resumed QPs, fallbacks)
_TIGHT = AllocatorSettings(osqp_max_iter=4, max_relinearisations=2)


@pytest.mark.parametrize("alloc_settings", [None, _TIGHT], ids=["default", "tight"])
def test_one_call_cycle_equals_the_python_path(alloc_settings: AllocatorSettings | None,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    ran = _counting(monkeypatch)
    rng = np.random.default_rng(29)
    cfg = PipelineSettings(strategy="optimal", allocator=alloc_settings)
    fast, ref = Pipeline(V, TERRAIN, cfg), PythonPathPipeline(V, TERRAIN, cfg)
    assert fast._optimal_step is not None and fast._baseline_step is None
    base = fast._prior
    t = 0.0
    counts = {"safe": 0, "estop": 0, "raised": 0, "force": 0, "yaw": 0, "noted": 0,
              "backwards": 0, "frames": 0, "limits": 0, "fallback": 0,
              "fake": 0}
    for k in range(500):
        dt = float(rng.choice([0.01, 0.01, 0.01, 0.0, -0.01, 0.2, 1.0]))
        counts["backwards"] += dt < 0.0
        t += dt
        demand = random_demand(rng, t, max_force_n=2e5)
        counts["force"] += demand is not None and demand.force_n is not None
        counts["yaw"] += demand is not None and demand.yaw_moment_nm is not None
        x = rng.random()
        disturb_gates((fast, ref), x, k)
        counts["estop"] += fast.gate.emergency_stop
        counts["limits"] += 0.02 <= x < 0.04
        est = random_estimate(base, rng)
        y = rng.random()
        if y < 0.04:  # declined: not float64 (converted on the intake's Python path)
            est = dataclasses.replace(est, slip=est.slip.astype(np.float32))
        elif y < 0.08:  # declined: the staging finds a bad number
            loads = est.normal_load_n.copy()
            loads[int(rng.integers(N))] = np.nan
            est = dataclasses.replace(est, normal_load_n=loads)
        elif y < 0.1:  # declined: the inverse dynamics
            est = dataclasses.replace(est, speed_mps=math.inf)
        elif y < 0.12:
            est = dataclasses.replace(est, friction_peak=est.friction_peak[:-1])
        elif y < 0.14:  # declined: a read-only array (the allocator's kernel refuses it)
            loads = est.normal_load_n.copy()
            loads.setflags(write=False)
            est = dataclasses.replace(est, normal_load_n=loads)
        speeds: object = rng.uniform(0.0, 40.0, N)
        speeds[rng.random(N) < 0.05] = np.nan  # type: ignore[index]
        if rng.random() < 0.15:
            speeds = None
        supply = rng.random() < 0.6
        sensed = None
        # a frame whose estimate is the drawn one (the estimator stood in for): the one-call
        # cycle's intake on estimates it declines, and on wheel speeds of another length
        fake = not supply and rng.random() < 0.5
        if not supply and rng.random() < 0.8:
            v = float(rng.uniform(0.0, 15.0))
            w = v / (np.asarray(V.rolling_radius_m) * 0.98) + rng.normal(0, 0.1, N)
            if fake and rng.random() < 0.1:
                w = w[:-1]
            elif fake and rng.random() < 0.1:
                w[int(rng.integers(N))] = np.nan
            sensed = SensorFrame(t_s=t, wheel_speed_radps=w, wheel_torque_nm=np.full(N, np.nan),
                                 accel_mps2=np.array([float(rng.uniform(-1, 1)), 0.0, 9.81]),
                                 gyro_radps=np.zeros(3), ground_speed_mps=v)
            counts["frames"] += 1
        outs, errors = [], []
        counts["fake"] += fake and sensed is not None
        for p in (fast, ref):
            if fake:
                p.estimator.step = lambda frame, applied_torque_nm=None, _e=est: _e  # type: ignore[method-assign]
            else:
                p.estimator.__dict__.pop("step", None)
            try:
                if supply:
                    p.supply_estimate(t, est, speeds)  # type: ignore[arg-type]
                outs.append(p.step(t, sensed, demand))
                errors.append(None)
            except (InputError, TypeError) as exc:  # (TypeError: a float32 estimate from a
                outs.append(None)                     # frame is not converted, as before)
                errors.append(f"{type(exc).__name__}: {exc}")
        assert errors[0] == errors[1]
        if outs[1] is None:
            counts["raised"] += 1
            continue
        a, b = outs
        assert a is not None
        assert_same(a, b, "CycleOutput")
        assert a.diagnostic_levels == b.diagnostic_levels
        assert _untimed(a.diagnostics) == _untimed(b.diagnostics)
        assert np.all(np.isfinite(a.command.torque_nm))
        counts["safe"] += a.command.safe_state
        counts["noted"] += "unfinished" in a.allocation.message \
            or "mobility" in a.allocation.message
        counts["fallback"] += a.allocation.status.value == "fallback"
        assert fast.gate._last.tobytes() == ref.gate._last.tobytes()
        assert fast.gate._last_t_s == ref.gate._last_t_s
        assert fast.allocator._warm == ref.allocator._warm  # type: ignore[attr-defined]
    assert all(v > 0 for v in counts.values()), counts
    assert ran["fused"] > 150 and ran["declined"] > 10 and ran["rare"] > 5, ran


class _Subclassed(OptimalAllocator):
    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        return dataclasses.replace(super().allocate(problem),
                                   torque_nm=np.zeros(problem.normal_load_n.shape))


def test_other_allocators_take_the_usual_path(monkeypatch: pytest.MonkeyPatch) -> None:
    ran = _counting(monkeypatch)
    cfg = PipelineSettings(strategy="optimal")
    demand = Demand(t_s=0.0, accel_x_mps2=1.0)
    assert Pipeline(V, TERRAIN, PipelineSettings(strategy="equal_torque"))._optimal_step is None
    p = Pipeline(V, TERRAIN, cfg)
    p.step(0.0, None, demand)
    assert ran["fused"] == 1 and ran["declined"] == 0
    # a subclass (what allocate does is not known)
    p.allocator = _Subclassed(N)
    out = p.step(0.01, None, demand)
    assert ran["fused"] == 1 and not np.any(out.allocation.torque_nm)
    # the class's own allocator, patched on the instance
    q = Pipeline(V, TERRAIN, cfg)
    calls = []
    allocate = q.allocator.allocate

    def patched(problem: AllocationProblem) -> AllocationResult:
        calls.append(problem)
        return allocate(problem)

    q.allocator.allocate = patched  # type: ignore[method-assign]
    q.step(0.0, None, demand)
    assert ran["fused"] == 1 and len(calls) == 1
    # the fast paths switched off
    r = Pipeline(V, TERRAIN, cfg)
    r._fast_paths = False
    r.step(0.0, None, demand)
    assert ran["fused"] == 1 and ran["declined"] == 0
    # an allocator without the compiled OSQP path
    no_native = PipelineSettings(strategy="optimal")
    s = Pipeline(V, TERRAIN, no_native)
    s.allocator._native = None  # type: ignore[attr-defined]
    s.step(0.0, None, demand)
    assert ran["fused"] == 1
    # a closed solver: the usual path raises as it did
    c = Pipeline(V, TERRAIN, cfg)
    c.allocator._native.close()  # type: ignore[attr-defined]
    with pytest.raises(RuntimeError):
        c.step(0.0, None, demand)
    assert ran["fused"] == 1
