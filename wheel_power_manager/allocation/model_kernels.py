"""The per-wheel loss model of wheel_loss.py as compiled kernels (core/jit.py) on fixed-layout
work arrays, for the control cycle.

Per problem, :func:`model_constants` fills ``con`` (``N_CONST`` rows × n wheels) from the tyre
and the branch efficiencies.  Each evaluation (:func:`evaluate_model`) inverts the tyre with a
warm-started Newton iteration on φ(x) = tan(asin(F/D)/C) (x = B s), reuses the inversion's
intermediates for the derivatives and writes one ``N_MODEL`` × n block: the rows are the
fields of :class:`~.wheel_loss.BranchModel`, in its field order (``M_*`` below).  The values
are the loss divided by the speed (W per m/s): the loss is proportional to V_x, so the QP's
cost is the same at every speed (wheel_loss.py, qp.py).

:func:`~.wheel_loss.evaluate_branches` is the plain numpy form of the same model (the test
oracle); the formulas below are the same, rearranged to share intermediates.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel

F64 = npt.NDArray[np.float64]

_TINY = 1e-300
_NEWTON_MAX = 30
_RATIO_MAX = 1.0 - 1e-9

#: rows of the model block (BranchModel's field order)
M_SLIP, M_POS_VALUE, M_POS_GRAD, M_POS_CURV, M_NEG_VALUE, M_NEG_GRAD, M_NEG_CURV = range(7)
M_POS_POWER, M_POS_DPOWER, M_NEG_POWER, M_NEG_DPOWER, M_DSLIP = range(7, 12)
N_MODEL = 12
#: rows of the constants block
(C_INV_D, C_B, C_INV_B, C_C, C_INV_C, C_E, C_ONE_MINUS_E, C_DCB, C_GRIP, C_C1_POS, C_C1_DIFF,
 C_PG0, C_PC0, C_NG0, C_NC0) = range(15)
N_CONST = 15


@kernel("void(float64[:], float64[:], float64[:], float64[:], float64[:], float64[:], "
        "float64[:], float64[:, :])")
def model_constants(load: F64, friction: F64, b: F64, c: F64, e: F64, eta_pos: F64,
                    eta_neg: F64, con: F64) -> None:
    """Per-wheel constants of the cycle's model (D = μ R_z; the branch slopes and
    curvatures at zero force)."""
    for i in range(load.shape[0]):
        d = friction[i] * load[i]
        grip = 1.0 if d > 0.0 else 0.0
        dcb = d * c[i] * b[i]
        ds0 = grip / max(dcb, _TINY)
        ep = eta_pos[i]
        en = eta_neg[i]
        c1_pos = 1.0 / ep
        con[C_INV_D, i] = grip / max(d, _TINY)
        con[C_B, i] = b[i]
        con[C_INV_B, i] = 1.0 / b[i]
        con[C_C, i] = c[i]
        con[C_INV_C, i] = 1.0 / c[i]
        con[C_E, i] = e[i]
        con[C_ONE_MINUS_E, i] = 1.0 - e[i]
        con[C_DCB, i] = dcb
        con[C_GRIP, i] = grip
        con[C_C1_POS, i] = c1_pos
        con[C_C1_DIFF, i] = -en - c1_pos
        con[C_PG0, i] = 1.0 / ep - 1.0
        con[C_PC0, i] = 2.0 * ds0 / ep
        con[C_NG0, i] = 1.0 - en
        con[C_NC0, i] = 2.0 * en * ds0


@kernel("void(float64[:], float64[:, :], boolean, float64[:], float64[:, :], float64[:, :])")
def evaluate_model(force: F64, con: F64, warm: bool, prev_force: F64, prev: F64,
                   out: F64) -> None:
    """Both loss branches at ``force`` (signed, N) into ``out``.  With ``warm`` the tyre
    inverse starts from the slip predicted by one Newton step in the force from the model
    ``prev`` at ``prev_force`` (a wheel that changed sign starts cold).  NaN in propagates
    to NaN out."""
    for i in range(force.shape[0]):
        f = force[i]
        a = abs(f)
        neg = f < 0.0
        inv_d = con[C_INV_D, i]
        b = con[C_B, i]
        c = con[C_C, i]
        e = con[C_E, i]
        one_minus_e = con[C_ONE_MINUS_E, i]
        dcb = con[C_DCB, i]
        ratio = a * inv_d
        if ratio > _RATIO_MAX:  # NaN stays NaN
            ratio = _RATIO_MAX
        target = math.tan(math.asin(ratio) * con[C_INV_C, i])
        x = -1.0
        if warm:
            pf = prev_force[i]
            if neg == (pf < 0.0):
                x = max(abs(prev[M_SLIP, i]) + (a - abs(pf)) * prev[M_DSLIP, i], 0.0) * b
        if not x >= 0.0:
            x = target
        for _ in range(_NEWTON_MAX):
            one_x2 = 1.0 + x * x
            dphi = one_minus_e + e / one_x2
            step = (x - e * (x - math.atan(x)) - target) / dphi
            x = x - step
            if x < 0.0:
                x = 0.0
            if abs(step) <= 1e-12:
                break
        one_x2 = 1.0 + x * x
        dphi = one_minus_e + e / one_x2
        s = x * con[C_INV_B, i]
        # At the solution C atan(φ) = asin(ratio): sin(Cθ) = ratio, cos(Cθ) = √(1 − ratio²).
        cos_ct = math.sqrt(1.0 - ratio * ratio)
        one_p2 = 1.0 + target * target
        dtheta = dphi / one_p2
        d2theta = (-2.0 * e * x / (one_x2 * one_x2) - 2.0 * target * dphi * dtheta) / one_p2
        df = dcb * cos_ct * dtheta
        d2f = dcb * b * (cos_ct * d2theta - c * ratio * dtheta * dtheta)
        ds = con[C_GRIP, i] / (_TINY if df < _TINY else df)
        d2s = -d2f * ds * ds * ds
        # One branch formula for both signs: k = 1/(1 − σ s), loss/V = a (c1 k − σ).
        sgn = -1.0 if neg else 1.0
        sig_s = sgn * s
        k = 1.0 / (1.0 - sig_s)
        k2 = k * k
        dk = sgn * ds * k2
        d2k = sgn * d2s * k2 + 2.0 * ds * ds * k2 * k
        c1 = con[C_C1_POS, i] + con[C_C1_DIFF, i] if neg else con[C_C1_POS, i]
        value = a * (c1 * k - sgn)
        dpower = k + a * dk
        grad = c1 * dpower - sgn
        curv = c1 * (2.0 * dk + a * d2k)
        power = a * k
        out[M_SLIP, i] = sig_s
        out[M_DSLIP, i] = ds
        if neg:
            # The unused branch sits at zero force: s = 0, s' = 1/K, s'' = 0.
            out[M_POS_VALUE, i] = 0.0
            out[M_POS_GRAD, i] = con[C_PG0, i]
            out[M_POS_CURV, i] = con[C_PC0, i]
            out[M_NEG_VALUE, i] = value
            out[M_NEG_GRAD, i] = grad
            out[M_NEG_CURV, i] = curv
            out[M_POS_POWER, i] = 0.0
            out[M_POS_DPOWER, i] = 1.0
            out[M_NEG_POWER, i] = power
            out[M_NEG_DPOWER, i] = dpower
        else:
            out[M_POS_VALUE, i] = value
            out[M_POS_GRAD, i] = grad
            out[M_POS_CURV, i] = curv
            out[M_NEG_VALUE, i] = 0.0
            out[M_NEG_GRAD, i] = con[C_NG0, i]
            out[M_NEG_CURV, i] = con[C_NC0, i]
            out[M_POS_POWER, i] = power
            out[M_POS_DPOWER, i] = dpower
            out[M_NEG_POWER, i] = 0.0
            out[M_NEG_DPOWER, i] = 1.0
