"""The optimal allocator against the independent reference optimum (test_alloc_reference)
over random problems, and its constraints: demand, bounds, yaw, braking, rate and power."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_alloc_reference import (
    PEAK_MARGIN,
    Batch,
    loss_w,
    problem_of,
    random_batch,
    reference_optimum,
    reference_with_yaw,
    upper_slip,
)

from wheel_power_manager.allocation import AllocatorSettings, build_problem, make_allocator
from wheel_power_manager.allocation.qp import OptimalAllocator
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core import tire
from wheel_power_manager.core.loads import normal_loads_n
from wheel_power_manager.core.types import AllocationProblem, AllocationStatus

N_FEASIBLE = 1500
N_INFEASIBLE = 500
# OSQP's wall-clock limit is a real-time safety net; on a shared CI machine a descheduled
# test process would hit it and the result would depend on the load.  These tests check the
# algorithm, so they give it room (the limit's own path is covered by the resume logic).
SETTINGS = AllocatorSettings(osqp_time_limit_s=1.0)


def _one(bt: Batch, k: int) -> Batch:
    return Batch(*(getattr(bt, f)[k:k + 1] for f in Batch.__dataclass_fields__))


def _capacity(bt: Batch) -> np.ndarray:
    s_hi = upper_slip(bt)
    f_hi = np.where(bt.mask, tire.force_n(s_hi, bt.load, bt.mu, bt.b, bt.c, bt.e), 0.0)
    return np.asarray(f_hi)


@pytest.fixture(scope="module")
def feasible_runs() -> list[tuple[AllocationProblem, np.ndarray, float, float, object]]:
    """(problem, per-wheel max force, allocator loss, reference loss, result) per problem."""
    rng = np.random.default_rng(2024)
    bt = random_batch(rng, N_FEASIBLE)
    f_hi = _capacity(bt)
    demand = rng.uniform(0.01, 0.99, size=N_FEASIBLE) * f_hi.sum(axis=1)
    f_ref, _ = reference_optimum(bt, demand)
    allocators: dict[int, OptimalAllocator] = {}
    runs = []
    for k in range(N_FEASIBLE):
        n = int(bt.mask[k].sum())
        alloc = allocators.setdefault(n, OptimalAllocator(n, SETTINGS))
        alloc.reset()  # every problem cold: the hardest case for the in-cycle iteration
        prob = problem_of(bt, k, demand[k])
        res = alloc.allocate(prob)
        padded = np.zeros(bt.mask.shape[1])
        padded[:n] = res.force_n
        one = _one(bt, k)
        runs.append((prob, f_hi[k, :n], float(loss_w(padded[None], one)[0]),
                     float(loss_w(f_ref[k:k + 1], one)[0]), res))
    return runs


def test_loss_within_half_a_percent_of_the_reference(feasible_runs: list) -> None:
    gaps = np.array([(la - lr) / lr for _, _, la, lr, _ in feasible_runs])
    assert np.all(gaps <= 0.005), f"worst gap {gaps.max():.4%}"
    # The reference is exact: the allocator cannot be meaningfully better than it.
    assert np.all(gaps >= -1e-5), f"allocator below the reference by {gaps.min():.3%}"


def test_demand_met_and_limits_held(feasible_runs: list) -> None:
    n_wheels = set()
    for prob, f_hi, _, _, res in feasible_runs:
        n_wheels.add(prob.n_wheels)
        assert res.status is AllocationStatus.OPTIMAL, res.message
        assert abs(res.total_force_n - prob.required_force_n) <= 1e-3 * prob.required_force_n
        assert np.all(np.isfinite(res.torque_nm)) and np.all(np.isfinite(res.force_n))
        assert np.all(np.isfinite(res.slip))
        for x in (res.slip_loss_w, res.driveline_loss_w, res.slip_efficiency,
                  res.driveline_efficiency, res.p_x, res.p_mu):
            assert np.isfinite(x)
        tol = 1e-6 * (1.0 + f_hi)
        assert np.all(res.force_n <= f_hi + tol + 1e-3)
        assert np.all(res.force_n >= -1e-6)
        assert np.all(res.force_n <= prob.friction * prob.normal_load_n)
        assert np.all(res.torque_nm <= prob.max_torque_nm * (1 + 1e-9))
        v_t = prob.speed_mps / (1.0 - res.slip)
        assert np.all(np.abs(res.force_n * v_t) <= prob.max_power_w * (1 + 1e-6) + 1e-6)
    assert min(n_wheels) == 4 and max(n_wheels) == 32


def test_infeasible_demands_deliver_the_maximum_traction() -> None:
    rng = np.random.default_rng(99)
    bt = random_batch(rng, N_INFEASIBLE)
    cap = _capacity(bt).sum(axis=1)
    demand = cap * rng.uniform(1.02, 3.0, size=N_INFEASIBLE)
    allocators: dict[int, OptimalAllocator] = {}
    for k in range(N_INFEASIBLE):
        n = int(bt.mask[k].sum())
        alloc = allocators.setdefault(n, OptimalAllocator(n, SETTINGS))
        alloc.reset()
        res = alloc.allocate(problem_of(bt, k, demand[k]))
        assert res.status is AllocationStatus.SATURATED, res.message
        assert res.total_force_n >= 0.99 * cap[k]
        assert res.total_force_n <= cap[k] * (1 + 1e-6) + 1e-3
        assert res.unallocated_force_n == pytest.approx(demand[k] - res.total_force_n)
        assert np.any(res.saturated)
        assert res.p_x < 0.0 and np.all(np.isfinite(res.torque_nm))


def _truck_problem(**kw: object) -> AllocationProblem:
    v = load_vehicle("man_10t_8x8")
    args: dict[str, object] = dict(speed_mps=5.0, required_force_n=40000.0,
                                   normal_load_n=normal_loads_n(v), friction=0.8,
                                   tire_b=10.0, tire_c=1.9, tire_e=0.97)
    args.update(kw)
    return build_problem(v, **args)  # type: ignore[arg-type]


def test_warm_start_converges_in_one_qp_on_a_repeated_problem() -> None:
    mu = np.array([0.9, 0.9, 0.4, 0.9, 0.2, 0.9, 0.9, 0.6])
    prob = _truck_problem(friction=mu)
    alloc = make_allocator("optimal", 8)
    first = alloc.allocate(prob)
    second = alloc.allocate(prob)
    assert second.iterations == 1
    np.testing.assert_allclose(second.force_n, first.force_n, rtol=1e-4, atol=1.0)
    alloc.reset()
    third = alloc.allocate(prob)
    np.testing.assert_allclose(third.force_n, first.force_n, rtol=1e-4, atol=1.0)


def test_yaw_moment_is_met_alongside_the_total_force() -> None:
    prob = _truck_problem(yaw_moment_nm=6000.0)
    res = make_allocator("optimal", 8).allocate(prob)
    assert res.status is AllocationStatus.OPTIMAL, res.message
    assert res.total_force_n == pytest.approx(40000.0, rel=1e-4)
    assert res.yaw_moment_nm == pytest.approx(6000.0, abs=60.0)
    left, right = res.force_n[0::2].sum(), res.force_n[1::2].sum()
    assert left > right


def test_braking_uses_negative_forces_on_every_wheel() -> None:
    prob = _truck_problem(required_force_n=-30000.0)
    res = make_allocator("optimal", 8).allocate(prob)
    assert res.status is AllocationStatus.OPTIMAL, res.message
    assert res.total_force_n == pytest.approx(-30000.0, rel=1e-4)
    assert np.all(res.force_n <= 1e-6) and np.all(res.slip <= 0.0)
    assert res.total_loss_w > 0.0


def test_rate_limit_from_the_previous_command() -> None:
    prev = np.full(8, 500.0)
    prob = _truck_problem(previous_torque_nm=prev, max_torque_step_nm=200.0)
    res = make_allocator("optimal", 8).allocate(prob)
    assert np.all(np.abs(res.torque_nm - prev) <= 200.0 + 1e-6)
    assert res.status is AllocationStatus.SATURATED  # 8 × 700 N·m / 0.6 m < 40 kN
    assert np.all(res.saturated)


def test_power_limit_binds_at_speed() -> None:
    # 60 kW per wheel at 20 m/s is about 3 kN: 40 kN needs more than the wheels may give.
    prob = _truck_problem(speed_mps=20.0)
    res = make_allocator("optimal", 8).allocate(prob)
    v_t = 20.0 / (1.0 - res.slip)
    assert np.all(res.force_n * v_t <= 60000.0 * (1 + 1e-6))
    assert res.status is AllocationStatus.SATURATED
    assert res.total_force_n >= 0.99 * 8 * 60000.0 / (20.0 / (1.0 - res.slip.max()))


def test_standstill_is_well_defined() -> None:
    res = make_allocator("optimal", 8).allocate(_truck_problem(speed_mps=0.0))
    assert res.status is AllocationStatus.OPTIMAL, res.message
    assert res.total_force_n == pytest.approx(40000.0, rel=1e-4)
    assert res.total_loss_w == 0.0  # no speed, no power: the floor only shapes the split
    moving = make_allocator("optimal", 8).allocate(_truck_problem(speed_mps=0.5))
    np.testing.assert_allclose(res.force_n, moving.force_n, rtol=1e-3, atol=5.0)


def test_non_driven_wheels_get_no_torque() -> None:
    v = load_vehicle("man_10t_8x8")
    axles = tuple(dataclasses.replace(a, driven=(i < 2)) for i, a in enumerate(v.axles))
    front_only = dataclasses.replace(v, axles=axles)
    prob = build_problem(front_only, speed_mps=5.0, required_force_n=20000.0,
                         normal_load_n=normal_loads_n(v), friction=0.8, tire_b=10.0,
                         tire_c=1.9, tire_e=0.97)
    res = make_allocator("optimal", 8).allocate(prob)
    assert res.status is AllocationStatus.OPTIMAL, res.message
    assert np.all(res.torque_nm[4:] == 0.0) and np.all(res.force_n[4:] == 0.0)
    assert res.total_force_n == pytest.approx(20000.0, rel=1e-4)


def test_public_wrapper_and_fast_path_agree() -> None:
    prob = _truck_problem(friction=np.array([0.9, 0.3, 0.9, 0.9, 0.5, 0.9, 0.9, 0.9]))
    fast = OptimalAllocator(8)
    slow = OptimalAllocator(8, use_fast_path=False)
    assert fast._solver.fast_path and not slow._solver.fast_path
    a, b = fast.allocate(prob), slow.allocate(prob)
    np.testing.assert_allclose(a.force_n, b.force_n, rtol=1e-6, atol=1e-3)


def test_own_residual_check_rejects_and_falls_back() -> None:
    # A negative residual tolerance makes every result fail the allocator's own Σ F check.
    strict = AllocatorSettings(force_residual_abs_n=-1.0)
    prob = _truck_problem()
    res = OptimalAllocator(8, strict).allocate(prob)
    assert res.status is AllocationStatus.FALLBACK
    assert "misses the target" in res.message
    np.testing.assert_allclose(res.force_n, 40000.0 * prob.normal_load_n / prob.normal_load_n.sum())
    assert AllocatorSettings().peak_margin == PEAK_MARGIN


N_YAW = 240


def test_yaw_demand_against_the_reference_with_both_equalities() -> None:
    """Random problems with a yaw moment demanded, each solved cold with the two-multiplier
    structured start and with OSQP alone (structured_start=False): against the exact
    reference both are within 10⁻⁴ of its loss (the yaw row is a heavily weighted soft
    constraint, so slightly below it is possible), the start no worse than OSQP alone, and
    the start needs far fewer ADMM iterations."""
    rng = np.random.default_rng(77)
    bt = random_batch(rng, N_YAW, n_max=16)
    f_hi = _capacity(bt)
    demand = rng.uniform(0.2, 0.8, size=N_YAW) * f_hi.sum(axis=1)
    mz = 0.1 * demand * rng.uniform(-1.0, 1.0, size=N_YAW)
    y = np.tile([1.0, -1.0], 8)
    f_ref = reference_with_yaw(bt, demand, y, mz)
    ym = np.where(bt.mask, y[None, :], 0.0)
    exact = np.abs((f_ref * ym).sum(axis=1) - mz) < 1e-6 * demand
    gaps: dict[bool, list[float]] = {True: [], False: []}
    admm = {True: 0, False: 0}
    for structured in (True, False):
        settings = dataclasses.replace(SETTINGS, structured_start=structured)
        allocators: dict[int, OptimalAllocator] = {}
        for k in map(int, np.flatnonzero(exact)):
            n = int(bt.mask[k].sum())
            alloc = allocators.setdefault(n, OptimalAllocator(n, settings))
            alloc.reset()
            prob = dataclasses.replace(problem_of(bt, k, demand[k]),
                                       yaw_moment_nm=float(mz[k]))
            res = alloc.allocate(prob)
            assert res.status is AllocationStatus.OPTIMAL, res.message
            assert abs(res.total_force_n - demand[k]) <= 1e-3 * demand[k]
            assert abs(res.yaw_moment_nm - mz[k]) <= 1e-2 * demand[k]
            admm[structured] += int(res.message.split(" OSQP iterations")[0].split()[-1])
            padded = np.zeros(bt.mask.shape[1])
            padded[:n] = res.force_n
            one = _one(bt, k)
            lr = float(loss_w(f_ref[k:k + 1], one)[0])
            gaps[structured].append((float(loss_w(padded[None], one)[0]) - lr) / lr)
    assert exact.sum() >= 150
    new, old = np.array(gaps[True]), np.array(gaps[False])
    assert new.max() <= 1e-4, f"worst gap {new.max():.2e}"
    assert new.min() >= -1e-3  # the yaw moment missed by ≤ 1 % of the force, see above
    assert new.max() <= old.max() + 1e-6 and np.median(np.abs(new)) <= \
        np.median(np.abs(old)) + 1e-7
    assert admm[True] * 5 < admm[False]


def test_unreachable_yaw_moment_and_force_are_both_reported() -> None:
    """A yaw demand beyond what the wheels can give, in mobility mode (SATURATED, the
    missing force and the missing yaw moment both reported) and with a feasible force (the
    yaw moment yields, the force is delivered, and the status still says SATURATED: the
    demand was not met); limits held."""
    mu = np.array([0.9, 0.3, 0.9, 0.3, 0.9, 0.3, 0.9, 0.3])
    for demand, mz in ((1e6, 4e5), (40000.0, 2e5), (1e6, -4e5)):
        prob = _truck_problem(friction=mu, required_force_n=demand, yaw_moment_nm=mz)
        res = OptimalAllocator(8, SETTINGS).allocate(prob)
        assert abs(res.unallocated_yaw_moment_nm) > 1e3
        assert res.unallocated_yaw_moment_nm == pytest.approx(mz - res.yaw_moment_nm)
        assert np.sign(res.unallocated_yaw_moment_nm) == np.sign(mz)
        assert res.status is AllocationStatus.SATURATED, res.message
        assert "yaw moment" in res.message
        if demand > 1e5:
            assert res.unallocated_force_n > 1e3
        else:
            assert res.total_force_n == pytest.approx(demand, rel=1e-4)
        assert res.unallocated_force_n == pytest.approx(demand - res.total_force_n, abs=1e-6)
        assert np.all(np.isfinite(res.torque_nm))
        assert np.all(np.abs(res.force_n) <= mu * prob.normal_load_n * (1 + 1e-9))


def test_yaw_demand_is_deterministic() -> None:
    """The same yaw problem solved cold twice, and by two allocators, gives the same bits."""
    mu = np.array([0.9, 0.9, 0.4, 0.9, 0.2, 0.9, 0.9, 0.6])
    prob = _truck_problem(friction=mu, yaw_moment_nm=-8000.0)
    a, b = OptimalAllocator(8), OptimalAllocator(8)
    first = a.allocate(prob)
    a.reset()
    again = a.allocate(prob)
    other = b.allocate(prob)
    for res in (again, other):
        assert np.array_equal(res.force_n, first.force_n)
        assert np.array_equal(res.torque_nm, first.torque_nm)
        assert res.status is first.status
