"""The SQP cycle's Python-float helpers (qp.py) against the vectorised forms they replace
for up to ``LOOP_MAX_WHEELS`` wheels."""

from __future__ import annotations

import numpy as np

from wheel_power_manager.allocation.problem import ForceBounds
from wheel_power_manager.allocation.qp import OptimalAllocator, _repair_sum
from wheel_power_manager.allocation.qp_loops import qp_vectors_loop, repair_sum_loop
from wheel_power_manager.allocation.result import saturation_flags
from wheel_power_manager.allocation.wheel_loss import BranchModel


def _branches(rng: np.random.Generator, n: int) -> BranchModel:
    def arr(lo: float, hi: float) -> np.ndarray:
        return rng.uniform(lo, hi, n)
    curv_p = arr(1e-9, 1e-3)
    curv_p[rng.random(n) < 0.2] = np.nan  # the floor must catch NaN
    curv_n = arr(0.0, 1e-3)
    curv_n[rng.random(n) < 0.2] = np.inf  # and the ceiling inf
    return BranchModel(arr(-0.1, 0.1), arr(0, 1e3), arr(0, 1), curv_p, arr(0, 1e3), arr(0, 1),
                       curv_n, arr(0, 1e4), arr(0, 1), arr(0, 1e4), arr(0, 1), arr(0, 1e-4))


def _bounds(rng: np.random.Generator, n: int) -> ForceBounds:
    lo = -rng.uniform(0.0, 5e3, n)
    hi = rng.uniform(0.0, 5e3, n)
    hi[rng.random(n) < 0.2] = 0.0  # wheels that may only brake
    return ForceBounds(lo, np.maximum(hi, lo))


def test_qp_vectors_equal_the_vectorised_ones() -> None:
    rng = np.random.default_rng(5)
    for n in (1, 3, 8, 16):
        for _ in range(40):
            ev = _branches(rng, n)
            f0 = rng.uniform(-4e3, 4e3, n)
            f0[rng.random(n) < 0.2] = 0.0
            f_ref = float(rng.uniform(1.0, 5e3))
            h_p, h_m, px, q = qp_vectors_loop(ev, f0, f_ref, 50.0)
            e_hp, e_hm = OptimalAllocator._curvatures(ev, f_ref)
            p0 = np.maximum(f0, 0.0) / f_ref
            m0 = np.maximum(-f0, 0.0) / f_ref
            h_yaw = 50.0 * 0.5 * (float(e_hp.sum()) / n + float(e_hm.sum()) / n)
            e_px = np.concatenate((e_hp, e_hm, (1.0, h_yaw)))
            e_q = np.concatenate((ev.pos_grad - e_hp * p0, ev.neg_grad - e_hm * m0, (0.0, 0.0)))
            assert np.array_equal(h_p, e_hp) and np.array_equal(h_m, e_hm)
            assert np.array_equal(q, e_q)
            assert np.allclose(px, e_px, rtol=1e-13, atol=0.0)  # Σ order only


def test_repair_loop_equals_the_vectorised_one() -> None:
    rng = np.random.default_rng(9)
    closed = 0
    for n in (1, 2, 8, 16):
        for _ in range(200):
            b = _bounds(rng, n)
            f = np.minimum(np.maximum(rng.uniform(-5e3, 5e3, n), b.lower_n), b.upper_n)
            target = float(rng.uniform(b.lower_n.sum() - 100.0, b.upper_n.sum() + 100.0))
            w = rng.uniform(0.0, 2.0, n)
            w[rng.random(n) < 0.2] = 0.0
            w[rng.random(n) < 0.1] = np.inf
            got = np.array(repair_sum_loop(f.tolist(), b.lower_n.tolist(), b.upper_n.tolist(),
                                            target, w.tolist()))
            want = _repair_sum(f, b, target, w)
            assert np.allclose(got, want, rtol=1e-12, atol=1e-9 * (1.0 + abs(target)))
            assert np.all(got >= b.lower_n - 1e-9) and np.all(got <= b.upper_n + 1e-9)
            closed += abs(float(got.sum()) - target) <= 1e-6 * (1.0 + abs(target))
    assert closed > 400  # most targets lie inside [Σ lo, Σ hi] and are met


def test_projection_loop_equals_the_vectorised_steps() -> None:
    rng = np.random.default_rng(13)
    n_far = 0
    for n in (1, 4, 8, 16):
        alloc = OptimalAllocator(n)
        for _ in range(60):
            b = _bounds(rng, n)
            f_ref = float(rng.uniform(100.0, 5e3))
            x = np.concatenate((rng.uniform(0.0, 1.5, n), rng.uniform(0.0, 1.5, n), (0.0, 0.0)))
            h_p = rng.uniform(1e-6, 10.0, n)
            h_m = rng.uniform(1e-6, 10.0, n)
            target = float(np.clip(rng.uniform(-5e3, 5e3), b.lower_n.sum(), b.upper_n.sum()))
            got, far = alloc._project_loop(x, b, target, f_ref, h_p, h_m)
            f1 = (x[:n] - x[n:2 * n]) * f_ref
            e_far = alloc._outside_bounds(f1, b, f_ref)
            f1 = np.minimum(np.maximum(f1, b.lower_n), b.upper_n)
            want = _repair_sum(f1, b, target, 1.0 / np.where(f1 >= 0.0, h_p, h_m))
            assert far == e_far
            n_far += far is not None
            assert np.allclose(got, want, rtol=1e-12, atol=1e-9 * (1.0 + abs(target)))
    assert 0 < n_far < 240  # both outcomes of the box check were exercised


def test_saturation_flags_loop_equals_the_vectorised_form() -> None:
    rng = np.random.default_rng(21)
    hits = 0
    for n in (1, 8, 16):
        for _ in range(200):
            b = _bounds(rng, n)
            f = np.where(rng.random(n) < 0.3, b.upper_n,
                         np.where(rng.random(n) < 0.3, b.lower_n,
                                  rng.uniform(b.lower_n, b.upper_n)))
            f = f + rng.normal(0.0, 1e-3, n)
            got = saturation_flags(f, b, 0.01)
            span = np.maximum(b.upper_n - b.lower_n, 1.0)
            tol = 0.01 * span + 1e-6
            want = (((b.upper_n > tol) & (f >= b.upper_n - tol))
                    | ((np.abs(b.lower_n) > tol) & (f <= b.lower_n + tol)))
            assert got.dtype == np.bool_ and np.array_equal(got, want)
            hits += int(got.sum())
    assert hits > 0
