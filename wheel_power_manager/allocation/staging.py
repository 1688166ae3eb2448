"""Getting one cycle's problem into the allocator's input block and checking its numbers, in
one kernel call (cycle_kernels.stage_problem).

Every per-cycle number is checked every cycle, the vehicle's constants included: in the
kernel that costs well under a microsecond, less than any cache of "already validated"
arrays would (a cache would have to prove the arrays did not change).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..core.types import AllocationProblem
from ..core.vehicle import FloatArray
from .cycle_kernels import STAGE_BAD_SHAPE, stage_problem
from .problem import check_structure

_EMPTY = np.zeros(0)


def stage(problem: AllocationProblem, inp: FloatArray) -> int:
    """Copy ``problem`` into ``inp`` (cycle_kernels' ``I_*`` rows) and check it: STAGE_OK,
    STAGE_BAD_NUMBER (describe_bad_numbers names it) or STAGE_BAD_SHAPE (a length other than
    ``inp``'s wheel count).  Raises InputError for a malformed problem (not 1-D)."""
    p = problem
    w = p.wheel_speed_radps  # only the locked baseline reads it: its length is all
    if w is not None and getattr(w, "shape", None) != (inp.shape[1],):
        check_structure(problem)
        return STAGE_BAD_SHAPE
    prev = p.previous_torque_nm
    step = p.max_torque_step_nm
    mz = p.yaw_moment_nm
    try:
        # The usual case, float64 1-D arrays, in one call (written out: the cycle's cost is
        # the call's arguments, so no tuples are built on the way).
        if prev is not None and step is not None:
            return int(stage_problem(
                float(p.speed_mps), float(p.required_force_n),
                0.0 if mz is None else float(mz), mz is not None, p.normal_load_n,
                p.friction, p.tire_b, p.tire_c, p.tire_e, p.rolling_radius_m,
                p.efficiency_positive, p.efficiency_negative, p.max_torque_nm,
                p.min_torque_nm, p.max_power_w, p.y_m, True, prev, step, inp))
        return _stage(problem, inp, convert=False)
    except TypeError:
        # Not float64 1-D arrays (lists, integers, 2-D): the structure check raises for
        # a malformed problem; anything well formed is converted and staged.
        if check_structure(problem) != inp.shape[1]:
            return STAGE_BAD_SHAPE
        return _stage(problem, inp, convert=True)


def _f64(value: ArrayLike) -> FloatArray:
    # Always a copy: a read-only float64 array (a view of a message buffer) is refused by
    # the kernel's signature just like a list, and would be handed back as it is.
    return np.array(value, dtype=float, order="C")


def rate_inputs(p: AllocationProblem) -> tuple[bool, FloatArray, FloatArray]:
    """The rate limit as the kernels take it: whether there is one, the previous torque and
    the largest step (empty arrays when there is none)."""
    prev, step = p.previous_torque_nm, p.max_torque_step_nm
    if prev is None or step is None:
        return False, _EMPTY, _EMPTY
    return True, prev, step


def _stage(p: AllocationProblem, inp: FloatArray, *, convert: bool) -> int:
    has_rate, *rate = rate_inputs(p)
    a = (p.normal_load_n, p.friction, p.tire_b, p.tire_c, p.tire_e, p.rolling_radius_m,
         p.efficiency_positive, p.efficiency_negative, p.max_torque_nm, p.min_torque_nm,
         p.max_power_w, p.y_m, rate[0], rate[1])
    if convert:
        a = tuple(_f64(v) for v in a)  # type: ignore[assignment]
    mz = p.yaw_moment_nm
    return int(stage_problem(float(p.speed_mps), float(p.required_force_n),
                             0.0 if mz is None else float(mz), mz is not None, a[0], a[1],
                             a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11],
                             has_rate, a[12], a[13], inp))
