"""Compiled kernels (core/jit.py) for the start and the end of an optimal-allocation cycle:
the force scale and start point, the final residual checks, and the result's torques,
power flows, mobility indices and saturation flags (the numbers ``result.build_result``
computes with core/efficiency.py, which stays the reference)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel
from .cycle_kernels import (
    B_HI,
    B_LO,
    B_PEAK,
    I_EN,
    I_EP,
    I_LOAD,
    I_MU,
    I_PMAX,
    I_R,
    I_TMAX,
    I_TMIN,
    I_Y,
    clip_to_sum,
)

F64 = npt.NDArray[np.float64]
B8 = npt.NDArray[np.bool_]

_EPS_W = 1e-9  # core.efficiency: below this no power flows
#: final_check's codes
FINAL_OK, FINAL_NOT_FINITE, FINAL_SUM, FINAL_OUTSIDE = 0, 1, 2, 3


@kernel("UniTuple(float64, 2)(float64[:, :], float64[:, :], float64, boolean, float64[:], "
        "float64[:])")
def cycle_start(inp: F64, bparts: F64, demand: float, have_last: bool, last_force: F64,
                f0: F64) -> tuple[float, float]:
    """The start point ``f0`` (last cycle's forces inside ±peak, else the demand split in
    proportion to the peak forces inside the friction and torque limits) and the scales
    (f_ref: the mean peak force of the wheels with grip, ≥ 1 N; y_ref: the largest |y|,
    ≥ 0.1 m)."""
    n = f0.shape[0]
    total = 0.0
    n_grip = 0
    y_ref = 0.1
    for i in range(n):
        p = bparts[B_PEAK, i]
        if p > 0.0:
            total += p
            n_grip += 1
        y = abs(inp[I_Y, i])
        y_ref = y if y > y_ref else y_ref
    f_ref = total / n_grip if n_grip else 1.0
    f_ref = f_ref if f_ref > 1.0 else 1.0
    for i in range(n):
        peak = bparts[B_PEAK, i]
        if have_last:
            g = last_force[i]
            g = -peak if -peak > g else g
            f0[i] = peak if peak < g else g
        else:
            share = peak / total if total > 0.0 else 0.0
            g = demand * share
            lo = bparts[B_LO, i]
            g = lo if lo > g else g
            hi = bparts[B_HI, i]
            f0[i] = hi if hi < g else g
    return f_ref, y_ref


@kernel("UniTuple(float64, 2)(float64[:], float64[:, :], float64, float64, float64)")
def final_check(force: F64, bnd: F64, target: float, abs_tol: float,
                rel_tol: float) -> tuple[float, float]:
    """The allocator's own checks on the final forces: (code, |Σ F − target|)."""
    total = 0.0
    for i in range(force.shape[0]):
        if not math.isfinite(force[i]):
            return float(FINAL_NOT_FINITE), 0.0
        total += force[i]
    err = abs(total - target)
    if err > abs_tol + rel_tol * abs(target):
        return float(FINAL_SUM), err
    for i in range(force.shape[0]):
        lo = bnd[0, i]
        hi = bnd[1, i]
        tol = 1e-9 * (1.0 + abs(hi) + abs(lo))
        if not (force[i] <= hi + tol and force[i] >= lo - tol):
            return float(FINAL_OUTSIDE), err
    return float(FINAL_OK), err


def _index(resistance: float, capacity: float) -> float:
    if capacity <= 0.0:
        return 1.0 if resistance <= 0.0 else -math.inf
    return 1.0 - resistance / capacity


_index_k = kernel("float64(float64, float64)")(_index)


@kernel("UniTuple(float64, 9)(float64[:, :], float64, float64, float64[:], float64[:], "
        "float64[:, :], float64, float64[:], boolean[:])")
def result_quantities(inp: F64, speed: float, demand: float, force: F64, slip: F64, bnd: F64,
                      saturation_fraction: float, torque: F64,
                      saturated: B8) -> tuple[float, float, float, float, float, float, float,
                                              float, float]:
    """Torques (clipped to the torque limits) and saturation flags into the output arrays;
    returns (Σ F, Σ y F, input power, slip loss, source power, η_δ, η_M, p_x, p_μ) with the
    definitions of core.efficiency.power_flows / mobility_indices and
    result.saturation_flags."""
    total = 0.0
    yaw = 0.0
    sum_g = 0.0
    sum_gs = 0.0
    source = 0.0
    grip = 0.0
    drive = 0.0
    for i in range(force.shape[0]):
        f = force[i]
        s = slip[i]
        r = inp[I_R, i]
        t = f * r
        t = inp[I_TMIN, i] if inp[I_TMIN, i] > t else t
        torque[i] = inp[I_TMAX, i] if inp[I_TMAX, i] < t else t
        total += f
        yaw += inp[I_Y, i] * f
        g = f / (1.0 - s)  # F V_t / V
        sum_g += g
        sum_gs += g * s
        p = g * speed
        source += p / inp[I_EP, i] if p >= 0.0 else p * inp[I_EN, i]
        # p_x counts what the wheel can put down this instant: friction, torque and power
        # (the power cap at the current slip, P (1 − s) / V).
        cap = inp[I_TMAX, i]
        if speed > 1e-6:
            pcap = inp[I_PMAX, i] * (1.0 - s) / speed * r
            cap = pcap if pcap < cap else cap
        mu_rz = inp[I_MU, i] * inp[I_LOAD, i]
        grip += mu_rz
        c = cap / r
        drive += c if c < mu_rz else mu_rz
        lo = bnd[0, i]
        hi = bnd[1, i]
        span = hi - lo
        tol = saturation_fraction * (span if span > 1.0 else 1.0) + 1e-6
        saturated[i] = (hi > tol and f >= hi - tol) or (abs(lo) > tol and f <= lo + tol)
    p_in = sum_g * speed
    eta_slip = 1.0 if abs(sum_g) < _EPS_W else 1.0 - sum_gs / sum_g
    if abs(p_in) < _EPS_W:
        eta_drl = 1.0
    elif p_in > 0.0:
        eta_drl = p_in / source if source > 0.0 else 0.0
    else:
        eta_drl = source / p_in if source < 0.0 else 0.0
    return (total, yaw, p_in, sum_gs * speed, source, eta_slip, eta_drl,
            _index_k(demand, drive), _index_k(demand, grip))


@kernel("UniTuple(float64, 13)(float64[:, :], float64, float64, float64[:], float64[:], "
        "float64[:, :], float64, float64, float64, float64[:], boolean[:])")
def finish_cycle(inp: F64, speed: float, demand: float, force: F64, slip: F64, bnd: F64,
                 abs_tol: float, rel_tol: float, saturation_fraction: float, torque: F64,
                 saturated: B8) -> tuple[float, float, float, float, float, float, float,
                                         float, float, float, float, float, float]:
    """:func:`final_check` against the target clip(demand, Σ lower, Σ upper), then
    :func:`result_quantities`: (code, |Σ F − target|, target, and its nine values; those
    are meaningful only when code is FINAL_OK), then the largest |y| of the wheels (m; 0
    without wheels: the yaw check's lever, max is exact so it equals numpy's)."""
    target = clip_to_sum(demand, bnd)
    code, err = final_check(force, bnd, target, abs_tol, rel_tol)
    q = result_quantities(inp, speed, demand, force, slip, bnd, saturation_fraction, torque,
                          saturated)
    lever = 0.0
    for i in range(force.shape[0]):
        y = abs(inp[I_Y, i])
        lever = y if y > lever else lever
    return (code, err, target, q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], lever)
