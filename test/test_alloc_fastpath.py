"""The per-wheel Python-float paths written for speed against their vectorised forms."""

from __future__ import annotations

import dataclasses

import numpy as np

from wheel_power_manager.allocation.wheel_loss import CycleLossModel, TyreArrays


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
