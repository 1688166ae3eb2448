"""Normal loads: static + longitudinal (a_x, grade) + lateral load transfer.

A vehicle with more than two axles is statically indeterminate, so the loads come from the
suspension: the chassis is a rigid body on one spring per wheel.  Its heave z, pitch and roll
deflect wheel i by ``δ_i = z + x_i θ + y_i φ`` (small angles) and ``R_z,i = k_i δ_i``.  The three
unknowns follow from the three equilibrium equations (vertical force, pitch and roll
moments about the reference point), so the loads balance the weight and the moments exactly
for any number of axles.  A wheel that would pull (δ_i < 0) lifts off: it is removed and the
system is solved again with the remaining wheels.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .vehicle import GRAVITY_MPS2, FloatArray, VehicleParams


def normal_loads_n(vehicle: VehicleParams, accel_x_mps2: float = 0.0,
                   accel_y_mps2: float = 0.0, grade_rad: float = 0.0,
                   bank_rad: float = 0.0) -> FloatArray:
    """Per-wheel normal load R_z,i in N.

    ``accel_x_mps2``: longitudinal acceleration of the chassis (forward +) — inertia loads
    the rear axles.  ``accel_y_mps2``: lateral acceleration (left +, i.e. a left turn) —
    loads the right wheels.  ``grade_rad``: uphill + — loads the rear axles.
    ``bank_rad``: road slope about x (left side up +) — loads the right wheels.
    """
    for name, val in (("accel_x_mps2", accel_x_mps2), ("accel_y_mps2", accel_y_mps2),
                      ("grade_rad", grade_rad), ("bank_rad", bank_rad)):
        if not np.isfinite(val):
            raise InputError(f"normal_loads_n: {name} is not finite ({val})")
    m = vehicle.mass_kg
    weight = m * GRAVITY_MPS2
    h = vehicle.cg_height_m
    fz = weight * np.cos(grade_rad) * np.cos(bank_rad)
    # Pitch moment about the reference point, positive when it loads wheels at positive x:
    # weight acts at cg_x; inertia (m a_x) and the grade component of weight act at the CG
    # height and pitch the body backwards (load to negative x).
    my = fz * vehicle.cg_x_m - (m * accel_x_mps2 + weight * np.sin(grade_rad)) * h
    # Roll moment, positive when it loads wheels at positive y (left).
    mx = fz * vehicle.cg_y_m - (m * accel_y_mps2 - weight * np.sin(bank_rad)) * h
    return solve_loads(vehicle.wheel_x_m, vehicle.wheel_y_m,
                       vehicle.suspension_stiffness_npm, fz, my, mx)


def solve_loads(x_m: FloatArray, y_m: FloatArray, stiffness_npm: FloatArray,
                total_n: float, moment_x_nm: float, moment_y_nm: float) -> FloatArray:
    """Loads R_i ≥ 0 with ``Σ R_i = total``, ``Σ R_i x_i = moment_x``, ``Σ R_i y_i = moment_y``
    for a rigid body on springs of stiffness k_i (``moment_x`` is the moment arm sum in x).
    """
    n = x_m.shape[0]
    active = np.ones(n, dtype=bool)
    loads = np.zeros(n)
    rhs = np.array([total_n, moment_x_nm, moment_y_nm])
    for _ in range(n):
        g = np.vstack([np.ones(n), x_m, y_m])[:, active]  # 3 × n_active
        k = stiffness_npm[active]
        kmat = (g * k) @ g.T
        # A line of wheels (one axle, or all wheels on one side) cannot carry a moment about
        # that line: lstsq gives the minimum-norm deflection and the residual says so.
        q, *_ = np.linalg.lstsq(kmat, rhs, rcond=None)
        r = k * (g.T @ q)
        if np.all(r >= -1e-9 * max(abs(total_n), 1.0)):
            residual = g @ r - rhs
            if np.any(np.abs(residual) > 1e-6 * (np.abs(rhs) + max(abs(total_n), 1.0))):
                break  # the remaining wheels cannot balance the moments: tipping
            loads[:] = 0.0
            loads[active] = np.maximum(r, 0.0)
            return loads
        # Lift the most negative wheel and re-solve: it carries nothing.
        idx = np.flatnonzero(active)[np.argmin(r)]
        active[idx] = False
        if active.sum() == 0:
            break
    raise InputError("normal loads: the vehicle tips over (no wheel set can carry the load)")
