"""The estimator's per-wheel Python-float chains against the vectorised lines they replace
for up to ``LOOP_MAX_WHEELS`` wheels."""

from __future__ import annotations

import numpy as np

from wheel_power_manager.estimation.wheel_loops import (
    equivalent_speed_loop,
    forces_loop,
    fuse_loop,
    jump_loop,
    slip_loop,
)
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
            slip, var = slip_loop(v, omega, radius, factor, p11, rvar, common, floor)
            vw = omega * radius / factor
            den = np.maximum(np.abs(vw), floor)
            e_slip = slip_ratio(v, vw, floor)
            e_var = (common + vw * vw * (p11 / np.maximum(omega ** 2, 1e-6) + rvar)) / (den * den)
            assert np.array_equal(slip, e_slip)
            assert np.array_equal(var, e_var)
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
            got = forces_loop(torque, radius, inertia, omega_dot, p22, a, a_var, noise)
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
            assert np.array_equal(var, e_var)
    assert 0 < declined < 400  # both branches were exercised


def test_equivalent_speed_loop_equals_the_vectorised_lines() -> None:
    rng = np.random.default_rng(6)
    for n in (1, 8, 16):
        for _ in range(100):
            v_wheel = rng.uniform(-2.0, 30.0, n)
            v_wheel[rng.random(n) < 0.2] = np.nan  # no sample this cycle
            r_eff = rng.uniform(0.3, 0.6, n)
            slip_m = rng.uniform(-0.3, 0.3, n)
            slip_m_var = rng.uniform(0.0, 1e-3, n)
            rvar = rng.uniform(0.0, 1e-3, n)
            v_eq, var = equivalent_speed_loop(v_wheel, r_eff, slip_m, slip_m_var, rvar, 0.05)
            one_minus = 1.0 - slip_m
            e_v = v_wheel * one_minus
            e_var = v_wheel * v_wheel * (slip_m_var + rvar) + (r_eff * 0.05 * one_minus) ** 2
            assert np.array_equal(v_eq, e_v, equal_nan=True)
            assert np.array_equal(var, e_var, equal_nan=True)
            assert np.array_equal(np.isnan(var), np.isnan(v_wheel))


def test_fuse_loop_equals_the_vectorised_mean() -> None:
    rng = np.random.default_rng(8)
    none = 0
    for n in (1, 8, 16):
        for _ in range(200):
            cand = rng.random(n) < 0.8
            v_eq = 10.0 + rng.normal(0.0, 0.5, n)
            v_eq[rng.random(n) < 0.1] = 25.0  # a wheel that spins
            v_var = rng.uniform(1e-4, 0.1, n)
            got = fuse_loop(cand, v_eq, v_var, 10.0, 0.01, 9.0)
            nu = v_eq - 10.0
            ok = cand & (nu * nu <= 9.0 * (0.01 + v_var))
            if not ok.any():
                assert got is None
                none += 1
                continue
            w = 1.0 / v_var[ok]
            wsum = float(w.sum())
            assert got is not None
            assert np.isclose(got[0], float((w * v_eq[ok]).sum()) / wsum, rtol=1e-14, atol=0.0)
            assert np.isclose(got[1], 1.0 / wsum, rtol=1e-14, atol=0.0)
    assert none > 0
    bad = fuse_loop(np.ones(2, dtype=bool), np.array([10.0, 10.0]), np.array([0.0, 1.0]),
                     10.0, 0.01, 9.0)
    assert bad is None  # a zero variance is left to the vector path


def test_jump_loop_equals_the_vectorised_test() -> None:
    rng = np.random.default_rng(10)
    jumps = 0
    for n in (1, 8, 16):
        for _ in range(200):
            fresh = rng.random(n) < 0.9
            ini = rng.random(n) < 0.9
            nu = rng.normal(0.0, 3.0, n)
            nu[rng.random(n) < 0.05] = np.nan  # no sample: never a jump
            s_nu = rng.uniform(0.0, 1.0, n)
            got = jump_loop(fresh, ini, nu, s_nu, 4.0, 1.5)
            with np.errstate(invalid="ignore"):
                want = fresh & ini & (np.abs(nu) > 4.0 * np.sqrt(s_nu) + 1.5)
            assert got is not None and got.dtype == np.bool_
            assert np.array_equal(got, want)
            jumps += int(got.sum())
    assert jumps > 0
    assert jump_loop(np.ones(1, dtype=bool), np.ones(1, dtype=bool), np.ones(1),
                      np.array([-1.0]), 4.0, 1.5) is None
