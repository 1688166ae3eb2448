"""The control cycle's fused calls (pipeline_kernels, cycle_tail.py, the baselines' one-call
cycle) against the paths they replace: each kernel against the kernels it fuses, and whole
pipelines against pipelines that take every step's Python path, record for record, bit for
bit, through stale inputs, the e-stop, run-time limit changes, time going backwards, odd
types and allocators that return bad torques."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest
from alloc_problems import random_problem
from test_pipeline_tail import (
    TERRAIN,
    N,
    PythonPathPipeline,
    V,
    _untimed,
    assert_same,
    disturb_gates,
    random_estimate,
)

from wheel_power_manager.allocation.baseline_kernels import (
    EQUAL_TORQUE,
    LOAD_PROPORTIONAL,
    LOCKED,
    N_WORK,
    baseline_allocate,
)
from wheel_power_manager.allocation.cycle_kernels import N_BPART, N_INPUT
from wheel_power_manager.allocation.fused_kernels import staged_baseline_cycle
from wheel_power_manager.allocation.staging import rate_inputs
from wheel_power_manager.core.dynamics import traction_kernel
from wheel_power_manager.core.types import (
    AllocationProblem,
    AllocationResult,
    Demand,
    SensorFrame,
)
from wheel_power_manager.errors import InputError
from wheel_power_manager.monitor import monitor_kernel
from wheel_power_manager.pipeline import Pipeline, PipelineSettings
from wheel_power_manager.pipeline_kernels import (
    ACCEPT_BAD_ESTIMATE,
    ACCEPT_BAD_SPEEDS,
    ACCEPT_FRESH,
    ACCEPT_NOT_FRESH,
    accept_and_traction,
    accept_kernel,
    tail_kernel,
    traction_terms,
)
from wheel_power_manager.safety import SafetyGate, gate_kernel


def _bits(a: object) -> bytes:
    return np.asarray(a, dtype=float).tobytes()


def test_accept_kernel_equals_the_python_checks() -> None:
    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(2000):
        lengths = [N] * 5
        if rng.random() < 0.2:
            lengths[int(rng.integers(5))] = int(rng.choice([N - 1, N + 1, 0]))
        slip, load, radius, mu = (rng.uniform(0, 1, k) for k in lengths[:4])
        valid = rng.random(lengths[4]) < 0.7
        has = bool(rng.random() < 0.8)
        w = rng.uniform(0, 40, N if rng.random() < 0.9 else N + 2)
        w[rng.random(w.shape[0]) < 0.3] = rng.choice([np.nan, np.inf, -np.inf])
        out = np.full(N, -1.0)
        code = accept_kernel(slip, load, radius, mu, valid, has, w, out)
        seen.add(code)
        if len(set(lengths)) > 1:
            want = ACCEPT_BAD_ESTIMATE
        elif not has:
            want = ACCEPT_NOT_FRESH
        elif w.shape[0] != N:
            want = ACCEPT_BAD_SPEEDS
        else:
            finite = np.isfinite(w)
            assert _bits(out) == _bits(np.where(finite, w, 0.0))
            want = ACCEPT_FRESH if bool(np.any(finite & valid)) else ACCEPT_NOT_FRESH
        assert code == want
        if want != ACCEPT_FRESH and not (want == ACCEPT_NOT_FRESH and has):
            assert np.all(out == -1.0)  # nothing written
    assert seen == {ACCEPT_BAD_ESTIMATE, ACCEPT_BAD_SPEEDS, ACCEPT_NOT_FRESH, ACCEPT_FRESH}


def test_traction_terms_equal_traction_kernel() -> None:
    rng = np.random.default_rng(5)
    f = np.asarray(TERRAIN.rolling_resistance, dtype=float)
    consts = np.array([V.mass_kg, V.rotating_mass_factor, V.air_density_kgpm3,
                       V.drag_area_m2, V.yaw_inertia_kgm2])
    declined = 0
    for _ in range(2000):
        loads = rng.uniform(0, 5e4, N)
        loads[rng.random(N) < 0.1] = np.nan
        vals = [float(rng.uniform(-30, 30)), float(rng.uniform(-3, 3)),
                float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-2, 2))]
        if rng.random() < 0.1:
            vals[int(rng.integers(4))] = float(rng.choice([np.nan, np.inf]))
        ok, terms = traction_kernel(f, loads, *vals, V.mass_kg, V.rotating_mass_factor,
                                    V.air_density_kgpm3, V.drag_area_m2, V.yaw_inertia_kgm2)
        got = traction_terms(f, loads, *vals, consts)
        assert got[0] == (1.0 if ok else 0.0)
        assert _bits(got[1:]) == _bits(terms)
        # with the estimate's intake in front (wrong lengths: no traction)
        short = bool(rng.random() < 0.1)
        arrays = [rng.uniform(0, 1, N - 1 if short else N) for _ in range(3)]
        valid = rng.random(N) < 0.5
        w = rng.uniform(0, 30, N)
        out_a, out_b = np.zeros(N), np.zeros(N)
        both = accept_and_traction(arrays[0], loads, arrays[1], arrays[2], valid, True, w,
                                   out_a, f, *vals, consts)
        code = accept_kernel(arrays[0], loads, arrays[1], arrays[2], valid, True, w, out_b)
        assert both[0] == float(code) and out_a.tobytes() == out_b.tobytes()
        assert _bits(both[1:]) == _bits(got if code >= 0 else np.zeros(7))
        declined += not ok
    assert declined > 50


def test_tail_kernel_equals_the_gate_then_the_monitor() -> None:
    rng = np.random.default_rng(9)
    gate = SafetyGate(V)
    lim = gate._limits
    consts = Pipeline(V, TERRAIN)._monitor._wheel_consts
    last_a = np.zeros(N)
    last_b = np.zeros(N)
    n_bad_seen = 0
    for _ in range(2000):
        target = rng.uniform(-2e4, 2e4, N)
        if rng.random() < 0.05:
            target[int(rng.integers(N))] = np.nan
        stale = bool(rng.random() < 0.1)
        has = bool(rng.random() < 0.8)
        w = rng.uniform(0, 40, N) if has else np.zeros(0)
        dt = float(rng.choice([0.0, 0.01, 0.05]))
        est = [rng.uniform(0.3, 0.6, N), rng.uniform(-0.1, 0.3, N), rng.uniform(0, 5e4, N),
               rng.uniform(0.2, 1.0, N)]
        est[int(rng.integers(4))][int(rng.integers(N))] = np.nan
        speed = float(rng.choice([0.0, rng.uniform(0, 30)]))
        resistance = float(rng.uniform(-1e3, 5e3))
        fuel = bool(rng.random() < 0.5)
        n_bad = gate_kernel(target, stale, w, has, lim[3], lim[0], lim[1], lim[2], last_a, dt,
                            0.25, 0.05)
        want = monitor_kernel(last_a.copy(), *est, lim[1], consts, speed, resistance, 0.9,
                              fuel, 230.0)
        got = tail_kernel(target, stale, w, has, lim, last_b, dt, 0.25, 0.05, *est, consts,
                          speed, resistance, 0.9, fuel, 230.0)
        assert got[0] == float(n_bad) and _bits(got[1:]) == _bits(want)
        assert last_a.tobytes() == last_b.tobytes()
        n_bad_seen += n_bad > 0
    assert n_bad_seen > 20


@pytest.mark.parametrize("kind", [EQUAL_TORQUE, LOAD_PROPORTIONAL, LOCKED])
def test_baseline_allocate_equals_staged_baseline_cycle(kind: int) -> None:
    rng = np.random.default_rng(11 + kind)
    work = np.zeros((N_WORK, N))
    inp, bparts, bnd = np.zeros((N_INPUT, N)), np.zeros((N_BPART, N)), np.zeros((2, N))
    codes = set()
    for k in range(600):
        p = random_problem(rng, N, rate=bool(k % 4), yaw=bool(k % 3 == 0), sided=True,
                           wheel_speeds=True)
        if k % 5 == 0:  # a bad number: the staging code comes back
            arr = p.friction.copy()
            arr[int(rng.integers(N))] = np.nan
            p = dataclasses.replace(p, friction=arr)
        if k % 7 == 0:
            p = dataclasses.replace(p, wheel_speed_radps=np.full(N + 1, 10.0))
        has_rate, prev, step = rate_inputs(p)
        w = p.wheel_speed_radps
        ws = np.zeros(0) if w is None else w
        mz = p.yaw_moment_nm
        args = (p.speed_mps, p.required_force_n, 0.0 if mz is None else mz, mz is not None,
                p.normal_load_n, p.friction, p.tire_b, p.tire_c, p.tire_e, p.rolling_radius_m,
                p.efficiency_positive, p.efficiency_negative, p.max_torque_nm, p.min_torque_nm,
                p.max_power_w, p.y_m, has_rate, prev, step)
        outs_a = [np.full(N, -7.0) for _ in range(3)] + [np.zeros(N, dtype=bool)]
        outs_b = [np.full(N, -7.0) for _ in range(3)] + [np.zeros(N, dtype=bool)]
        want = staged_baseline_cycle(*args, inp, kind, 1e-3, 0.98, w is not None, ws, bparts,
                                     bnd, *outs_a)
        got = baseline_allocate(*args, work, kind, 1e-3, 0.98, w is not None, ws, *outs_b)
        assert _bits(got) == _bits(want)
        codes.add(got[0])
        for a, b in zip(outs_a, outs_b, strict=True):
            assert a.tobytes() == b.tobytes()
        if got[0] == 0.0:
            assert work[:N_INPUT].tobytes() == inp.tobytes()
            assert work[N_INPUT + N_BPART:].tobytes() == bnd.tobytes()
    assert {0.0, 1.0, 2.0} <= codes


def test_gate_limit_block_and_step_view_follow_the_settings() -> None:
    gate = SafetyGate(V)

    def check() -> None:
        lim = gate._limits
        assert not lim.flags.writeable
        for row, arr in zip(lim, (gate._min, gate._max, gate._full_scale, gate._max_power_w),
                            strict=True):
            assert row.tobytes() == np.asarray(arr, dtype=float).tobytes()

    check()
    gate.set_limits(-0.5 * np.asarray(V.max_torque_nm), 0.7 * np.asarray(V.max_torque_nm))
    check()
    gate.set_power_limit(np.full(N, 3.3e4))
    check()
    view = gate.step_up_view(0.01)
    kept = view.copy()
    assert view.tobytes() == gate.max_step_up_nm(0.01).tobytes()
    assert gate.step_up_view(0.01) is view  # the same period: the same array
    gate.set_rates(0.5, 0.05)
    again = gate.step_up_view(0.01)
    assert again is not view and view.tobytes() == kept.tobytes()  # replaced, not written
    assert again.tobytes() == gate.max_step_up_nm(0.01).tobytes()
    gate.set_limits(-np.asarray(V.max_torque_nm), np.asarray(V.max_torque_nm))
    assert gate.step_up_view(0.01).tobytes() == gate.max_step_up_nm(0.01).tobytes()
    assert gate.step_up_view(0.07).tobytes() == gate.max_step_up_nm(0.07).tobytes()


def _corrupting(allocate: Callable[[AllocationProblem], AllocationResult],
                mode: list[str]) -> Callable[[AllocationProblem], AllocationResult]:
    """The allocator, with its torques made bad when ``mode[0]`` says so."""

    def wrapped(problem: AllocationProblem) -> AllocationResult:
        r = allocate(problem)
        t = r.torque_nm
        bad: object = {"ok": t, "nan": np.where(np.arange(N) == 2, np.nan, t),
                       "f32": t.astype(np.float32), "list": t.tolist(),
                       "short": t[:-1], "jump": np.where(np.arange(N) % 2 == 0, 2e4, -2e4),
                       "zero": np.zeros(N)}[mode[0]]
        return dataclasses.replace(r, torque_nm=bad)

    return wrapped


@pytest.mark.parametrize("strategy", ["optimal", "equal_torque", "locked"])
def test_fused_cycle_equals_the_python_path(strategy: str,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    import wheel_power_manager.pipeline as pipeline_module

    fused_intake = 0
    intake = pipeline_module.accept_and_traction

    def counted_intake(*args: object) -> tuple[float, ...]:
        nonlocal fused_intake
        fused_intake += 1
        return intake(*args)  # type: ignore[no-any-return]

    monkeypatch.setattr(pipeline_module, "accept_and_traction", counted_intake)
    rng = np.random.default_rng(17)
    cfg = PipelineSettings(strategy=strategy)
    fast, ref = Pipeline(V, TERRAIN, cfg), PythonPathPipeline(V, TERRAIN, cfg)
    mode = ["ok"]
    for p in (fast, ref):
        p.allocator.allocate = _corrupting(p.allocator.allocate, mode)  # type: ignore[method-assign]
    ran = {"tail": 0, "declined": 0}
    run = fast._tail.run

    def counted(*args: object) -> object:
        out = run(*args)  # type: ignore[arg-type]
        ran["tail" if out is not None else "declined"] += 1
        return out

    fast._tail.run = counted  # type: ignore[method-assign]
    base = fast._prior
    t = 0.0
    counts = {"safe": 0, "estop": 0, "raised": 0, "force": 0, "limits": 0, "backwards": 0,
              "frames": 0}
    for k in range(700):
        dt = float(rng.choice([0.01, 0.01, 0.01, 0.0, -0.01, 0.2, 1.0]))
        counts["backwards"] += dt < 0.0
        t += dt
        demand: Demand | None = None
        r = rng.random()
        if r < 0.85:
            demand = Demand(t_s=t, accel_x_mps2=float(rng.uniform(-2, 2)),
                            yaw_accel_radps2=float(rng.choice([0.0, rng.uniform(-1, 1)])))
        if r < 0.15:
            demand = Demand(t_s=t, force_n=float(rng.uniform(-2e4, 4e4)),
                            yaw_moment_nm=float(rng.choice([0.0, rng.uniform(-1e4, 1e4)])))
            counts["force"] += 1
        elif r < 0.18:
            demand = Demand(t_s=t, accel_x_mps2=math.nan)
        # (bad torques, and jumps the gate's rate limit holds back)
        mode[0] = str(rng.choice(["ok"] * 12 + ["nan", "f32", "list", "short"]
                                 + ["jump", "zero"] * 2))
        x = rng.random()
        disturb_gates((fast, ref), x, k)
        counts["estop"] += fast.gate.emergency_stop
        counts["limits"] += 0.02 <= x < 0.04
        est = random_estimate(base, rng)
        if rng.random() < 0.05:
            est = dataclasses.replace(est, slip=est.slip.astype(np.float32))
        if rng.random() < 0.03:
            est = dataclasses.replace(est, friction_peak=est.friction_peak[:-1])
        speeds: object = rng.uniform(0.0, 40.0, N)
        speeds[rng.random(N) < 0.05] = np.nan  # type: ignore[index]
        y = rng.random()
        if y < 0.15:
            speeds = None
        elif y < 0.2:
            speeds = np.asarray(speeds).tolist()
        elif y < 0.22:
            speeds = np.ones(N + 1)
        supply = rng.random() < 0.75
        # or a frame for the pipelines' own estimators (the same in both: the same applied
        # torques), now and then one they decline (speeds not float64) or with a gap
        sensed = None
        if not supply and rng.random() < 0.8:
            v = float(rng.uniform(0.0, 15.0))
            w: object = v / (np.asarray(V.rolling_radius_m) * 0.98) + rng.normal(0, 0.1, N)
            if rng.random() < 0.1:
                w = np.asarray(w).tolist()
            sensed = SensorFrame(t_s=t, wheel_speed_radps=w,  # type: ignore[arg-type]
                                 wheel_torque_nm=np.full(N, np.nan),
                                 accel_mps2=np.array([float(rng.uniform(-1, 1)), 0.0, 9.81]),
                                 gyro_radps=np.zeros(3), ground_speed_mps=v)
            counts["frames"] += 1
        outs, errors = [], []
        for p in (fast, ref):
            try:
                if supply:
                    p.supply_estimate(t, est, speeds)  # type: ignore[arg-type]
                outs.append(p.step(t, sensed, demand))
                errors.append(None)
            except InputError as exc:
                outs.append(None)
                errors.append(str(exc))
        assert errors[0] == errors[1]
        assert (fast._estimate is None) == (ref._estimate is None)
        if outs[1] is None:
            counts["raised"] += 1
            continue
        a, b = outs
        assert_same(a, b, "CycleOutput")
        assert _untimed(a.diagnostics) == _untimed(b.diagnostics)
        assert np.all(np.isfinite(a.command.torque_nm))
        counts["safe"] += a.command.safe_state
        assert fast.gate._last.tobytes() == ref.gate._last.tobytes()
        assert fast.gate._last_t_s == ref.gate._last_t_s
        assert fast._wheel_rx_t_s == ref._wheel_rx_t_s
    assert all(v > 0 for v in counts.values()), counts
    assert ran["tail"] > 300 and ran["declined"] > 20, ran
    assert fused_intake > 50


def test_a_declined_tail_leaves_the_gate_as_it_was() -> None:
    p = Pipeline(V, TERRAIN)
    out = p.step(0.0, None, Demand(t_s=0.0, accel_x_mps2=0.5))
    gate = p.gate
    before = (gate._last.tobytes(), gate._last_t_s)
    for bad in (np.ones(N, dtype=np.float32), np.ones(N).tolist(), np.ones(N + 1),
                np.ones((N, 1))):
        got = p._tail.run(gate, 0.5, bad, None, out.estimate, 0.0, True, True)  # type: ignore[arg-type]
        assert got is None and (gate._last.tobytes(), gate._last_t_s) == before
    odd = dataclasses.replace(out.estimate, slip=out.estimate.slip.astype(np.float32))
    assert p._tail.run(gate, 0.5, np.ones(N), None, odd, 0.0, True, True) is None
    assert (gate._last.tobytes(), gate._last_t_s) == before
    assert p._accept_fast(0.5, odd, None, True) == (False, None) and p._estimate is None
