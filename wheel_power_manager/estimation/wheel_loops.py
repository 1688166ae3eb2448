"""The estimator's per-wheel chains on Python floats, for up to :data:`LOOP_MAX_WHEELS`
wheels: on arrays this short one numpy call costs about as much as 30 float operations.
Each function is the same formulas, in the same order, as the vectorised lines in
:mod:`.estimator` that still run above that count (test_estim_fastpath compares them)."""

from __future__ import annotations

import math

import numpy as np

from ..core.vehicle import BoolArray, FloatArray

#: Up to this many wheels the per-wheel chains run on Python floats: one numpy call on a
#: short array costs about as much as 30 float operations.
LOOP_MAX_WHEELS = 16


def slip_loop(v: float, omega: FloatArray, radius: FloatArray, factor: FloatArray,
              p11: FloatArray, radius_var: FloatArray, common: float,
              floor_mps: float) -> tuple[FloatArray, FloatArray]:
    """Slip (:func:`slip_ratio`) and its variance per wheel on Python floats: the same
    formulas in the same order as the vectorised lines in ``_finish``."""
    slip: list[float] = []
    var: list[float] = []
    for o, r, c, q11, rv in zip(omega.tolist(), radius.tolist(), factor.tolist(),
                                p11.tolist(), radius_var.tolist(), strict=True):
        vw = o * r / c
        den = max(abs(vw), floor_mps)  # NaN stays NaN, as in np.maximum
        slip.append(min(max((vw - v) / den, -1.0), 1.0))
        var.append((common + vw * vw * (q11 / max(o * o, 1e-6) + rv)) / (den * den))
    return np.array(slip, dtype=float), np.array(var, dtype=float)


def forces_loop(torque: FloatArray, radius: FloatArray, inertia: FloatArray,
                omega_dot: FloatArray, p22: FloatArray, a: float, a_var: float,
                torque_noise_nm: float) -> tuple[FloatArray, FloatArray] | None:
    """``_forces`` for the usual cycle (every torque known, no wheel on its own ω̇) on
    Python floats; None when a wheel leaves the rolling line (the vector path handles it)."""
    f: list[float] = []
    var: list[float] = []
    for tq, r, j, wd, q22 in zip(torque.tolist(), radius.tolist(), inertia.tolist(),
                                 omega_dot.tolist(), p22.tolist(), strict=True):
        rolling = a / r
        if not q22 >= 0.0 or abs(wd - rolling) > 3.0 * math.sqrt(q22) + 2.0:
            return None  # (a NaN variance goes to the vector path too)
        f.append((tq - j * rolling) / r)
        tn = torque_noise_nm / r
        jr = j / r
        var.append(tn * tn + jr * jr * (a_var / (r * r)))  # x * x: numpy's ** 2
    return np.array(f, dtype=float), np.array(var, dtype=float)


def equivalent_speed_loop(v_wheel: FloatArray, r_eff: FloatArray, slip_m: FloatArray,
                          slip_m_var: FloatArray, radius_var: FloatArray,
                          noise_radps: float) -> tuple[FloatArray, FloatArray]:
    """Each wheel's vehicle-speed equivalent ``ω r (1 − s_model)`` and its variance, m/s
    and m²/s², on Python floats (NaN where the wheel has no sample, as in the vector form)."""
    v_eq: list[float] = []
    var: list[float] = []
    for vw, re, sm, smv, rv in zip(v_wheel.tolist(), r_eff.tolist(), slip_m.tolist(),
                                   slip_m_var.tolist(), radius_var.tolist(), strict=True):
        one_minus = 1.0 - sm
        v_eq.append(vw * one_minus)
        e = re * noise_radps * one_minus
        var.append(vw * vw * (smv + rv) + e * e)
    return np.array(v_eq, dtype=float), np.array(var, dtype=float)


def fuse_loop(cand: BoolArray, v_eq: FloatArray, v_var: FloatArray, speed_mps: float,
              speed_var: float, gate2: float) -> tuple[float, float] | None:
    """``_fuse_wheels``' usual cycle on Python floats: the inverse-variance mean of the
    candidate wheels inside the gate and its variance, (m/s, m²/s²).  None when no wheel
    passes the gate or a variance is not positive (the vector path handles those)."""
    wsum = 0.0
    wz = 0.0
    for c, ve, vv in zip(cand.tolist(), v_eq.tolist(), v_var.tolist(), strict=True):
        if not c:
            continue
        nu = ve - speed_mps
        if nu * nu <= gate2 * (speed_var + vv):
            if not vv > 0.0:
                return None
            w = 1.0 / vv
            wsum += w
            wz += w * ve
    if wsum <= 0.0:
        return None
    return wz / wsum, 1.0 / wsum


def jump_loop(fresh: BoolArray, initialised: BoolArray, nu: FloatArray, s_nu: FloatArray,
              sigma: float, max_step_radps: float) -> BoolArray | None:
    """The jump test of ``step`` (a fresh sample beyond the gate and the physical ω̇ limit of
    an initialised wheel) on Python floats; None if a variance is negative or NaN."""
    out: list[bool] = []
    for f, ini, v, sv in zip(fresh.tolist(), initialised.tolist(), nu.tolist(), s_nu.tolist(),
                             strict=True):
        if not sv >= 0.0:
            return None
        out.append(bool(f and ini and abs(v) > sigma * math.sqrt(sv) + max_step_radps))
    return np.array(out, dtype=bool)
