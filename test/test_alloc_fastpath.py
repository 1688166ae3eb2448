"""The per-wheel Python-float paths written for speed against their vectorised forms."""

from __future__ import annotations

import dataclasses

import numpy as np

from wheel_power_manager.allocation.wheel_loss import BranchModel, CycleLossModel, TyreArrays


def _wheels(rng: np.random.Generator, n: int) -> tuple[TyreArrays, np.ndarray, np.ndarray]:
    load = rng.uniform(2e3, 4e4, n)
    load[rng.random(n) < 0.1] = 0.0  # wheels in the air: no grip
    t = TyreArrays(load, rng.uniform(0.1, 1.1, n), rng.uniform(4, 12, n),
                   rng.uniform(1.4, 2.3, n), rng.uniform(-1.0, 1.0, n))
    return t, rng.uniform(0.85, 0.99, n), rng.uniform(0.85, 0.99, n)


def test_loop_evaluation_equals_the_vectorised_one() -> None:
    rng = np.random.default_rng(11)
    for n in (1, 4, 8, 16):
        for _ in range(30):
            t, ep, en = _wheels(rng, n)
            f = rng.uniform(-0.99, 0.99, n) * t.peak_n
            model = CycleLossModel(t, ep, en)
            prev = model._evaluate_vector(0.7 * f, None)
            for guess in (None, model.guess(prev, 0.7 * f, f)):
                loop = model._evaluate_loop(f, guess)
                vec = model._evaluate_vector(f, guess)
                for field in dataclasses.fields(loop):
                    a = getattr(loop, field.name)
                    b = getattr(vec, field.name)
                    assert a.shape == b.shape == (n,)
                    scale = np.maximum(np.abs(b), 1.0)
                    assert np.all(np.abs(a - b) <= 1e-9 * scale), field.name


def test_evaluate_dispatches_on_the_wheel_count() -> None:
    rng = np.random.default_rng(2)
    for n in (8, CycleLossModel.LOOP_MAX_WHEELS + 8):
        t, ep, en = _wheels(rng, n)
        f = rng.uniform(-0.9, 0.9, n) * t.peak_n
        model = CycleLossModel(t, ep, en)
        ev = model.evaluate(f)
        np.testing.assert_allclose(ev.slip, model._evaluate_vector(f, None).slip,
                                   rtol=1e-9, atol=1e-12)


def _gap_reference(ev0: BranchModel, ev1: BranchModel, f0: np.ndarray, f1: np.ndarray,
                   lo: np.ndarray, hi: np.ndarray, f_ref: float, h_p: np.ndarray,
                   h_m: np.ndarray) -> float:
    """The loss-gap estimate on whole arrays (the form before the per-wheel loop)."""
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


def test_gap_estimate_loop_equals_the_array_form() -> None:
    from wheel_power_manager.allocation.problem import ForceBounds
    from wheel_power_manager.allocation.qp import OptimalAllocator

    rng = np.random.default_rng(4)
    for n in (1, 4, 8, 16):
        for _ in range(50):
            t, ep, en = _wheels(rng, n)
            model = CycleLossModel(t, ep, en)
            f0 = rng.uniform(-0.9, 0.9, n) * t.peak_n
            f1 = rng.uniform(-0.9, 0.9, n) * t.peak_n
            lo = np.minimum(f1, 0.0) - rng.choice([0.0, 100.0], n)
            hi = np.maximum(f1, 0.0) + rng.choice([0.0, 100.0], n)
            ev0, ev1 = model.evaluate(f0), model.evaluate(f1)
            f_ref = float(max(t.peak_n.mean(), 1.0))
            h_p = rng.uniform(0.1, 2.0, n)
            h_m = rng.uniform(0.1, 2.0, n)
            got = OptimalAllocator._gap_estimate(ev0, ev1, f0, f1, ForceBounds(lo, hi), f_ref,
                                                 h_p, h_m)
            want = _gap_reference(ev0, ev1, f0, f1, lo, hi, f_ref, h_p, h_m)
            assert abs(got - want) <= 1e-12 * max(abs(want), 1e-300)


def test_evaluate_near_equals_evaluate_with_the_guess() -> None:
    rng = np.random.default_rng(6)
    for n in (3, 8, CycleLossModel.LOOP_MAX_WHEELS + 4):
        for _ in range(20):
            t, ep, en = _wheels(rng, n)
            model = CycleLossModel(t, ep, en)
            f0 = rng.uniform(-0.9, 0.9, n) * t.peak_n
            f1 = f0 + rng.uniform(-0.1, 0.1, n) * t.peak_n
            f1 = np.clip(f1, -0.95 * t.peak_n, 0.95 * t.peak_n)
            ev0 = model.evaluate(f0)
            near = model.evaluate_near(ev0, f0, f1)
            plain = model.evaluate(f1, model.guess(ev0, f0, f1))
            for field in dataclasses.fields(near):
                np.testing.assert_allclose(getattr(near, field.name), getattr(plain, field.name),
                                           rtol=1e-12, atol=1e-15)
