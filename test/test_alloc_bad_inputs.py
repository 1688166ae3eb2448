"""Bad inputs never give a non-finite or out-of-limit torque: a structurally malformed
problem raises InputError, bad numbers inside a well-formed one give FALLBACK."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wheel_power_manager.allocation import STRATEGIES, build_problem, make_allocator
from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core.loads import normal_loads_n
from wheel_power_manager.core.types import AllocationProblem, AllocationStatus
from wheel_power_manager.errors import InputError

TRUCK = load_vehicle("man_10t_8x8")
LOADS = normal_loads_n(TRUCK)
ALLOCATORS = {s: make_allocator(s, 8) for s in STRATEGIES}

FIELDS = ("normal_load_n", "friction", "tire_b", "tire_c", "tire_e", "rolling_radius_m",
          "efficiency_positive", "efficiency_negative", "max_torque_nm", "min_torque_nm",
          "max_power_w", "y_m", "previous_torque_nm")
BAD = st.sampled_from([np.nan, np.inf, -np.inf, -1.0, -25000.0, 0.0, 1e300, 3.0])


def _good(**kw: object) -> AllocationProblem:
    args: dict[str, object] = dict(speed_mps=5.0, required_force_n=40000.0,
                                   normal_load_n=LOADS, friction=0.8, tire_b=10.0,
                                   tire_c=1.9, tire_e=0.97,
                                   previous_torque_nm=np.full(8, 800.0),
                                   max_torque_step_nm=np.full(8, 5000.0))
    args.update(kw)
    return build_problem(TRUCK, **args)  # type: ignore[arg-type]


def _assert_safe(prob: AllocationProblem, res: object) -> None:
    t = res.torque_nm  # type: ignore[attr-defined]
    assert t.shape == (8,)
    assert np.all(np.isfinite(t))
    assert np.all(np.isfinite(res.force_n))  # type: ignore[attr-defined]
    # Inside the vehicle's real limits, whatever numbers the problem carried.
    assert np.all(t <= TRUCK.max_torque_nm + 1e-9) and np.all(t >= TRUCK.min_torque_nm - 1e-9)
    # Never more than the (valid) grip allows.
    with np.errstate(invalid="ignore"):
        peak = np.abs(prob.friction * prob.normal_load_n)
    radius = np.where(np.isfinite(prob.rolling_radius_m), np.abs(prob.rolling_radius_m), 0.0)
    grip = np.where(np.isfinite(peak), peak * radius, 0.0)
    assert np.all(np.abs(t) <= grip + 1e-6)


@settings(max_examples=150, derandomize=True, deadline=None)
@given(field=st.sampled_from(FIELDS), wheel=st.integers(0, 7), value=BAD,
       strategy=st.sampled_from(STRATEGIES))
def test_one_bad_number_in_a_per_wheel_array(field: str, wheel: int, value: float,
                                             strategy: str) -> None:
    prob = _good()
    arr = np.array(getattr(prob, field), dtype=float)
    arr[wheel] = value
    prob = dataclasses.replace(prob, **{field: arr})
    res = ALLOCATORS[strategy].allocate(prob)
    _assert_safe(prob, res)
    if not np.isfinite(value):
        assert res.status is AllocationStatus.FALLBACK
        assert "bad input" in res.message and field in res.message


@settings(max_examples=60, derandomize=True, deadline=None)
@given(speed=st.sampled_from([np.nan, np.inf, -np.inf, -3.0, -1e-9]),
       demand=st.sampled_from([np.nan, np.inf, -np.inf, 40000.0, 0.0]),
       strategy=st.sampled_from(STRATEGIES))
def test_bad_scalars_fall_back(speed: float, demand: float, strategy: str) -> None:
    prob = dataclasses.replace(_good(), speed_mps=speed, required_force_n=demand)
    res = ALLOCATORS[strategy].allocate(prob)
    assert res.status is AllocationStatus.FALLBACK
    _assert_safe(prob, res)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(loads=st.lists(st.one_of(st.floats(-5e4, 8e4), st.sampled_from([np.nan, np.inf])),
                      min_size=8, max_size=8),
       mu=st.lists(st.floats(0.0, 1.2), min_size=8, max_size=8),
       demand=st.floats(-2e5, 2e5), speed=st.floats(0.0, 40.0),
       strategy=st.sampled_from(STRATEGIES))
def test_random_states_are_always_safe(loads: list[float], mu: list[float], demand: float,
                                       speed: float, strategy: str) -> None:
    prob = _good(normal_load_n=np.array(loads), friction=np.array(mu),
                 required_force_n=demand, speed_mps=speed)
    res = ALLOCATORS[strategy].allocate(prob)
    _assert_safe(prob, res)
    valid = all(np.isfinite(x) and x >= 0.0 for x in loads)
    assert (res.status is AllocationStatus.FALLBACK) == (not valid)


def test_no_grip_anywhere_is_saturated_with_zero_torque() -> None:
    res = ALLOCATORS["optimal"].allocate(_good(friction=0.0))
    assert res.status is AllocationStatus.SATURATED
    assert np.all(res.torque_nm == 0.0)
    assert res.unallocated_force_n == pytest.approx(40000.0)


def test_zero_speed_is_optimal() -> None:
    res = ALLOCATORS["optimal"].allocate(_good(speed_mps=0.0))
    assert res.status is AllocationStatus.OPTIMAL
    assert np.all(np.isfinite(res.torque_nm))


def test_structural_errors_raise_input_error() -> None:
    prob = _good()
    alloc = make_allocator("optimal", 8)
    with pytest.raises(InputError, match="friction"):
        alloc.allocate(dataclasses.replace(prob, friction=np.ones(7)))
    with pytest.raises(InputError, match="normal_load_n"):
        alloc.allocate(dataclasses.replace(prob, normal_load_n=np.zeros(0)))
    with pytest.raises(InputError, match="wheel_speed_radps"):
        alloc.allocate(dataclasses.replace(prob, wheel_speed_radps=np.ones(3)))
    with pytest.raises(InputError, match="4 wheels"):
        alloc.allocate(build_problem(load_vehicle("hmmwv_4x4"), speed_mps=1.0,
                                     required_force_n=1.0, normal_load_n=1e4, friction=0.8,
                                     tire_b=10.0, tire_c=1.9, tire_e=0.97))
    with pytest.raises(InputError, match="tire_b"):
        build_problem(TRUCK, speed_mps=1.0, required_force_n=1.0, normal_load_n=LOADS,
                      friction=0.8, tire_b=np.ones(5), tire_c=1.9, tire_e=0.97)
    with pytest.raises(InputError):
        make_allocator("optimal", 0)
    for strategy in STRATEGIES:
        with pytest.raises(InputError):
            ALLOCATORS[strategy].allocate(dataclasses.replace(prob, y_m=np.ones((8, 1))))


def test_allocator_recovers_after_a_fallback() -> None:
    alloc = make_allocator("optimal", 8)
    bad = dataclasses.replace(_good(), friction=np.full(8, np.nan))
    assert alloc.allocate(bad).status is AllocationStatus.FALLBACK
    good = alloc.allocate(_good())
    assert good.status is AllocationStatus.OPTIMAL
    assert good.total_force_n == pytest.approx(40000.0, rel=1e-4)


def test_tyre_without_a_peak_is_rejected() -> None:
    # E = 1 and C below π / (2 atan(π/2)): the force never reaches μ R_z.
    c = np.full(8, 1.9)
    c[2] = 1.3
    res = ALLOCATORS["optimal"].allocate(_good(tire_c=c, tire_e=1.0))
    assert res.status is AllocationStatus.FALLBACK and "tire_c[2]" in res.message
    assert res.torque_nm[2] == 0.0 and np.all(np.isfinite(res.torque_nm))
