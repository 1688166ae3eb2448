"""OSQP through its C API (osqp_native.py) and the compiled cycle that calls it
(native_kernels.py) give what the pybind workspace and qp.py's Python loop give, bit for
bit, on ordinary cycles and on every rare branch the kernel hands back to Python."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from alloc_problems import assert_same_result, random_problem

from wheel_power_manager.allocation import osqp_native
from wheel_power_manager.allocation.native_kernels import native_cycle
from wheel_power_manager.allocation.osqp_native import NativeOsqp, NativeUnavailableError
from wheel_power_manager.allocation.osqp_workspace import OsqpWorkspace
from wheel_power_manager.allocation.qp import OptimalAllocator
from wheel_power_manager.allocation.qp_layout import qp_layout
from wheel_power_manager.allocation.settings import AllocatorSettings
from wheel_power_manager.core.types import AllocationProblem

SETTINGS = dict(verbose=False, warm_starting=True, polishing=False, max_iter=60,
                time_limit=1e-2, eps_abs=1e-6, eps_rel=1e-6, adaptive_rho=True,
                adaptive_rho_interval=25, check_termination=1, scaling=0)


_same_result = assert_same_result


def _same_state(a: OptimalAllocator, b: OptimalAllocator) -> None:
    assert a._warm == b._warm
    for name in ("_last_f", "_last_m", "_y_cached", "_yhat", "_a_data"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name


def test_c_api_workspace_equals_the_pybind_workspace() -> None:
    n = 6
    lay = qp_layout(n)
    data = (lay.P, np.zeros(lay.n_vars), lay.A, np.zeros(lay.n_rows), np.ones(lay.n_rows))
    pyb = OsqpWorkspace(*data, **SETTINGS)
    nat = NativeOsqp(*data, **SETTINGS)
    assert pyb.fast_path and nat.fast_path
    rng = np.random.default_rng(11)
    statuses = set()
    for k in range(80):
        q = rng.normal(size=lay.n_vars)
        px = rng.uniform(0.1, 3.0, lay.n_vars)
        lo = -rng.uniform(0.0, 2.0, lay.n_rows)
        hi = rng.uniform(0.0, 2.0, lay.n_rows)
        lo[0] = hi[0] = rng.uniform(-1.0, 1.0)
        for ws in (pyb, nat):
            ws.update_qp(q, lo, hi, px)
        if k % 3 == 0:
            x0, y0 = rng.normal(size=lay.n_vars), rng.normal(size=lay.n_rows)
            for ws in (pyb, nat):
                ws.warm_start(x0, y0)
        if k % 7 == 0:
            ax = lay.a_data.copy()
            ax[lay.y_idx_p] = rng.normal(size=n)
            for ws in (pyb, nat):
                ws.update(Ax=ax)
        ra, rb = pyb.solve(), nat.solve()
        assert ra[:2] == rb[:2]
        statuses.add(ra[0])
        xa, xb = pyb.x, nat.x
        assert xa is not None and xa.tobytes() == xb.tobytes()
        # the addresses the kernel reads hold what the workspace reports
        assert nat.info.status_val == ra[0] and nat.info.iter == ra[1]
    assert len(statuses) >= 2  # solved and stopped at max_iter, at least
    nat.close()
    nat.close()  # idempotent


def test_setup_refuses_an_unknown_setting() -> None:
    lay = qp_layout(2)
    with pytest.raises(ValueError):
        NativeOsqp(lay.P, np.zeros(lay.n_vars), lay.A, np.zeros(lay.n_rows),
                   np.ones(lay.n_rows), no_such_setting=1)


def _sequence(rng: np.random.Generator, n: int, length: int) -> list[AllocationProblem]:
    """Slowly moving operating points (the warm starts matter), a new problem now and
    then, with and without rate limits and yaw demands."""
    out = []
    prob = random_problem(rng, n, rate=True, sided=True)
    for k in range(length):
        if k % 20 == 0:
            prob = random_problem(rng, n, rate=bool(k % 3), yaw=bool(k % 2), sided=True)
        prob = dataclasses.replace(
            prob, required_force_n=prob.required_force_n + float(rng.normal(0.0, 400.0)),
            normal_load_n=prob.normal_load_n * rng.uniform(0.98, 1.02, n))
        out.append(prob)
    return out


def _compare(settings: AllocatorSettings, n: int, seed: int, length: int) -> list[str]:
    native = OptimalAllocator(n, settings)
    pybind = OptimalAllocator(n, settings, use_native=False)
    assert native._native is not None and isinstance(native._solver, NativeOsqp)
    assert pybind._native is None and isinstance(pybind._solver, OsqpWorkspace)
    messages = []
    for prob in _sequence(np.random.default_rng(seed), n, length):
        a, b = native.allocate(prob), pybind.allocate(prob)
        _same_result(a, b)
        _same_state(native, pybind)
        messages.append(a.message)
    return messages


@pytest.mark.parametrize("n", [4, 8])
def test_compiled_cycle_equals_the_python_loop(n: int) -> None:
    messages = _compare(AllocatorSettings(), n, 61 + n, 300)
    assert sum("mobility mode" in m for m in messages) > 10
    assert sum(m.endswith("1 QP(s), 1 OSQP iterations") for m in messages) > 30


def test_compiled_cycle_equals_the_python_loop_without_structured_start() -> None:
    _compare(AllocatorSettings(structured_start=False), 6, 67, 200)


def test_rare_branches_equal_the_python_loop() -> None:
    # Few OSQP iterations and passes: unfinished QPs (resumed, the last finished point
    # kept, out of passes), and points left above a power limit (the hold).
    messages: list[str] = []
    for k, cfg in enumerate((AllocatorSettings(osqp_max_iter=2, max_relinearisations=3),
                             AllocatorSettings(osqp_max_iter=1, max_relinearisations=2,
                                               structured_start=False),
                             AllocatorSettings(max_relinearisations=1),
                             AllocatorSettings(osqp_max_iter=3, iterate_tolerance=1e-4,
                                               bound_tolerance_n=0.0))):
        messages += _compare(cfg, 6, 71 + k, 150)
    for fragment in ("unfinished (max iter reached), resumed", "kept the last finished",
                     "not converged in", "power limit held", "outside the bounds at wheel"):
        assert any(fragment in m for m in messages), fragment


def test_fallbacks_equal_the_python_loop() -> None:
    # A negative residual tolerance fails every final check (the fallback after the
    # kernel's finish); a tiny time limit stops OSQP (status handled in the kernel).
    msgs = _compare(AllocatorSettings(force_residual_abs_n=-1.0), 4, 73, 40)
    assert all(m.startswith("fallback: Σ F misses the target") for m in msgs)
    _compare(AllocatorSettings(osqp_time_limit_s=1e-9), 4, 79, 40)


def test_declined_problems_take_the_python_path_on_the_same_solver() -> None:
    # Lists and float32 arrays are refused by the kernel's types: the stepwise path runs
    # on the C-API workspace and must still agree with the pybind allocator.
    rng = np.random.default_rng(83)
    native = OptimalAllocator(6)
    pybind = OptimalAllocator(6, use_native=False)
    for k, prob in enumerate(_sequence(rng, 6, 80)):
        if k % 3 == 1:
            prob = dataclasses.replace(prob, friction=prob.friction.tolist())
        elif k % 3 == 2:
            prob = dataclasses.replace(prob, tire_b=prob.tire_b.astype(np.float32))
        _same_result(native.allocate(prob), pybind.allocate(prob))
        _same_state(native, pybind)


def test_without_the_c_api_the_pybind_workspace_is_used(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def missing() -> None:
        raise NativeUnavailableError("not exported")

    monkeypatch.setattr(osqp_native, "_library", missing)
    alloc = OptimalAllocator(4)
    assert alloc._native is None and isinstance(alloc._solver, OsqpWorkspace)
    ref = OptimalAllocator(4, use_native=False)
    for prob in _sequence(np.random.default_rng(89), 4, 30):
        _same_result(alloc.allocate(prob), ref.allocate(prob))


def test_the_compiled_cycle_is_cached_on_disk() -> None:
    # The OSQP calls go through addresses passed at run time (no ctypes objects as
    # globals, which numba refuses to cache): the kernel has an on-disk cache entry.
    cache = native_cycle._cache
    assert type(cache).__name__ == "FunctionCache"
    index = Path(cache._cache_path)
    assert any(p.name.startswith("native_kernels.native_cycle") for p in index.iterdir())


def test_numpy_and_integer_scalars_give_the_python_loop_result() -> None:
    # The result's scalars keep the types the problem's scalars give (compose's Python
    # arithmetic), on the compiled cycle too.
    native = OptimalAllocator(4)
    pybind = OptimalAllocator(4, use_native=False)
    for k, prob in enumerate(_sequence(np.random.default_rng(97), 4, 60)):
        if k % 3 == 1:
            prob = dataclasses.replace(prob, required_force_n=np.float64(prob.required_force_n))
        elif k % 3 == 2:
            prob = dataclasses.replace(prob, required_force_n=int(prob.required_force_n),
                                       yaw_moment_nm=None if prob.yaw_moment_nm is None
                                       else np.float64(prob.yaw_moment_nm))
        a, b = native.allocate(prob), pybind.allocate(prob)
        _same_result(a, b)
        _same_state(native, pybind)


@pytest.mark.parametrize("n", [1, 3, 8, 32])
def test_the_kernel_layout_assumptions_hold(n: int) -> None:
    # native_cycle computes the QP's sizes and the yaw row's places in A from n.
    lay = qp_layout(n)
    assert (lay.n_vars, lay.n_rows, lay.a_data.shape[0]) == (2 * n + 2, 3 * n + 4, 8 * n + 4)
    assert np.array_equal(lay.y_idx_p, 4 * np.arange(n) + 1)
    assert np.array_equal(lay.y_idx_m, 4 * n + 4 * np.arange(n) + 1)


def test_a_closed_solver_is_never_touched_again() -> None:
    """After close() the solver's memory is freed: every use raises instead of reading it
    (the compiled cycle included), so a program error cannot become a wild read."""
    alloc = OptimalAllocator(8)
    problem = random_problem(np.random.default_rng(5), 8, rate=True, sided=True)
    alloc.allocate(problem)
    native = alloc._native
    assert native is not None and native.is_open
    native.close()
    assert not native.is_open
    with pytest.raises(RuntimeError, match="after close"):
        alloc.allocate(problem)
    with pytest.raises(RuntimeError, match="after close"):
        native.solve()
    with pytest.raises(RuntimeError, match="after close"):
        _ = native.x
    native.close()  # twice is harmless
