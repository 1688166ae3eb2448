"""Random allocation problems for the tests that compare two forms of the same computation
(kernels against numpy, the fused call against the step-by-step path)."""

from __future__ import annotations

import dataclasses

import numpy as np

from wheel_power_manager.core.types import AllocationProblem, AllocationResult


def random_problem(rng: np.random.Generator, n: int, *, rate: bool, yaw: bool = False,
                   sided: bool = False, wheel_speeds: bool = False) -> AllocationProblem:
    """Loads, tyres, limits and efficiencies drawn over their plausible ranges.  ``sided``:
    lateral positions alternating left/right (as real wheels are) instead of anywhere;
    ``wheel_speeds``: measured wheel speeds half of the time."""
    load = rng.uniform(3e3, 4e4, n)
    tmax = rng.uniform(2e3, 2e4, n)
    return AllocationProblem(
        speed_mps=float(rng.uniform(0.0, 30.0)), required_force_n=float(rng.uniform(-2e4, 6e4)),
        normal_load_n=load, friction=rng.uniform(0.1, 1.0, n), tire_b=rng.uniform(4, 12, n),
        tire_c=rng.uniform(1.4, 2.3, n), tire_e=rng.uniform(-1.0, 0.99, n),
        rolling_radius_m=rng.uniform(0.3, 0.6, n), efficiency_positive=rng.uniform(0.85, 1, n),
        efficiency_negative=rng.uniform(0.85, 1, n), max_torque_nm=tmax,
        min_torque_nm=-tmax * rng.choice([0.0, 1.0], n), max_power_w=rng.uniform(2e4, 2e5, n),
        y_m=(np.tile([1.0, -1.0], n // 2) * rng.uniform(0.5, 1.5, n) if sided
             else rng.uniform(-1.5, 1.5, n)),
        yaw_moment_nm=float(rng.uniform(-2e4, 2e4)) if yaw else None,
        previous_torque_nm=rng.uniform(-5e3, 5e3, n) if rate else None,
        max_torque_step_nm=rng.uniform(0.0, 3e3, n) if rate else None,
        wheel_speed_radps=(rng.uniform(5.0, 40.0, n) if wheel_speeds and rng.random() < 0.5
                           else None))


def assert_same_result(a: AllocationResult, b: AllocationResult) -> None:
    """Two allocation results equal field by field, bit for bit and of the same types,
    but for the solve time (OSQP's clock)."""
    for f in dataclasses.fields(AllocationResult):
        if f.name == "solve_time_us":
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert type(x) is type(y), f.name
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), f.name
        elif isinstance(x, float):
            assert np.float64(x).tobytes() == np.float64(y).tobytes(), f.name
        else:
            assert x == y, f.name
