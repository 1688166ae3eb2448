"""What the paper says about the split (design.md §1), checked on the allocators, and the
baselines' own behaviour (open differentials, fixed ratio, locked axles)."""

from __future__ import annotations

import numpy as np
import pytest

from wheel_power_manager.allocation import STRATEGIES, build_problem, make_allocator
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core import efficiency
from wheel_power_manager.core.loads import normal_loads_n
from wheel_power_manager.core.types import AllocationProblem, AllocationStatus
from wheel_power_manager.errors import InputError

TRUCK = load_vehicle("man_10t_8x8")
LOADS = normal_loads_n(TRUCK)


def _problem(**kw: object) -> AllocationProblem:
    args: dict[str, object] = dict(speed_mps=5.0, required_force_n=40000.0,
                                   normal_load_n=LOADS, friction=0.9, tire_b=10.0,
                                   tire_c=1.9, tire_e=0.97)
    args.update(kw)
    return build_problem(TRUCK, **args)  # type: ignore[arg-type]


def test_same_tyre_shape_gives_equal_slip_at_the_optimum() -> None:
    # With one tyre shape and one efficiency, the marginal loss depends on the slip only,
    # so the optimum is equal slip at every wheel whatever the loads (paper, eq. 23).
    res = make_allocator("optimal", 8).allocate(_problem())
    assert res.status is AllocationStatus.OPTIMAL
    assert np.ptp(res.slip) <= 1e-3 * np.mean(res.slip)
    assert np.ptp(LOADS) > 0.3 * np.mean(LOADS)  # the loads really differ


def test_identical_nearly_linear_tyres_share_equally() -> None:
    loads = np.full(8, 25000.0)
    res = make_allocator("optimal", 8).allocate(
        _problem(normal_load_n=loads, required_force_n=8000.0, tire_e=-1.0))
    np.testing.assert_allclose(res.force_n, 1000.0, rtol=1e-3)
    np.testing.assert_allclose(res.slip, res.slip[0], rtol=1e-3)


def test_mixed_surfaces_give_an_unequal_split_that_beats_equal_torque() -> None:
    mu = np.array([0.9, 0.3, 0.9, 0.3, 0.9, 0.3, 0.9, 0.3])  # right side on snow-like grip
    b = np.where(mu > 0.5, 10.0, 5.0)
    c = np.where(mu > 0.5, 1.9, 2.0)
    e = np.where(mu > 0.5, 0.97, 1.0)
    prob = _problem(friction=mu, tire_b=b, tire_c=c, tire_e=e, required_force_n=20000.0)
    opt = make_allocator("optimal", 8).allocate(prob)
    eq = make_allocator("equal_torque", 8).allocate(prob)
    lp = make_allocator("load_proportional", 8).allocate(prob)
    assert opt.status is AllocationStatus.OPTIMAL
    assert eq.status is AllocationStatus.BASELINE
    assert opt.force_n[0::2].sum() > 1.5 * opt.force_n[1::2].sum()
    assert opt.total_loss_w < 0.9 * eq.total_loss_w
    assert opt.total_loss_w < lp.total_loss_w
    for r in (opt, eq):
        assert r.total_force_n == pytest.approx(20000.0, rel=1e-4)


def test_open_differentials_stall_where_the_optimum_still_delivers() -> None:
    mu = np.full(8, 0.8)
    mu[3] = 0.05  # one wheel on ice
    prob = _problem(friction=mu, required_force_n=60000.0)
    eq = make_allocator("equal_torque", 8).allocate(prob)
    opt = make_allocator("optimal", 8).allocate(prob)
    assert np.ptp(eq.torque_nm) <= 1e-6 * np.max(np.abs(eq.torque_nm))  # still equal
    assert eq.status is AllocationStatus.SATURATED
    assert eq.total_force_n < 0.5 * 60000.0
    assert opt.status is AllocationStatus.OPTIMAL
    assert opt.total_force_n == pytest.approx(60000.0, rel=1e-4)


def test_load_proportional_baseline_follows_the_loads() -> None:
    res = make_allocator("load_proportional", 8).allocate(_problem())
    np.testing.assert_allclose(res.force_n, 40000.0 * LOADS / LOADS.sum(), rtol=1e-9)


def test_locked_driveline_with_a_radius_mismatch_circulates_power() -> None:
    radius = np.full(8, 0.60)
    radius[0] = radius[1] = 0.585  # worn front tyres, 2.5 % smaller
    prob = _problem(rolling_radius_m=radius, required_force_n=8000.0)
    locked = make_allocator("locked", 8).allocate(prob)
    opt = make_allocator("optimal", 8).allocate(prob)
    assert locked.total_force_n == pytest.approx(8000.0, rel=1e-6)
    # The smaller wheels are dragged: negative force and negative slip, power flowing back.
    assert np.all(locked.force_n[:2] < 0.0) and np.all(locked.slip[:2] < 0.0)
    p_in = efficiency.wheel_input_power_w(locked.force_n, locked.slip, 5.0)
    assert np.sum(np.abs(p_in)) > 1.5 * abs(np.sum(p_in))
    assert locked.driveline_efficiency < opt.driveline_efficiency
    assert locked.total_loss_w > 1.5 * opt.total_loss_w
    assert np.all(opt.force_n >= 0.0)


def test_locked_driveline_uses_measured_wheel_speed_ratios() -> None:
    w = np.full(8, 10.0)
    w[4:] = 10.2  # rear axles geared 2 % faster
    locked = make_allocator("locked", 8).allocate(
        _problem(wheel_speed_radps=w, required_force_n=10000.0))
    assert locked.total_force_n == pytest.approx(10000.0, rel=1e-6)
    assert locked.force_n[4:].min() > locked.force_n[:4].max()
    assert np.all(locked.slip[4:] > locked.slip[:4].max())


def test_every_strategy_respects_the_limits() -> None:
    mu = np.array([0.9, 0.3, 0.6, 0.9, 0.9, 0.1, 0.9, 0.9])
    for strategy in STRATEGIES:
        for demand in (5000.0, 40000.0, 150000.0, -20000.0):
            res = make_allocator(strategy, 8).allocate(_problem(friction=mu,
                                                                required_force_n=demand))
            assert np.all(np.isfinite(res.torque_nm)), strategy
            assert np.all(res.torque_nm <= TRUCK.max_torque_nm + 1e-9), strategy
            assert np.all(res.torque_nm >= TRUCK.min_torque_nm - 1e-9), strategy
            assert np.all(np.abs(res.force_n) <= mu * LOADS + 1e-6), strategy
            assert res.status is not AllocationStatus.FALLBACK, (strategy, res.message)


def test_unknown_strategy_is_an_input_error() -> None:
    with pytest.raises(InputError, match="unknown strategy"):
        make_allocator("fastest", 8)
