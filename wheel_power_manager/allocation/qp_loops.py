"""Per-wheel steps of the SQP cycle (qp.py) on Python floats, used up to
``CycleLossModel.LOOP_MAX_WHEELS`` wheels: on arrays this short one numpy call costs about
as much as 30 float operations.  Same formulas, same order per wheel as the vectorised forms
in qp.py, which still run above that count (test_alloc_fastpath_qp compares them)."""

from __future__ import annotations

import math

import numpy as np

from ..core.vehicle import FloatArray
from .wheel_loss import BranchModel


def qp_vectors_loop(ev: BranchModel, f0: FloatArray, f_ref: float, yaw_weight: float
                    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Curvatures (``OptimalAllocator._curvatures``), the OSQP diagonal ``Px`` and the
    linear term ``q`` at ``f0``, on Python floats.  Returns (h_p, h_m, Px, q)."""
    n = f0.shape[0]
    hp_l: list[float] = []
    hm_l: list[float] = []
    qp_l: list[float] = []
    qm_l: list[float] = []
    for f, pc, nc, pg, ng in zip(f0.tolist(), ev.pos_curv.tolist(), ev.neg_curv.tolist(),
                                 ev.pos_grad.tolist(), ev.neg_grad.tolist(), strict=True):
        # fmin(fmax(c f_ref, 1e-6), 1e12): NaN maps to the floor, inf to the ceiling.
        hp = pc * f_ref
        hp = hp if hp > 1e-6 else 1e-6
        hp = hp if hp < 1e12 else 1e12
        hm = nc * f_ref
        hm = hm if hm > 1e-6 else 1e-6
        hm = hm if hm < 1e12 else 1e12
        p0 = (f if f > 0.0 else 0.0) / f_ref
        m0 = (-f if -f > 0.0 else 0.0) / f_ref
        hp_l.append(hp)
        hm_l.append(hm)
        qp_l.append(pg - hp * p0)
        qm_l.append(ng - hm * m0)
    h_yaw = yaw_weight * 0.5 * (sum(hp_l) / n + sum(hm_l) / n)
    px = np.array([*hp_l, *hm_l, 1.0, h_yaw], dtype=float)
    q = np.array([*qp_l, *qm_l, 0.0, 0.0], dtype=float)
    return px[:n], px[n:2 * n], px, q


def repair_sum_loop(force: list[float], lower: list[float], upper: list[float],
                    target: float, weight: list[float]) -> list[float]:
    """``qp._repair_sum`` on Python floats (same passes, same order per wheel)."""
    f = list(force)
    w = [v if (math.isfinite(v) and v > 0.0) else 0.0 for v in weight]
    n = len(f)
    for _ in range(n + 2):
        r = target - sum(f)
        if abs(r) <= 1e-9 * (1.0 + abs(target)):
            break
        up = r > 0.0
        room = ([hi - fi for fi, hi in zip(f, upper, strict=True)] if up
                else [fi - lo for fi, lo in zip(f, lower, strict=True)])
        ww = [wi if ri > 0.0 else 0.0 for wi, ri in zip(w, room, strict=True)]
        total = sum(ww)
        if total <= 0.0:
            ww = [1.0 if ri > 0.0 else 0.0 for ri in room]
            total = sum(ww)
            if total <= 0.0:
                break
        a = abs(r)
        sgn = 1.0 if up else -1.0
        f = [fi + sgn * min(a * wi / total, ri if ri > 0.0 else 0.0)
             for fi, wi, ri in zip(f, ww, room, strict=True)]
    return f
