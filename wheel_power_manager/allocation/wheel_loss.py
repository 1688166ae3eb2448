"""Per-wheel power loss as a function of the wheel's circumferential force, with its analytic
first and second derivatives (design.md eq. 17, 19, 23).

For a force ``F`` at vehicle speed ``V`` and slip ``s(F)`` (the Magic Formula inverse on the
stable branch), the power the driveline source must deliver minus the useful ``F V`` is

- driving,  F ≥ 0:  ``L⁺(F) = F V / (η⁺ (1 − s)) − F V``
- braking,  F = −a < 0 (slip −s(a), power flows back through η⁻):
  ``L⁻(a) = a V − η⁻ a V / (1 + s(a))``

Both branches are zero at zero force with positive slopes ``V (1/η⁺ − 1)`` and ``V (1 − η⁻)``,
so the loss of a signed force is convex with a kink at 0.  The QP therefore splits each wheel
into a driving part ``p ≥ 0`` and a braking part ``m ≥ 0`` (``F = p − m``) and models each
branch smoothly; at the optimum at most one of them is non-zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import tire
from ..core.vehicle import FloatArray

_TINY = 1e-300


@dataclass(frozen=True)
class TyreArrays:
    """Per-wheel tyre data of one cycle (D = μ R_z, N; B, C, E Magic Formula shape)."""

    normal_load_n: FloatArray
    friction: FloatArray
    b: FloatArray
    c: FloatArray
    e: FloatArray

    @property
    def peak_n(self) -> FloatArray:
        return np.asarray(self.friction * self.normal_load_n, dtype=float)

    @property
    def stiffness_n(self) -> FloatArray:
        """Slip stiffness B C D, N per unit slip."""
        return np.asarray(self.b * self.c * self.peak_n, dtype=float)


def magic_formula_derivatives(slip: FloatArray, t: TyreArrays) -> tuple[FloatArray, FloatArray]:
    """dF/ds and d²F/ds² of the Magic Formula at ``slip`` (N per unit slip, and per slip²)."""
    b, c, e, d = t.b, t.c, t.e, t.peak_n
    x = b * slip
    phi = x - e * (x - np.arctan(x))
    one_x2 = 1.0 + x * x
    dphi = 1.0 - e + e / one_x2
    d2phi = -2.0 * e * x / (one_x2 * one_x2)
    one_p2 = 1.0 + phi * phi
    theta = np.arctan(phi)
    dtheta = dphi / one_p2
    d2theta = d2phi / one_p2 - 2.0 * phi * dphi * dphi / (one_p2 * one_p2)
    sin_ct = np.sin(c * theta)
    cos_ct = np.cos(c * theta)
    df = d * c * cos_ct * dtheta * b
    d2f = d * c * (cos_ct * d2theta - c * sin_ct * dtheta * dtheta) * b * b
    return np.asarray(df, dtype=float), np.asarray(d2f, dtype=float)


@dataclass(frozen=True)
class BranchModel:
    """Loss value (W), slope (W/N = m/s) and curvature (W/N²) of both branches per wheel,
    evaluated at the wheel's current force; the branch not in use is evaluated at zero."""

    slip: FloatArray
    pos_value_w: FloatArray
    pos_grad: FloatArray
    pos_curv: FloatArray
    neg_value_w: FloatArray
    neg_grad: FloatArray
    neg_curv: FloatArray
    #: wheel power per unit speed |F| V_t / V of each branch (N) and its slope d/d|F|
    pos_power_n: FloatArray
    pos_dpower: FloatArray
    neg_power_n: FloatArray
    neg_dpower: FloatArray
    #: d|s|/d|F| at the evaluated force, per N
    dslip: FloatArray


def evaluate_branches(force_n: FloatArray, t: TyreArrays, eta_pos: FloatArray,
                      eta_neg: FloatArray, speed_mps: float) -> BranchModel:
    """Evaluate both loss branches at ``force_n`` (signed).  Wheels with zero grip must have
    zero force; they get zero slip and finite dummy derivatives."""
    a = np.abs(force_n)
    neg = force_n < 0.0
    s = tire.slip_from_force(a, t.normal_load_n, t.friction, t.b, t.c, t.e)
    df, d2f = magic_formula_derivatives(s, t)
    k = t.stiffness_n
    grip = k > 0.0
    # Slip as a function of force: s' = 1/F', s'' = −F'' s'^3 (inverse-function rule).
    ds = np.where(grip, 1.0 / np.where(df > 0.0, df, np.where(grip, k, 1.0)), 0.0)
    d2s = -d2f * ds * ds * ds
    v = speed_mps
    # Driving branch at the magnitude a, with u = 1/(1 − s).
    u = 1.0 / (1.0 - s)
    du = ds * u * u
    d2u = d2s * u * u + 2.0 * ds * ds * u * u * u
    pv = v * (a * u / eta_pos - a)
    pg = v * ((u + a * du) / eta_pos - 1.0)
    pc = v * (2.0 * du + a * d2u) / eta_pos
    # Braking branch at the magnitude a, with w = 1/(1 + s).
    w = 1.0 / (1.0 + s)
    dw = -ds * w * w
    d2w = -d2s * w * w + 2.0 * ds * ds * w * w * w
    nv = v * (a - eta_neg * a * w)
    ng = v * (1.0 - eta_neg * (w + a * dw))
    nc = -v * eta_neg * (2.0 * dw + a * d2w)
    # The unused branch sits at zero force: s = 0, s' = 1/K, s'' = 0 (F''(0) = 0).
    ds0 = np.where(grip, 1.0 / np.where(grip, k, 1.0), 0.0)
    pg0 = v * (1.0 / eta_pos - 1.0)
    pc0 = v * 2.0 * ds0 / eta_pos
    ng0 = v * (1.0 - eta_neg)
    nc0 = v * eta_neg * 2.0 * ds0
    return BranchModel(
        slip=np.where(neg, -s, s),
        pos_value_w=np.where(neg, 0.0, pv),
        pos_grad=np.where(neg, pg0, pg),
        pos_curv=np.where(neg, pc0, pc),
        neg_value_w=np.where(neg, nv, 0.0),
        neg_grad=np.where(neg, ng, ng0),
        neg_curv=np.where(neg, nc, nc0),
        pos_power_n=np.where(neg, 0.0, a * u),
        pos_dpower=np.where(neg, 1.0, u + a * du),
        neg_power_n=np.where(neg, a * w, 0.0),
        neg_dpower=np.where(neg, w + a * dw, 1.0),
        dslip=ds,
    )


def wheel_loss_w(force_n: FloatArray, slip: FloatArray, eta_pos: FloatArray,
                 eta_neg: FloatArray, speed_mps: float) -> FloatArray:
    """Per-wheel loss (slip + driveline branch) in W for signed forces and their slips."""
    p_in = force_n * speed_mps / (1.0 - slip)
    source = np.where(p_in >= 0.0, p_in / eta_pos, p_in * eta_neg)
    return np.asarray(source - force_n * speed_mps, dtype=float)
