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

import math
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


class CycleLossModel:
    """The same model as :func:`evaluate_branches`, fused for the control cycle: built once
    per problem (per-wheel constants), then each evaluation inverts the tyre with a
    warm-started Newton iteration on φ(x) = tan(asin(F/D)/C) (x = B s) and reuses the
    inversion's intermediates for the derivatives, about half the array operations."""

    _NEWTON_MAX = 30

    def __init__(self, t: TyreArrays, eta_pos: FloatArray, eta_neg: FloatArray) -> None:
        self._t = t
        self._eta_pos = eta_pos
        self._eta_neg = eta_neg
        self.b = t.b
        self.c = t.c
        self.e = t.e
        # The per-wheel constants of each form are made when that form first runs: a cycle
        # uses only one of them.
        self._consts: list[tuple[float, ...]] | None = None
        self._vector_ready = False

    def _loop_constants(self) -> list[tuple[float, ...]]:
        """The constants of :meth:`_vector_constants`, per wheel, as Python floats (the
        same IEEE operations, so the same numbers)."""
        if self._consts is None:
            consts: list[tuple[float, ...]] = []
            for d, b, c, e, ep, en in zip(self._t.peak_n.tolist(), self.b.tolist(),
                                          self.c.tolist(), self.e.tolist(),
                                          np.asarray(self._eta_pos, dtype=float).tolist(),
                                          np.asarray(self._eta_neg, dtype=float).tolist(),
                                          strict=True):
                grip = 1.0 if d > 0.0 else 0.0
                dcb = d * c * b
                ds0 = grip / max(dcb, _TINY)
                c1_pos = 1.0 / ep
                consts.append((grip / max(d, _TINY), b, 1.0 / b, c, 1.0 / c, e, 1.0 - e, dcb,
                               grip, c1_pos, -en - c1_pos, 1.0 / ep - 1.0, 2.0 * ds0 / ep,
                               1.0 - en, 2.0 * en * ds0))
            self._consts = consts
            return consts
        return self._consts

    def _vector_constants(self) -> None:
        if self._vector_ready:
            return
        # np.where costs several plain ufunc calls on short arrays: selections below are
        # written as arithmetic with boolean masks instead.
        t = self._t
        eta_pos, eta_neg = self._eta_pos, self._eta_neg
        d = t.peak_n
        self.grip = d > 0.0
        self.inv_d = self.grip / np.maximum(d, _TINY)
        self.inv_b = 1.0 / t.b
        self.inv_c = 1.0 / t.c
        self.one_minus_e = 1.0 - t.e
        self.dcb = d * t.c * t.b
        ds0 = self.grip / np.maximum(self.dcb, _TINY)
        self.c1_pos = 1.0 / eta_pos
        self.c1_diff = -eta_neg - self.c1_pos
        self.pos_grad0 = 1.0 / eta_pos - 1.0
        self.pos_curv0 = 2.0 * ds0 / eta_pos
        self.neg_grad0 = 1.0 - eta_neg
        self.neg_curv0 = 2.0 * eta_neg * ds0
        self._vector_ready = True

    def guess(self, prev: BranchModel, prev_force: FloatArray,
              force: FloatArray) -> FloatArray:
        """x = B |s| predicted from ``prev`` by one Newton step in the force (−1: none)."""
        s_next = np.abs(prev.slip) + (np.abs(force) - np.abs(prev_force)) * prev.dslip
        same = (force < 0.0) == (prev_force < 0.0)
        return np.asarray(np.maximum(s_next, 0.0) * self.b * same - (~same), dtype=float)

    def evaluate_near(self, prev: BranchModel, prev_force: FloatArray,
                      force_n: FloatArray) -> BranchModel:
        """``evaluate(force_n, guess(prev, prev_force, force_n))``, with the guess made in
        the same per-wheel pass on the loop path."""
        if force_n.shape[0] > self.LOOP_MAX_WHEELS:
            return self._evaluate_vector(force_n, self.guess(prev, prev_force, force_n))
        guesses: list[float] = []
        for f, pf, ps, pds, b in zip(force_n.tolist(), prev_force.tolist(), prev.slip.tolist(),
                                     prev.dslip.tolist(), self.b.tolist(), strict=True):
            if (f < 0.0) == (pf < 0.0):
                guesses.append(max(abs(ps) + (abs(f) - abs(pf)) * pds, 0.0) * b)
            else:
                guesses.append(-1.0)
        return self._evaluate_loop(force_n, guesses)

    def evaluate(self, force_n: FloatArray, x_guess: FloatArray | None = None) -> BranchModel:
        """Both branches at ``force_n`` (signed, |F| < D); ``x_guess`` < 0 means none.

        Up to :attr:`LOOP_MAX_WHEELS` wheels the same formulas run wheel by wheel on Python
        floats: on arrays this short every numpy call costs more than the arithmetic it
        does, so the loop is several times faster; beyond that the vectorised form wins.
        Both give the same numbers up to rounding (test_alloc_model checks it)."""
        if force_n.shape[0] <= self.LOOP_MAX_WHEELS:
            return self._evaluate_loop(force_n, x_guess)
        return self._evaluate_vector(force_n, x_guess)

    LOOP_MAX_WHEELS = 16

    def _evaluate_loop(self, force_n: FloatArray,
                       x_guess: FloatArray | list[float] | None) -> BranchModel:
        consts = self._loop_constants()
        if x_guess is None:
            guesses = [-1.0] * force_n.shape[0]
        else:
            guesses = x_guess if isinstance(x_guess, list) else x_guess.tolist()
        atan, tan, asin, sqrt = math.atan, math.tan, math.asin, math.sqrt
        newton_max = self._NEWTON_MAX
        rows: list[tuple[float, ...]] = []
        ratio_max = 1.0 - 1e-9
        for f, xg, (inv_d, b, inv_b, c, inv_c, e, one_minus_e, dcb, grip, c1_pos, c1_diff,
                    pg0, pc0, ng0, nc0) in zip(force_n.tolist(), guesses, consts,
                                               strict=True):
            a = abs(f)
            neg = f < 0.0
            ratio = a * inv_d
            if ratio > ratio_max:  # NaN stays NaN, as with np.minimum
                ratio = ratio_max
            target = tan(asin(ratio) * inv_c)
            x = xg if xg >= 0.0 else target
            for _ in range(newton_max):
                one_x2 = 1.0 + x * x
                dphi = one_minus_e + e / one_x2
                step = (x - e * (x - atan(x)) - target) / dphi
                x = x - step
                if x < 0.0:
                    x = 0.0
                if abs(step) <= 1e-12:
                    break
            one_x2 = 1.0 + x * x
            dphi = one_minus_e + e / one_x2
            s = x * inv_b
            cos_ct = sqrt(1.0 - ratio * ratio)
            one_p2 = 1.0 + target * target
            dtheta = dphi / one_p2
            d2theta = (-2.0 * e * x / (one_x2 * one_x2) - 2.0 * target * dphi * dtheta) / one_p2
            df = dcb * cos_ct * dtheta
            d2f = dcb * b * (cos_ct * d2theta - c * ratio * dtheta * dtheta)
            ds = grip / (_TINY if df < _TINY else df)
            d2s = -d2f * ds * ds * ds
            sgn = -1.0 if neg else 1.0
            sig_s = sgn * s
            k = 1.0 / (1.0 - sig_s)
            k2 = k * k
            dk = sgn * ds * k2
            d2k = sgn * d2s * k2 + 2.0 * ds * ds * k2 * k
            c1 = c1_pos + c1_diff if neg else c1_pos
            value = a * (c1 * k - sgn)
            dpower = k + a * dk
            grad = c1 * dpower - sgn
            curv = c1 * (2.0 * dk + a * d2k)
            power = a * k
            if neg:
                rows.append((sig_s, 0.0, pg0, pc0, value, grad, curv, 0.0, 1.0, power, dpower,
                             ds))
            else:
                rows.append((sig_s, value, grad, curv, 0.0, ng0, nc0, power, dpower, 0.0, 1.0,
                             ds))
        arr = np.array(list(zip(*rows, strict=True)), dtype=float)
        return BranchModel(slip=arr[0], pos_value_w=arr[1], pos_grad=arr[2], pos_curv=arr[3],
                           neg_value_w=arr[4], neg_grad=arr[5], neg_curv=arr[6],
                           pos_power_n=arr[7], pos_dpower=arr[8], neg_power_n=arr[9],
                           neg_dpower=arr[10], dslip=arr[11])

    def _evaluate_vector(self, force_n: FloatArray,
                         x_guess: FloatArray | None) -> BranchModel:
        self._vector_constants()
        a = np.abs(force_n)
        neg = force_n < 0.0
        pos = ~neg
        ratio = np.minimum(a * self.inv_d, 1.0 - 1e-9)
        target = np.tan(np.arcsin(ratio) * self.inv_c)
        x = target if x_guess is None else np.where(x_guess >= 0.0, x_guess, target)
        e = self.e
        for _ in range(self._NEWTON_MAX):
            one_x2 = 1.0 + x * x
            dphi = self.one_minus_e + e / one_x2
            step = (x - e * (x - np.arctan(x)) - target) / dphi
            x = np.maximum(x - step, 0.0)
            if float(np.abs(step).max()) <= 1e-12:
                break
        one_x2 = 1.0 + x * x
        dphi = self.one_minus_e + e / one_x2
        s = x * self.inv_b
        # At the solution C atan(φ) = asin(ratio): sin(Cθ) = ratio, cos(Cθ) = √(1 − ratio²).
        cos_ct = np.sqrt(1.0 - ratio * ratio)
        one_p2 = 1.0 + target * target
        dtheta = dphi / one_p2
        d2theta = (-2.0 * e * x / (one_x2 * one_x2) - 2.0 * target * dphi * dtheta) / one_p2
        df = self.dcb * cos_ct * dtheta
        d2f = self.dcb * self.b * (cos_ct * d2theta - self.c * ratio * dtheta * dtheta)
        ds = self.grip / np.maximum(df, _TINY)  # df > 0 wherever there is grip
        d2s = -d2f * ds * ds * ds
        # One branch formula for both signs: k = 1/(1 − σ s), loss = a (c1 k + c0).
        sgn = 1.0 - 2.0 * neg
        sig_s = sgn * s
        k = 1.0 / (1.0 - sig_s)
        k2 = k * k
        dk = sgn * ds * k2
        d2k = sgn * d2s * k2 + 2.0 * ds * ds * k2 * k
        c1 = self.c1_pos + neg * self.c1_diff
        value = a * (c1 * k - sgn)
        dpower = k + a * dk
        grad = c1 * dpower - sgn
        curv = c1 * (2.0 * dk + a * d2k)
        power = a * k
        return BranchModel(
            slip=sig_s,
            pos_value_w=value * pos,
            pos_grad=grad * pos + self.pos_grad0 * neg,
            pos_curv=curv * pos + self.pos_curv0 * neg,
            neg_value_w=value * neg,
            neg_grad=grad * neg + self.neg_grad0 * pos,
            neg_curv=curv * neg + self.neg_curv0 * pos,
            pos_power_n=power * pos,
            pos_dpower=dpower * pos + neg,
            neg_power_n=power * neg,
            neg_dpower=dpower * neg + pos,
            dslip=ds,
        )
