"""The compiled baselines (allocation/baseline_kernels.py) against the numpy forms they
replace: core/tire.py's inverse, and a numpy reference of each driveline built from
problem.force_bounds / power_safe_forces and result.build_result (the implementation before
the kernels, kept here as the oracle)."""

from __future__ import annotations

import re
from dataclasses import fields, replace

import numpy as np
import pytest

from wheel_power_manager.allocation import make_allocator
from wheel_power_manager.allocation.baseline_kernels import (
    force_of_slip,
    peak_slip,
    settle,
    slip_of_force,
)
from wheel_power_manager.allocation.cycle_kernels import N_INPUT
from wheel_power_manager.allocation.problem import force_bounds, power_safe_forces, tyres_of
from wheel_power_manager.allocation.result import build_result, load_proportional_forces
from wheel_power_manager.allocation.settings import AllocatorSettings
from wheel_power_manager.core import tire
from wheel_power_manager.core.types import AllocationProblem, AllocationResult, AllocationStatus

RNG = np.random.default_rng(20261213)
_NUMBER = r"-?\d+\.\d"  # the shortfall in a message: its last digit may differ by round-off
STRATEGIES = ("equal_torque", "load_proportional", "locked")


def _tyres(n: int) -> tuple[np.ndarray, ...]:
    load = RNG.uniform(0.0, 4e4, n)
    load[RNG.random(n) < 0.1] = 0.0
    mu = RNG.uniform(0.0, 1.2, n)
    mu[RNG.random(n) < 0.05] = 0.0
    return load, mu, RNG.uniform(2.0, 20.0, n), RNG.uniform(1.05, 2.45, n), \
        RNG.uniform(-2.0, 1.0, n)


def test_slip_of_force_matches_tire_inverse() -> None:
    n = 4000
    load, mu, b, c, e = _tyres(n)
    peak = mu * load
    force = peak * RNG.uniform(-1.3, 1.3, n)  # beyond the peak both ways
    force[::17] = 0.0
    force[1::23] = -0.0
    force[2::29] = RNG.uniform(-10.0, 10.0, force[2::29].size)  # on zero-grip wheels too
    ref = tire.slip_from_force(force, load, mu, b, c, e)
    got = np.array([slip_of_force(*a) for a in zip(force, load, mu, b, c, e, strict=True)])
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-12)
    assert np.array_equal(np.sign(got), np.sign(ref))


def test_slip_of_force_propagates_nan() -> None:
    assert np.isnan(slip_of_force(np.nan, 1e4, 0.8, 10.0, 1.9, 0.97))
    assert np.isnan(slip_of_force(np.nan, 0.0, 0.8, 10.0, 1.9, 0.97))
    # An unknown grip reads as no grip (the peak slip), as in tire.slip_from_force.
    ref = tire.slip_from_force(100.0, np.nan, 0.8, 10.0, 1.9, 0.97)
    assert slip_of_force(100.0, np.nan, 0.8, 10.0, 1.9, 0.97) == pytest.approx(ref, abs=1e-12)


def test_force_and_peak_slip_match_tire() -> None:
    n = 2000
    load, mu, b, c, e = _tyres(n)
    s = RNG.uniform(-0.5, 0.5, n)
    got = np.array([force_of_slip(*a) for a in zip(s, load, mu, b, c, e, strict=True)])
    np.testing.assert_allclose(got, tire.force_n(s, load, mu, b, c, e), rtol=1e-13,
                               atol=1e-9)
    pk = np.array([peak_slip(*a) for a in zip(b, c, e, strict=True)])
    np.testing.assert_allclose(pk, tire.peak_slip(b, c, e), rtol=1e-12, atol=0.0)


def test_settle_reports_non_finite() -> None:
    inp = np.ones((N_INPUT, 2))
    bnd = np.array([[-1e3, -1e3], [1e3, 1e3]])
    force = np.array([10.0, np.nan])
    slip = np.array([0.01, 0.0])
    assert not settle(inp, bnd, 5.0, force, slip)
    assert np.isnan(force[1])


# ---------------------------------------------------------------- numpy reference drivelines
def _slip(p: AllocationProblem, f: np.ndarray) -> np.ndarray:
    t = tyres_of(p)
    return tire.slip_from_force(f, t.normal_load_n, t.friction, t.b, t.c, t.e)


def _ref_split(kind: str, p: AllocationProblem, lo: np.ndarray,
               hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = p.n_wheels
    r = p.rolling_radius_m
    demand = p.required_force_n
    if kind == "load_proportional":
        f = load_proportional_forces(p, force_bounds(p, AllocatorSettings().peak_margin))
        return f, _slip(p, f)
    if kind == "equal_torque":
        driven = (p.max_torque_nm > 0.0) if demand >= 0.0 else (p.min_torque_nm < 0.0)
        if not np.any(driven):
            return np.zeros(n), np.zeros(n)
        torque = demand / float(np.sum(1.0 / r[driven]))
        torque = min(max(torque, float(np.max((lo * r)[driven]))), float(np.min((hi * r)[driven])))
        f = np.where(driven, torque / r, 0.0)
        return f, _slip(p, f)
    t = tyres_of(p)
    driven = (p.max_torque_nm > 0.0) | (p.min_torque_nm < 0.0)
    if not np.any(driven):
        return np.zeros(n), np.zeros(n)
    ratio = np.ones(n)
    if p.wheel_speed_radps is not None:
        wd = np.asarray(p.wheel_speed_radps, dtype=float)[driven]
        if np.all(np.isfinite(wd)) and np.all(wd > 0.0):
            ratio[driven] = wd / float(np.mean(wd))
    vt = ratio * r
    s_pk = tire.peak_slip(t.b, t.c, t.e) * (1.0 - 1e-6)

    def at(u: float) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(1.0 - u / vt, -s_pk, s_pk)
        return np.where(driven, tire.force_n(s, t.normal_load_n, t.friction, t.b, t.c, t.e),
                        0.0), s

    lo_u, hi_u = 0.0, 3.0 * float(np.max(vt[driven]))
    for _ in range(60):
        mid = 0.5 * (lo_u + hi_u)
        if float(np.sum(at(mid)[0])) > demand:
            lo_u = mid
        else:
            hi_u = mid
    f, s = at(0.5 * (lo_u + hi_u))
    return f, np.where(driven, s, 0.0)


def _reference(kind: str, p: AllocationProblem) -> AllocationResult:
    st = AllocatorSettings()
    bounds = force_bounds(p, st.peak_margin)
    force, slip = _ref_split(kind, p, bounds.lower_n, bounds.upper_n)
    force = np.clip(force, bounds.lower_n, bounds.upper_n)
    clipped = power_safe_forces(p, force, slip)
    if not np.array_equal(clipped, force):
        slip = np.where(clipped == force, slip, _slip(p, clipped))
        force = clipped
    short = p.required_force_n - float(np.sum(force))
    tol = st.force_residual_abs_n + 1e-4 * abs(p.required_force_n)
    status = AllocationStatus.SATURATED if abs(short) > tol else AllocationStatus.BASELINE
    msg = f"{kind}: cannot deliver {short:.1f} N of the demand" if abs(short) > tol else ""
    return build_result(p, force, slip, status, bounds, st, message=msg)


def _problem(n: int, k: int) -> AllocationProblem:
    load = RNG.uniform(5e3, 3.5e4, n)
    mu = RNG.choice([0.1, 0.3, 0.5, 0.8, 1.0], n)
    driven = (RNG.random(n) < 0.85) & (k % 11 != 0)  # now and then no driven wheel at all
    tmax = np.where(driven, RNG.uniform(2e3, 1.2e4, n), 0.0)
    tmin = np.where(driven & (RNG.random(n) < 0.9), -RNG.uniform(2e3, 1.2e4, n), 0.0)
    r = 0.6 * (1.0 + 0.02 * RNG.uniform(-1.0, 1.0, n))
    capacity = float(np.sum(mu * load))
    demand = capacity * RNG.uniform(-1.2, 1.2)
    rate = k % 3 == 0
    speed = 0.0 if k % 7 == 0 else float(RNG.uniform(0.2, 30.0))
    wheel_speed = None
    if k % 2 == 0:
        wheel_speed = (speed + 1.0) / r * (1.0 + 0.03 * RNG.uniform(-1.0, 1.0, n))
        if k % 10 == 0:
            wheel_speed[0] = np.nan  # unusable measurement: equal ratios
    return AllocationProblem(
        speed_mps=speed, required_force_n=demand, normal_load_n=load, friction=mu,
        tire_b=RNG.uniform(5.0, 15.0, n), tire_c=RNG.uniform(1.3, 2.0, n),
        tire_e=RNG.uniform(-0.5, 0.99, n), rolling_radius_m=r,
        efficiency_positive=RNG.uniform(0.9, 1.0, n),
        efficiency_negative=RNG.uniform(0.85, 1.0, n), max_torque_nm=tmax, min_torque_nm=tmin,
        max_power_w=RNG.uniform(2e4, 2e5, n), y_m=RNG.uniform(-1.2, 1.2, n),
        yaw_moment_nm=float(RNG.uniform(-1e3, 1e3)) if k % 4 == 0 else None,
        previous_torque_nm=RNG.uniform(-4e3, 4e3, n) if rate else None,
        max_torque_step_nm=RNG.uniform(0.0, 3e3, n) if rate else None,
        wheel_speed_radps=wheel_speed)


def _assert_same(got: AllocationResult, ref: AllocationResult, scale: float) -> None:
    assert got.status is ref.status
    assert re.sub(_NUMBER, "#", got.message) == re.sub(_NUMBER, "#", ref.message)
    for f in fields(AllocationResult):
        a, b = getattr(got, f.name), getattr(ref, f.name)
        if f.name in ("status", "message"):
            continue
        if f.name == "saturated":
            # A force on a saturation threshold may flip with round-off: allow one wheel.
            assert np.sum(np.asarray(a) != np.asarray(b)) <= 1
            continue
        # Round-off: sums run in another order, the locked bisection's decisions follow them.
        tol = {"slip": 1e-12, "slip_efficiency": 1e-9, "driveline_efficiency": 1e-9,
               "p_x": 1e-9, "p_mu": 1e-9}.get(f.name, 1e-9 * scale)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=tol, err_msg=f.name)


@pytest.mark.parametrize("kind", STRATEGIES)
@pytest.mark.parametrize("n", [1, 4, 8, 16])
def test_baselines_match_numpy_reference(kind: str, n: int) -> None:
    alloc = make_allocator(kind, n)
    for k in range(120):
        p = _problem(n, k)
        got = alloc.allocate(p)
        # (the numpy reference evaluates the locked driveline's bisection up to full slip,
        # where 1 / (1 - s) is inf: numpy warns, the kernel takes the same inf silently)
        with np.errstate(divide="ignore", invalid="ignore"):
            ref = _reference(kind, p)
        scale = 1.0 + float(np.sum(p.friction * p.normal_load_n)) * max(p.speed_mps, 1.0)
        _assert_same(got, ref, scale)


@pytest.mark.parametrize("kind", STRATEGIES)
def test_bad_numbers_fall_back_with_finite_torques(kind: str) -> None:
    n = 4
    alloc = make_allocator(kind, n)
    p = _problem(n, 1)
    for bad in (replace(p, speed_mps=float("nan")),
                replace(p, normal_load_n=np.array([np.nan, 1e4, 1e4, 1e4])),
                replace(p, tire_c=np.array([1.9, 3.0, 1.9, 1.9])),
                replace(p, required_force_n=float("inf"))):
        res = alloc.allocate(bad)
        assert res.status is AllocationStatus.FALLBACK
        assert res.message.startswith(f"fallback: {kind}: invalid input")
        assert np.all(np.isfinite(res.torque_nm))
        assert np.all(res.torque_nm <= bad.max_torque_nm + 1e-9)
        assert np.all(res.torque_nm >= bad.min_torque_nm - 1e-9)


def test_wheel_speeds_as_a_list_are_accepted() -> None:
    p = _problem(4, 2)
    assert p.wheel_speed_radps is not None
    alloc = make_allocator("locked", 4)
    # Not the declared type, but the numpy form accepted it (np.asarray): keep accepting it.
    speeds = [float(w) for w in p.wheel_speed_radps]
    as_list = replace(p, wheel_speed_radps=speeds)  # type: ignore[arg-type]
    np.testing.assert_array_equal(alloc.allocate(as_list).force_n, alloc.allocate(p).force_n)
