"""The estimator's per-wheel Python-float chains against the vectorised lines they replace
for up to ``LOOP_MAX_WHEELS`` wheels."""

from __future__ import annotations

import numpy as np

from wheel_power_manager.estimation.estimator import _forces_loop, _slip_loop
from wheel_power_manager.estimation.wheels import slip_ratio


def test_slip_loop_equals_the_vectorised_lines() -> None:
    rng = np.random.default_rng(3)
    floor = 0.3
    for n in (1, 4, 8, 16):
        for _ in range(100):
            v = float(rng.uniform(-2.0, 30.0))
            omega = rng.uniform(-5.0, 80.0, n)
            omega[rng.random(n) < 0.1] = 0.0  # stopped wheel: the floor and 1e-6 act
            radius = rng.uniform(0.3, 0.6, n)
            factor = np.copysign(rng.uniform(0.05, 1.2, n), rng.uniform(-0.2, 1.0, n))
            p11 = rng.uniform(0.0, 1e2, n)
            rvar = rng.uniform(0.0, 1e-3, n)
            common = float(rng.uniform(0.0, 1.0))
            slip, var = _slip_loop(v, omega, radius, factor, p11, rvar, common, floor)
            vw = omega * radius / factor
            den = np.maximum(np.abs(vw), floor)
            e_slip = slip_ratio(v, vw, floor)
            e_var = (common + vw * vw * (p11 / np.maximum(omega ** 2, 1e-6) + rvar)) / (den * den)
            assert np.array_equal(slip, e_slip)
            assert np.allclose(var, e_var, rtol=1e-15, atol=0.0)
            assert np.all(np.abs(slip) <= 1.0)


def test_forces_loop_equals_the_vectorised_lines_or_declines() -> None:
    rng = np.random.default_rng(4)
    noise = 20.0
    declined = 0
    for n in (1, 4, 8, 16):
        for _ in range(100):
            torque = rng.uniform(-3e3, 3e3, n)
            radius = rng.uniform(0.3, 0.6, n)
            inertia = rng.uniform(0.5, 20.0, n)
            a = float(rng.uniform(-3.0, 3.0))
            a_var = float(rng.uniform(0.0, 0.1))
            p22 = rng.uniform(0.0, 4.0, n)
            omega_dot = a / radius + rng.normal(0.0, 1.0 if n < 8 else 4.0, n)
            got = _forces_loop(torque, radius, inertia, omega_dot, p22, a, a_var, noise)
            rolling = a / radius
            own = np.abs(omega_dot - rolling) > 3.0 * np.sqrt(p22) + 2.0
            if own.any():
                assert got is None
                declined += 1
                continue
            assert got is not None
            f, var = got
            e_f = (torque - inertia * rolling) / radius
            e_var = (noise / radius) ** 2 + (inertia / radius) ** 2 * (a_var / (radius * radius))
            assert np.array_equal(f, e_f)
            assert np.allclose(var, e_var, rtol=1e-15, atol=0.0)
    assert 0 < declined < 400  # both branches were exercised
