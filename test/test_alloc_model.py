"""The per-wheel loss model the QP is built from: analytic derivatives against finite
differences, and the bounds (the compiled model against the plain one: test_alloc_kernels)."""

from __future__ import annotations

import numpy as np
from test_alloc_kernels import as_branches, kernel_model

from wheel_power_manager.allocation.problem import (
    PowerLinearisation,
    force_bounds,
    power_safe_forces,
)
from wheel_power_manager.allocation.wheel_loss import (
    TyreArrays,
    evaluate_branches,
    wheel_loss_w,
)
from wheel_power_manager.core import tire
from wheel_power_manager.core.types import AllocationProblem


def _random_wheels(rng: np.random.Generator, n: int) -> tuple[TyreArrays, np.ndarray,
                                                                  np.ndarray]:
    t = TyreArrays(rng.uniform(2e3, 4e4, n), rng.uniform(0.1, 1.1, n), rng.uniform(4, 12, n),
                   rng.uniform(1.4, 2.3, n), rng.uniform(-1.0, 1.0, n))
    return t, rng.uniform(0.85, 0.99, n), rng.uniform(0.85, 0.99, n)


def _loss(force: np.ndarray, t: TyreArrays, ep: np.ndarray, en: np.ndarray) -> np.ndarray:
    s = tire.slip_from_force(force, t.normal_load_n, t.friction, t.b, t.c, t.e)
    return wheel_loss_w(force, s, ep, en, 1.0)


def test_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(5)
    t, ep, en = _random_wheels(rng, 400)
    f = rng.uniform(-0.95, 0.95, 400) * t.peak_n
    h = 1e-4 * t.peak_n
    ev = evaluate_branches(f, t, ep, en, 1.0)
    neg = f < 0.0
    value = np.where(neg, ev.neg_value_w, ev.pos_value_w)
    np.testing.assert_allclose(value, _loss(f, t, ep, en), rtol=1e-9, atol=1e-9)
    # Slopes with respect to the force magnitude, branch by branch.
    sign = np.where(neg, -1.0, 1.0)
    num_grad = sign * (_loss(f + h, t, ep, en) - _loss(f - h, t, ep, en)) / (2 * h)
    grad = np.where(neg, ev.neg_grad, ev.pos_grad)
    np.testing.assert_allclose(grad, num_grad, rtol=1e-5, atol=1e-9)
    up = evaluate_branches(f + h, t, ep, en, 1.0)
    dn = evaluate_branches(f - h, t, ep, en, 1.0)
    num_curv = (np.where(neg, up.neg_grad, up.pos_grad)
                - np.where(neg, dn.neg_grad, dn.pos_grad)) / (2 * h) * sign
    curv = np.where(neg, ev.neg_curv, ev.pos_curv)
    np.testing.assert_allclose(curv, num_curv, rtol=2e-3, atol=1e-12)
    assert np.all(curv > 0.0)  # convex on both branches for these tyres


def _problem(n: int, power_w: float, speed: float) -> AllocationProblem:
    ones = np.ones(n)
    return AllocationProblem(
        speed_mps=speed, required_force_n=1.0, normal_load_n=20e3 * ones, friction=0.9 * ones,
        tire_b=10 * ones, tire_c=1.9 * ones, tire_e=0.97 * ones, rolling_radius_m=0.5 * ones,
        efficiency_positive=0.95 * ones, efficiency_negative=0.9 * ones,
        max_torque_nm=1e4 * ones, min_torque_nm=-1e4 * ones, max_power_w=power_w * ones,
        y_m=np.zeros(n))


def test_power_bound_tangent_converges_onto_the_true_limit() -> None:
    prob = _problem(1, 60e3, 5.0)
    t = TyreArrays(prob.normal_load_n, prob.friction, prob.tire_b, prob.tire_c, prob.tire_e)
    f = np.array([1000.0])
    limits = []
    for _ in range(8):
        ev = as_branches(kernel_model(f, t, prob.efficiency_positive,
                                      prob.efficiency_negative))
        lin = PowerLinearisation(np.maximum(f, 0), ev.pos_power_n, ev.pos_dpower,
                                 np.maximum(-f, 0), ev.neg_power_n, ev.neg_dpower)
        b = force_bounds(prob, 0.005, lin)
        f = b.upper_n.copy()
        limits.append(float(f[0]))
    s = tire.slip_from_force(f, t.normal_load_n, t.friction, t.b, t.c, t.e)
    assert abs(f[0] * 5.0 / (1.0 - s[0]) - 60e3) < 1e-6 * 60e3  # exactly on the limit
    assert all(x >= limits[-1] - 1e-6 for x in limits)  # never tighter than the truth
    safe = power_safe_forces(prob, np.array([f[0] * 1.05]), s * 1.1)
    s_safe = tire.slip_from_force(safe, t.normal_load_n, t.friction, t.b, t.c, t.e)
    assert safe[0] * 5.0 / (1.0 - s_safe[0]) <= 60e3


def test_rate_window_outside_the_physical_range_goes_to_the_nearest_limit() -> None:
    prob = _problem(2, 1e9, 5.0)
    prev = np.array([20000.0, -20000.0])  # far beyond ±10 kN·m and the friction limit
    b = force_bounds(AllocationProblem(**{**prob.__dict__, "previous_torque_nm": prev,
                                          "max_torque_step_nm": np.array([100.0, 100.0])}),
                     0.005)
    peak = 0.9 * 20e3 * 0.995
    np.testing.assert_allclose(b.upper_n, [peak, -peak])
    np.testing.assert_allclose(b.lower_n, [peak, -peak])
