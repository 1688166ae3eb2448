"""The allocators' fused first kernel call (fused_kernels.py) gives what the step-by-step
path (staging, then the cycle's kernels) gives, bit for bit, and declines every problem
that does not stage cleanly without touching the allocator's state."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from alloc_problems import assert_same_result, random_problem

from wheel_power_manager.allocation import make_allocator
from wheel_power_manager.allocation.baselines import _Baseline
from wheel_power_manager.allocation.qp import OptimalAllocator
from wheel_power_manager.allocation.sqp_kernels import after_qp, prepare_qp
from wheel_power_manager.core.types import AllocationProblem, AllocationResult
from wheel_power_manager.errors import InputError

N = 6
FIELDS = ("normal_load_n", "friction", "tire_b", "tire_c", "tire_e", "rolling_radius_m",
          "efficiency_positive", "efficiency_negative", "max_torque_nm", "min_torque_nm",
          "max_power_w", "y_m", "previous_torque_nm", "max_torque_step_nm")


def _problem(rng: np.random.Generator, rate: bool = True, yaw: bool = False
             ) -> AllocationProblem:
    return random_problem(rng, N, rate=rate, yaw=yaw, sided=True, wheel_speeds=True)


def _odd(rng: np.random.Generator, prob: AllocationProblem) -> AllocationProblem:
    """Problems the fused call must decline: bad numbers, lists, float32, read-only arrays,
    wheel speeds of another length or type."""
    kind = int(rng.integers(6))
    present = [f for f in FIELDS if getattr(prob, f) is not None]
    field = present[int(rng.integers(len(present)))]
    arr = np.array(getattr(prob, field), dtype=float)
    if kind == 0:
        arr[int(rng.integers(N))] = (np.nan, np.inf, -1.0, 1e300)[int(rng.integers(4))]
        return dataclasses.replace(prob, **{field: arr})  # type: ignore[arg-type]
    if kind == 1:
        return dataclasses.replace(prob, **{field: arr.tolist()})  # type: ignore[arg-type]
    if kind == 2:
        return dataclasses.replace(prob, **{field: arr.astype(np.float32)})  # type: ignore[arg-type]
    if kind == 3:
        arr.setflags(write=False)
        return dataclasses.replace(prob, **{field: arr})  # type: ignore[arg-type]
    if kind == 4:
        return dataclasses.replace(prob, wheel_speed_radps=np.full(N, 10.0).tolist())
    return dataclasses.replace(prob, wheel_speed_radps=np.full(N + 1, 10.0))


_same_result = assert_same_result


def _outcome(fn: Any, prob: AllocationProblem) -> AllocationResult | str:
    try:
        return fn(prob)  # type: ignore[no-any-return]
    except (InputError, ValueError, TypeError) as exc:
        return f"{type(exc).__name__}: {exc}"


def _same_outcome(a: AllocationResult | str, b: AllocationResult | str) -> None:
    """The same result bit for bit, or the same error."""
    if isinstance(a, str) or isinstance(b, str):
        assert a == b
    else:
        _same_result(a, b)


@pytest.mark.parametrize("strategy", ["equal_torque", "load_proportional", "locked"])
def test_baseline_fused_cycle_equals_the_stepwise_path(strategy: str) -> None:
    rng = np.random.default_rng(41)
    fused = make_allocator(strategy, N)
    stepwise = make_allocator(strategy, N)
    assert isinstance(fused, _Baseline) and isinstance(stepwise, _Baseline)
    odd = 0
    for k in range(400):
        prob = _problem(rng, rate=bool(k % 4), yaw=bool(k % 3 == 0))
        if k % 3 == 1:
            prob = _odd(rng, prob)
            odd += 1
        _same_outcome(_outcome(fused.allocate, prob),
                      _outcome(stepwise._allocate_stepwise, prob))
    assert odd > 100


def test_optimal_fused_setup_equals_the_stepwise_path() -> None:
    # Two allocators see the same sequence (their warm starts and caches evolve alike):
    # one takes the fused call whenever it can, the other always the stepwise path.
    rng = np.random.default_rng(43)
    fused = OptimalAllocator(N)
    stepwise = OptimalAllocator(N)
    prob = _problem(rng)
    declined = 0
    for k in range(300):
        if k % 25 == 0:
            prob = _problem(rng, rate=bool(k % 2), yaw=bool(k % 3))
        # A slowly moving operating point (the warm start matters), now and then odd.
        prob = dataclasses.replace(prob, required_force_n=prob.required_force_n
                                   + float(rng.normal(0.0, 300.0)),
                                   normal_load_n=prob.normal_load_n
                                   * rng.uniform(0.99, 1.01, N))
        this = _odd(rng, prob) if k % 7 == 3 else prob
        declined += this is not prob
        _same_outcome(_outcome(fused.allocate, this),
                      _outcome(stepwise._allocate_stepwise, this))
        assert fused._warm == stepwise._warm
        assert np.array_equal(fused._y_cached, stepwise._y_cached, equal_nan=True)
        assert np.array_equal(fused._last_f, stepwise._last_f)
    assert declined > 30


def test_optimal_fused_call_declines_without_touching_the_state() -> None:
    rng = np.random.default_rng(53)
    alloc = OptimalAllocator(N)
    alloc.allocate(_problem(rng))

    def state() -> dict[str, np.ndarray]:
        # Everything but the staging block, which a declined call may have written.
        return {k: np.copy(v) for k, v in vars(alloc).items()
                if isinstance(v, np.ndarray) and k != "_inp"}

    before = state()
    warm = alloc._warm
    n_declined = 0
    for _ in range(200):
        prob = _odd(rng, _problem(rng))
        if alloc._stage_and_set_up(prob) is None:
            n_declined += 1
            assert alloc._warm == warm
            for k, v in state().items():
                assert np.array_equal(v, before[k], equal_nan=True), k
        else:  # it staged (a harmless odd value): the setup ran, the state moved on
            before = state()
    assert n_declined > 100


def _separate_prepare_and_start(model: Any, f0: Any, bnd: Any, f_ref: float, y_ref: float,
                                demand: float, has_yaw: bool, yaw_moment: float,
                                yaw_weight: float, structured: bool, px: Any, q: Any,
                                lower: Any, upper: Any, yhat: Any, x0: Any, y0: Any,
                                try_start: bool, f1: Any, m1: Any, con: Any, tol_far: float,
                                bparts: Any, has_power: bool, has_rate: bool, scratch: Any,
                                bnd_next: Any) -> tuple[float, ...]:
    """The SQP pass's start as it was: prepare_qp, then after_qp as a separate call."""
    target, started = prepare_qp(model, f0, bnd, f_ref, y_ref, demand, has_yaw, yaw_moment,
                                 yaw_weight, structured, px, q, lower, upper, yhat, x0, y0)
    calls["start"] += 1
    if not (started > 0.0 and try_start):
        return target, started, np.nan, np.nan, np.nan, np.nan
    calls["after"] += 1
    return (target, started, *after_qp(x0, True, f0, f1, model, m1, con, bnd, target, f_ref,
                                       tol_far, px, bparts, has_power, has_rate, demand,
                                       scratch, bnd_next))


calls = {"start": 0, "after": 0}


@pytest.mark.parametrize("structured", [True, False])
def test_fused_prepare_and_start_equals_the_separate_kernels(
        structured: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    from wheel_power_manager.allocation import qp as qp_module
    from wheel_power_manager.allocation.fused_kernels import prepare_and_start
    from wheel_power_manager.allocation.settings import AllocatorSettings

    rng = np.random.default_rng(47)
    cfg = AllocatorSettings(structured_start=structured)
    # The Python SQP loop (qp.py), where prepare_and_start is looked up per pass: not the
    # compiled cycle (native_kernels.py), which calls the fused kernel directly.
    fused = OptimalAllocator(N, cfg, use_native=False)
    separate = OptimalAllocator(N, cfg, use_native=False)
    calls.update(start=0, after=0)
    prob = _problem(rng)
    for k in range(300):
        if k % 25 == 0:
            prob = _problem(rng, rate=bool(k % 2), yaw=bool(k % 3))
        prob = dataclasses.replace(prob, required_force_n=prob.required_force_n
                                   + float(rng.normal(0.0, 300.0)))
        this = _odd(rng, prob) if k % 11 == 5 else prob
        monkeypatch.setattr(qp_module, "prepare_and_start", prepare_and_start)
        a = _outcome(fused.allocate, this)
        monkeypatch.setattr(qp_module, "prepare_and_start", _separate_prepare_and_start)
        _same_outcome(a, _outcome(separate.allocate, this))
        assert fused._warm == separate._warm
        assert np.array_equal(fused._last_f, separate._last_f)
        assert np.array_equal(fused._last_m, separate._last_m)
    assert calls["start"] > 300
    # the structured start was tried (and so the fused after_qp ran) only when enabled
    assert (calls["after"] > 100) if structured else (calls["after"] == 0)
