"""The compiled kernels of the optimal allocator against independent numpy forms: the plain
loss model (wheel_loss.evaluate_branches), the bounds (problem.force_bounds), the result
(result.build_result) and, here, the array forms the kernels replaced."""

from __future__ import annotations

import dataclasses

import numpy as np
import osqp
from alloc_problems import random_problem

from wheel_power_manager.allocation.cycle_kernels import (
    N_BPART,
    N_INPUT,
    STAGE_OK,
    bound_parts,
    gap_estimate,
    power_bounds,
    project_iterate,
    qp_vectors,
    repair_sum,
)
from wheel_power_manager.allocation.model_kernels import (
    N_CONST,
    N_MODEL,
    evaluate_model,
    model_constants,
)
from wheel_power_manager.allocation.problem import (
    PowerLinearisation,
    describe_bad_numbers,
    force_bounds,
)
from wheel_power_manager.allocation.qp_layout import qp_layout
from wheel_power_manager.allocation.qp_start import dual_start
from wheel_power_manager.allocation.result import build_result
from wheel_power_manager.allocation.result_kernels import FINAL_OK, finish_cycle
from wheel_power_manager.allocation.settings import AllocatorSettings
from wheel_power_manager.allocation.staging import stage
from wheel_power_manager.allocation.wheel_loss import BranchModel, TyreArrays, evaluate_branches
from wheel_power_manager.core.types import AllocationProblem, AllocationStatus


def kernel_model(force: np.ndarray, t: TyreArrays, ep: np.ndarray, en: np.ndarray,
                 prev: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The model block of model_kernels at ``force`` (warm from (prev force, prev block))."""
    n = force.shape[0]
    con = np.zeros((N_CONST, n))
    model_constants(t.normal_load_n, t.friction, t.b, t.c, t.e, ep, en, con)
    out = np.zeros((N_MODEL, n))
    pf, pm = prev if prev is not None else (force, out)
    evaluate_model(force, con, prev is not None, pf, pm, out)
    return out


def as_branches(block: np.ndarray) -> BranchModel:
    return BranchModel(*(block[k].copy() for k in range(N_MODEL)))


def _wheels(rng: np.random.Generator, n: int) -> tuple[TyreArrays, np.ndarray, np.ndarray]:
    load = rng.uniform(2e3, 4e4, n)
    load[rng.random(n) < 0.1] = 0.0  # wheels in the air: no grip
    t = TyreArrays(load, rng.uniform(0.1, 1.1, n), rng.uniform(4, 12, n),
                   rng.uniform(1.4, 2.3, n), rng.uniform(-1.0, 1.0, n))
    return t, rng.uniform(0.85, 0.99, n), rng.uniform(0.85, 0.99, n)


def test_model_kernel_equals_the_plain_model() -> None:
    rng = np.random.default_rng(11)
    for n in (1, 4, 8, 16, 40):
        for _ in range(20):
            t, ep, en = _wheels(rng, n)
            f = rng.uniform(-0.99, 0.99, n) * t.peak_n
            f[rng.random(n) < 0.1] = 0.0
            plain = evaluate_branches(f, t, ep, en, 1.0)
            cold = kernel_model(f, t, ep, en)
            f_prev = 0.7 * f * rng.uniform(0.5, 1.5, n)
            warm = kernel_model(f, t, ep, en, (f_prev, kernel_model(f_prev, t, ep, en)))
            for k, field in enumerate(dataclasses.fields(plain)):
                want = getattr(plain, field.name)
                for got in (cold[k], warm[k]):
                    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-12,
                                               err_msg=field.name)


def test_model_kernel_propagates_nan() -> None:
    t, ep, en = _wheels(np.random.default_rng(1), 4)
    t = TyreArrays(np.full(4, 2e4), np.full(4, 0.9), t.b, t.c, t.e)
    f = np.array([1000.0, np.nan, -500.0, 0.0])
    out = kernel_model(f, t, ep, en)
    assert np.isnan(out[:, 1]).any() and np.isnan(out[0, 1])
    assert np.isfinite(out[:, [0, 2, 3]]).all()


def _gap_reference(ev0: BranchModel, ev1: BranchModel, f0: np.ndarray, f1: np.ndarray,
                   lo: np.ndarray, hi: np.ndarray, f_ref: float, h_p: np.ndarray,
                   h_m: np.ndarray) -> float:
    """The loss-gap estimate on whole arrays."""
    pos = f1 >= 0.0
    a1 = np.abs(f1) / f_ref
    a0 = np.where(pos, np.maximum(f0, 0.0), np.maximum(-f0, 0.0)) / f_ref
    g_model = np.where(pos, ev0.pos_grad + h_p * (a1 - a0), ev0.neg_grad + h_m * (a1 - a0))
    g_true = np.where(pos, ev1.pos_grad, ev1.neg_grad)
    h_true = np.maximum(np.where(pos, ev1.pos_curv, ev1.neg_curv) * f_ref, 1e-6)
    span = np.maximum(hi - lo, 1e-9)
    at_lo = (f1 - lo) <= 1e-6 * span
    at_hi = (hi - f1) <= 1e-6 * span
    dg = g_true - g_model
    pulls_up = np.where(pos, 1.0, -1.0) * dg < 0.0
    counts = ~(at_lo | at_hi) | (at_hi & ~pulls_up) | (at_lo & pulls_up)
    counts &= span > 1e-9 * f_ref
    dg = np.where(counts, dg, 0.0)
    return float((dg * dg / (2.0 * h_true)).sum())


def test_gap_estimate_equals_the_array_form() -> None:
    rng = np.random.default_rng(4)
    for n in (1, 4, 8, 16, 32):
        for _ in range(40):
            t, ep, en = _wheels(rng, n)
            f0 = rng.uniform(-0.9, 0.9, n) * t.peak_n
            f1 = rng.uniform(-0.9, 0.9, n) * t.peak_n
            lo = np.minimum(f1, 0.0) - rng.choice([0.0, 100.0], n)
            hi = np.maximum(f1, 0.0) + rng.choice([0.0, 100.0], n)
            m0, m1 = kernel_model(f0, t, ep, en), kernel_model(f1, t, ep, en)
            f_ref = float(max(t.peak_n.mean(), 1.0))
            px = np.concatenate((rng.uniform(0.1, 2.0, 2 * n), (1.0, 1.0)))
            got = gap_estimate(m0, m1, f0, f1, np.array([lo, hi]), f_ref, px)
            want = _gap_reference(as_branches(m0), as_branches(m1), f0, f1, lo, hi, f_ref,
                                  px[:n], px[n:2 * n])
            assert abs(got - want) <= 1e-12 * max(abs(want), 1e-300)


def _bounds(rng: np.random.Generator, n: int) -> np.ndarray:
    lo = -rng.uniform(0.0, 5e3, n)
    hi = rng.uniform(0.0, 5e3, n)
    hi[rng.random(n) < 0.2] = 0.0  # wheels that may only brake
    return np.array([lo, np.maximum(hi, lo)])


def _random_block(rng: np.random.Generator, n: int) -> np.ndarray:
    block = rng.uniform(0.0, 1.0, (N_MODEL, n))
    block[3] = rng.uniform(1e-9, 1e-3, n)
    block[3][rng.random(n) < 0.2] = np.nan  # the floor must catch NaN
    block[6] = rng.uniform(0.0, 1e-3, n)
    block[6][rng.random(n) < 0.2] = np.inf  # and the ceiling inf
    return block


def test_qp_vectors_equal_the_array_form() -> None:
    rng = np.random.default_rng(5)
    for n in (1, 3, 8, 16, 32):
        for _ in range(40):
            block = _random_block(rng, n)
            bnd = _bounds(rng, n)
            f0 = rng.uniform(-4e3, 4e3, n)
            f0[rng.random(n) < 0.2] = 0.0
            f_ref = float(rng.uniform(1.0, 5e3))
            demand = float(rng.uniform(-3e4, 3e4))
            m = 3 * n + 4
            px, q = np.ones(2 * n + 2), np.zeros(2 * n + 2)
            lower, upper = np.zeros(m), np.zeros(m)
            target = qp_vectors(block, f0, bnd, f_ref, 1.5, demand, False, 0.0, 50.0, px, q,
                                lower, upper)
            h_p = np.fmin(np.fmax(block[3] * f_ref, 1e-6), 1e12)
            h_m = np.fmin(np.fmax(block[6] * f_ref, 1e-6), 1e12)
            p0, m0 = np.maximum(f0, 0.0) / f_ref, np.maximum(-f0, 0.0) / f_ref
            h_yaw = 50.0 * 0.5 * (float(h_p.sum()) / n + float(h_m.sum()) / n)
            assert np.array_equal(px[:2 * n], np.concatenate((h_p, h_m)))
            assert np.isclose(px[-1], h_yaw, rtol=1e-13, atol=0.0) and px[-2] == 1.0
            want_q = np.concatenate((block[2] - h_p * p0, block[5] - h_m * m0))
            assert np.array_equal(q[:2 * n], want_q)
            assert target == float(np.clip(demand, bnd[0].sum(), bnd[1].sum())) or \
                abs(target - np.clip(demand, bnd[0].sum(), bnd[1].sum())) <= 1e-9 * abs(demand)
            assert np.array_equal(lower[2:2 + n], bnd[0] / f_ref)
            assert np.array_equal(upper[2 + n:2 + 2 * n], np.maximum(bnd[1] / f_ref, 0.0))
            assert np.array_equal(upper[2 + 2 * n:2 + 3 * n], np.maximum(-bnd[0] / f_ref, 0.0))


def _repair_reference(force: np.ndarray, lo: np.ndarray, hi: np.ndarray, target: float,
                      weight: np.ndarray) -> np.ndarray:
    """The Σ F repair on whole arrays."""
    f = force.copy()
    w = np.where(np.isfinite(weight) & (weight > 0.0), weight, 0.0)
    for _ in range(f.shape[0] + 2):
        r = target - float(f.sum())
        if abs(r) <= 1e-9 * (1.0 + abs(target)):
            break
        room = hi - f if r > 0.0 else f - lo
        ww = np.where(room > 0.0, w, 0.0)
        total = float(ww.sum())
        if total <= 0.0:
            ww = np.where(room > 0.0, 1.0, 0.0)
            total = float(ww.sum())
            if total <= 0.0:
                break
        f = f + np.sign(r) * np.minimum(abs(r) * ww / total, np.maximum(room, 0.0))
    return f


def test_repair_equals_the_array_form() -> None:
    rng = np.random.default_rng(9)
    closed = 0
    for n in (1, 2, 8, 16, 32):
        for _ in range(200):
            bnd = _bounds(rng, n)
            f = np.minimum(np.maximum(rng.uniform(-5e3, 5e3, n), bnd[0]), bnd[1])
            target = float(rng.uniform(bnd[0].sum() - 100.0, bnd[1].sum() + 100.0))
            w = rng.uniform(0.0, 2.0, n)
            w[rng.random(n) < 0.2] = 0.0
            w[rng.random(n) < 0.1] = np.inf
            want = _repair_reference(f, bnd[0], bnd[1], target, w)
            got = f.copy()
            repair_sum(got, bnd, target, w.copy())
            assert np.allclose(got, want, rtol=1e-12, atol=1e-9 * (1.0 + abs(target)))
            assert np.all(got >= bnd[0] - 1e-9) and np.all(got <= bnd[1] + 1e-9)
            closed += abs(float(got.sum()) - target) <= 1e-6 * (1.0 + abs(target))
    assert closed > 500  # most targets lie inside [Σ lo, Σ hi] and are met


def test_projection_equals_the_array_steps() -> None:
    rng = np.random.default_rng(13)
    n_far = 0
    for n in (1, 4, 8, 16):
        for _ in range(60):
            bnd = _bounds(rng, n)
            f_ref = float(rng.uniform(100.0, 5e3))
            x = np.concatenate((rng.uniform(0.0, 1.5, n), rng.uniform(0.0, 1.5, n), (0.0, 0.0)))
            px = np.concatenate((rng.uniform(1e-6, 10.0, 2 * n), (1.0, 1.0)))
            target = float(np.clip(rng.uniform(-5e3, 5e3), bnd[0].sum(), bnd[1].sum()))
            tol = 1.0 + 0.05 * f_ref
            got = np.zeros(n)
            far = project_iterate(x, bnd, target, f_ref, tol, px, got, np.zeros(n))
            raw = (x[:n] - x[n:2 * n]) * f_ref
            worst = np.maximum(raw - bnd[1], bnd[0] - raw) - tol
            want_far = int(np.argmax(worst)) if (worst > 0.0).any() else -1
            clipped = np.minimum(np.maximum(raw, bnd[0]), bnd[1])
            want = _repair_reference(clipped, bnd[0], bnd[1], target,
                                     1.0 / np.where(clipped >= 0.0, px[:n], px[n:2 * n]))
            assert far == want_far
            n_far += far >= 0
            assert np.allclose(got, want, rtol=1e-12, atol=1e-9 * (1.0 + abs(target)))
    assert 0 < n_far < 240  # both outcomes of the box check were exercised
    x_bad = np.zeros(2 * 4 + 2)
    x_bad[3] = np.nan
    assert project_iterate(x_bad, _bounds(rng, 4), 0.0, 1.0, 1.0, np.ones(10), np.zeros(4),
                           np.zeros(4)) == -2


def _problem(rng: np.random.Generator, n: int, rate: bool) -> AllocationProblem:
    return random_problem(rng, n, rate=rate)


def test_bounds_equal_force_bounds() -> None:
    rng = np.random.default_rng(17)
    for n in (1, 4, 8, 24):
        for _ in range(50):
            prob = _problem(rng, n, rate=bool(rng.random() < 0.5))
            inp = np.zeros((N_INPUT, n))
            assert stage(prob, inp) == STAGE_OK
            t = TyreArrays(prob.normal_load_n, prob.friction, prob.tire_b, prob.tire_c,
                           prob.tire_e)
            f = rng.uniform(-0.9, 0.9, n) * t.peak_n
            block = kernel_model(f, t, prob.efficiency_positive, prob.efficiency_negative)
            ev = as_branches(block)
            lin = PowerLinearisation(np.maximum(f, 0.0), ev.pos_power_n, ev.pos_dpower,
                                     np.maximum(-f, 0.0), ev.neg_power_n, ev.neg_dpower)
            has_rate = prob.previous_torque_nm is not None
            bparts = np.zeros((N_BPART, n))
            bound_parts(inp, 0.005, has_rate, prob.speed_mps, bparts)
            for linearised in (False, True):
                want = force_bounds(prob, 0.005, lin if linearised else None)
                bnd = np.zeros((2, n))
                power_bounds(bparts, prob.speed_mps > 1e-6, has_rate, linearised, f, block, bnd)
                assert np.array_equal(bnd[0], want.lower_n) and np.array_equal(bnd[1], want.upper_n)


def test_result_kernel_equals_build_result() -> None:
    rng = np.random.default_rng(19)
    settings = AllocatorSettings()
    for n in (1, 4, 8, 32):
        for _ in range(50):
            prob = _problem(rng, n, rate=False)
            inp = np.zeros((N_INPUT, n))
            assert stage(prob, inp) == STAGE_OK
            fb = force_bounds(prob, 0.005)
            force = rng.uniform(fb.lower_n, fb.upper_n)
            on_bound = rng.random(n) < 0.3
            force[on_bound] = fb.upper_n[on_bound]
            slip = np.sign(force) * rng.uniform(0.0, 0.1, n)
            want = build_result(prob, force, slip, AllocationStatus.OPTIMAL, fb, settings)
            torque, sat = np.zeros(n), np.zeros(n, dtype=bool)
            vals = finish_cycle(inp, prob.speed_mps, prob.required_force_n, force, slip,
                                np.array([fb.lower_n, fb.upper_n]), np.inf, 0.0,
                                settings.saturation_fraction, torque, sat)
            assert vals[0] == FINAL_OK
            assert vals[12] == float(np.max(np.abs(prob.y_m)))
            assert np.array_equal(torque, want.torque_nm) and np.array_equal(sat, want.saturated)
            got = dict(zip(("total_force_n", "yaw_moment_nm", "input", "slip_loss_w", "source",
                            "slip_efficiency", "driveline_efficiency", "p_x", "p_mu"),
                           vals[3:12], strict=True))
            got["driveline_loss_w"] = got["source"] - got["input"]
            for key in ("total_force_n", "yaw_moment_nm", "slip_loss_w", "driveline_loss_w",
                        "slip_efficiency", "driveline_efficiency", "p_x", "p_mu"):
                scale = 1e-9 * (1.0 + float(np.abs(force).sum()) * (1.0 + prob.speed_mps))
                assert abs(got[key] - getattr(want, key)) <= scale, key


def test_staging_check_agrees_with_the_detailed_search() -> None:
    rng = np.random.default_rng(23)
    bad_values = (np.nan, np.inf, -np.inf, -1.0, 0.0, 1.0, 3.0, 1e300)
    fields = ("normal_load_n", "friction", "tire_b", "tire_c", "tire_e", "rolling_radius_m",
              "efficiency_positive", "efficiency_negative", "max_torque_nm", "min_torque_nm",
              "max_power_w", "y_m", "previous_torque_nm", "max_torque_step_nm")
    flagged = 0
    for _ in range(600):
        prob = _problem(rng, 6, rate=True)
        field = fields[int(rng.integers(len(fields)))]
        arr = np.array(getattr(prob, field), dtype=float)
        arr[int(rng.integers(6))] = bad_values[int(rng.integers(len(bad_values)))]
        prob = dataclasses.replace(prob, **{field: arr})  # type: ignore[arg-type]
        ok = stage(prob, np.zeros((N_INPUT, 6))) == STAGE_OK
        described = describe_bad_numbers(prob)
        assert ok == (described is None), (field, arr, described)
        flagged += not ok
    assert flagged > 200


def test_structured_start_is_the_qp_optimum() -> None:
    """dual_start's point against OSQP solved tightly from scratch, on random QPs of the
    allocator's layout without a yaw demand; warm-started there OSQP stops at once."""
    rng = np.random.default_rng(29)
    for n in (1, 4, 8, 16):
        layout = qp_layout(n)
        for _ in range(25):
            bnd = _bounds(rng, n) / 1e3
            h = rng.uniform(0.05, 3.0, 2 * n)
            q = np.concatenate((rng.uniform(0.0, 0.2, 2 * n), (0.0, 0.0)))
            px = np.concatenate((h, (1.0, 50.0)))
            demand = float(rng.uniform(bnd[0].sum(), bnd[1].sum()))
            inf = 1e30
            lower = np.concatenate(((demand, -inf), bnd[0], np.zeros(2 * n), (0.0, 0.0)))
            upper = np.concatenate(((demand, inf), bnd[1], np.maximum(bnd[1], 0.0),
                                    np.maximum(-bnd[0], 0.0), (0.0, 0.0)))
            x0, y0 = np.zeros(2 * n + 2), np.zeros(3 * n + 4)
            assert dual_start(px, q, lower, upper, np.zeros(n), x0, y0)
            P = layout.P.copy()
            P.data = px.copy()
            ref = osqp.OSQP()
            ref.setup(P, q, layout.A, lower, upper, verbose=False, eps_abs=1e-10,
                      eps_rel=1e-10, max_iter=100000, polishing=True)
            x_ref = ref.solve(raise_error=False).x
            f_ref = x_ref[:n] - x_ref[n:2 * n]
            np.testing.assert_allclose(x0[:n] - x0[n:2 * n], f_ref, atol=1e-6)
            warm = osqp.OSQP()
            warm.setup(P, q, layout.A, lower, upper, verbose=False, check_termination=1,
                       scaling=0, polishing=False)
            warm.warm_start(x=x0, y=y0)
            res = warm.solve(raise_error=False)
            assert res.info.status_val == 1 and res.info.iter <= 2


def _yaw_qp(rng: np.random.Generator, n: int, mobility: float
            ) -> tuple[np.ndarray, ...]:
    """A random QP of the allocator's layout with the yaw row active; ``mobility`` ≠ 0
    puts the demand that far beyond Σ upper (in units of it) with the exact penalty."""
    bnd = _bounds(rng, n) / 1e3
    h = rng.uniform(0.05, 3.0, 2 * n)
    q = np.concatenate((rng.uniform(0.0, 0.2, 2 * n), (0.0, 0.0)))
    yhat = rng.choice([-1.0, 1.0], n) * rng.uniform(0.3, 1.2, n)
    w = 1e3 * 0.5 * (h[:n].mean() + h[n:].mean())
    px = np.concatenate((h, (1.0, w)))
    inf = 1e30
    e_lo, e_hi = 0.0, 0.0
    if mobility:
        demand = float(bnd[1].sum()) * (1.0 + mobility) + 0.5
        e_hi = inf
        q[2 * n] = 10.0 * float(np.max(q[:2 * n] + h * np.abs(np.r_[bnd[1], -bnd[0]]))) + 1.0
    else:
        demand = float(rng.uniform(bnd[0].sum(), bnd[1].sum()))
    # A yaw demand that is sometimes more than the wheels can give with the force.
    mz = float(rng.uniform(-1.0, 1.0)) * float(np.abs(yhat) @ np.abs(bnd).max(axis=0)) * 0.6
    lower = np.concatenate(((demand, mz), bnd[0], np.zeros(2 * n), (e_lo, -inf)))
    upper = np.concatenate(((demand, mz), bnd[1], np.maximum(bnd[1], 0.0),
                            np.maximum(-bnd[0], 0.0), (e_hi, inf)))
    return px, q, lower, upper, yhat


def test_structured_start_with_a_yaw_demand_is_the_qp_optimum() -> None:
    """With the yaw row active (two multipliers), feasible and mobility-mode demands:
    dual_start's point against OSQP solved tightly from scratch; warm-started there OSQP
    stops within a few iterations."""
    rng = np.random.default_rng(31)
    started = 0
    for n in (2, 4, 8, 16):
        layout = qp_layout(n)
        a_data = layout.a_data.copy()
        for trial in range(30):
            px, q, lower, upper, yhat = _yaw_qp(rng, n, 0.3 if trial % 3 == 2 else 0.0)
            a_data[layout.y_idx_p] = yhat
            a_data[layout.y_idx_m] = -yhat
            A = layout.A.copy()
            A.data = a_data.copy()
            P = layout.P.copy()
            P.data = px.copy()
            x0, y0 = np.zeros(2 * n + 2), np.zeros(3 * n + 4)
            if not dual_start(px, q, lower, upper, yhat, x0, y0):
                continue
            started += 1
            ref = osqp.OSQP()
            ref.setup(P, q, A, lower, upper, verbose=False, eps_abs=1e-10, eps_rel=1e-10,
                      max_iter=200000, polishing=True)
            x_ref = ref.solve(raise_error=False).x
            np.testing.assert_allclose(x0[:n] - x0[n:2 * n], x_ref[:n] - x_ref[n:2 * n],
                                       atol=1e-5)
            np.testing.assert_allclose(x0[2 * n:], x_ref[2 * n:], atol=1e-5, rtol=1e-6)
            warm = osqp.OSQP()
            warm.setup(P, q, A, lower, upper, verbose=False, check_termination=1, scaling=0,
                       polishing=False)
            warm.warm_start(x=x0, y=y0)
            res = warm.solve(raise_error=False)
            assert res.info.status_val == 1 and res.info.iter <= 2
    assert started >= 110  # of 120: the Newton on two multipliers converges
