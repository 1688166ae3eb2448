"""The energy-optimal allocator: a sequence of QPs (OSQP) on local quadratic models of the
exact per-wheel loss, iterated inside the cycle until the model agrees with the loss.

Decision vector (all forces scaled by ``F_ref``, the mean peak force, so every entry is O(1)):
``z = [p_1..p_n, m_1..m_n, e_F, e_M]`` with ``F_i = p_i − m_i`` (driving and braking parts,
see wheel_loss.py), ``e_F`` the unallocated force and ``e_M`` the yaw-moment slack.

Constraint rows (fixed sparsity, set up once; explicit zeros kept):

====================  ==========================================  =========================
row                   expression                                  bounds
====================  ==========================================  =========================
0                     Σ p − Σ m + e_F                             = F_req
1                     Σ y p − Σ y m + e_M (y scaled)              = M_z, or free
2 .. n+1              p_i − m_i                                   [lo_i, hi_i]
n+2 .. 2n+1           p_i                                         [0, max(hi_i, 0)]
2n+2 .. 3n+1          m_i                                         [0, max(−lo_i, 0)]
3n+2                  e_F                                         0, or ≥ 0 / ≤ 0 (mobility)
3n+3                  e_M                                         free (yaw demanded) or 0
====================  ==========================================  =========================

Mobility mode (demand outside [Σlo, Σhi]) frees ``e_F`` on the side of the excess with an
exact (linear) penalty priced above every wheel's marginal loss, so the most traction
possible is delivered; a repair step then closes Σ F onto clip(F_req, Σlo, Σhi) exactly.  The yaw
moment is a heavily weighted soft constraint (it yields before traction does).

The loss is proportional to V_x (the tyre's slip depends on the force only), so the cost is
divided by max(V_x, floor): the split is well defined down to standstill.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..core.types import AllocationProblem, AllocationResult, AllocationStatus
from ..core.vehicle import FloatArray
from ..errors import InputError
from .osqp_workspace import INFINITY as _INF
from .osqp_workspace import OsqpWorkspace
from .problem import (
    BoundParts,
    ForceBounds,
    PowerLinearisation,
    check_structure,
    find_bad_numbers,
    power_safe_forces,
    tyres_of,
)
from .qp_loops import qp_vectors_loop, repair_sum_loop
from .result import build_result, fallback_result
from .settings import AllocatorSettings
from .wheel_loss import BranchModel, CycleLossModel

_ACCEPTED = {1, 2, 7, 8}  # solved, solved inaccurate, max iter, time limit: residuals decide


class OptimalAllocator:
    """Minimum-loss split (design.md eq. 19–23).  One OSQP workspace, set up once."""

    name = "optimal"

    def __init__(self, n_wheels: int, settings: AllocatorSettings | None = None, *,
                 use_fast_path: bool = True) -> None:
        if n_wheels < 1:
            raise ValueError("n_wheels must be ≥ 1")
        self._n = n_wheels
        self._s = settings or AllocatorSettings()
        n = n_wheels
        nv = 2 * n + 2
        self._nv = nv
        self._m = 3 * n + 4
        self._y_cached: FloatArray | None = None
        self._last_force: FloatArray | None = None
        # The last cycle's final point and its model: the tyre-inverse Newton of the next
        # cycle starts from that slip instead of cold.
        self._warm: tuple[FloatArray, BranchModel] | None = None
        # P: diagonal, upper triangular CSC.
        self._P = sp.csc_matrix((np.ones(nv), np.arange(nv), np.arange(nv + 1)), shape=(nv, nv))
        # A: column by column, rows sorted inside each column (see the table above).
        rows: list[int] = []
        data: list[float] = []
        indptr = [0]
        for j in range(n):
            rows += [0, 1, 2 + j, 2 + n + j]
            data += [1.0, 0.0, 1.0, 1.0]
            indptr.append(len(rows))
        for j in range(n):
            rows += [0, 1, 2 + j, 2 + 2 * n + j]
            data += [-1.0, 0.0, -1.0, 1.0]
            indptr.append(len(rows))
        rows += [0, 2 + 3 * n]
        data += [1.0, 1.0]
        indptr.append(len(rows))
        rows += [1, 3 + 3 * n]
        data += [1.0, 1.0]
        indptr.append(len(rows))
        self._Ax = np.asarray(data, dtype=float)
        self._A = sp.csc_matrix((self._Ax.copy(), np.asarray(rows), np.asarray(indptr)),
                                shape=(self._m, nv))
        self._y_idx_p = 4 * np.arange(n) + 1
        self._y_idx_m = 4 * n + 4 * np.arange(n) + 1
        lower = np.zeros(self._m)
        upper = np.ones(self._m)
        self._solver = OsqpWorkspace(
            self._P, np.zeros(nv), self._A, lower, upper, use_fast_path=use_fast_path,
            verbose=False, warm_starting=True, polishing=False, max_iter=self._s.osqp_max_iter,
            time_limit=self._s.osqp_time_limit_s, eps_abs=self._s.osqp_eps_abs,
            eps_rel=self._s.osqp_eps_rel, adaptive_rho=True, check_termination=5)

    def reset(self) -> None:
        """Forget the previous operating point (the OSQP iterate is overwritten next solve)."""
        self._last_force = None
        self._warm = None

    # ------------------------------------------------------------------ public entry
    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        n = check_structure(problem)
        if n != self._n:
            raise InputError(f"problem has {n} wheels, this allocator was built for {self._n}")
        bad = find_bad_numbers(problem)
        if bad is not None:
            self._last_force = None
            self._warm = None
            return fallback_result(problem, self._s, "invalid input")
        try:
            result = self._solve(problem)
        except (FloatingPointError, ValueError, ArithmeticError) as exc:
            result = fallback_result(problem, self._s, f"numerical error: {exc}")
        if result.status is AllocationStatus.FALLBACK:
            self._last_force = None
            self._warm = None
        else:
            self._last_force = result.force_n.copy()
        return result

    # ------------------------------------------------------------------ the SQP loop
    def _solve(self, problem: AllocationProblem) -> AllocationResult:
        s = self._s
        n = self._n
        tyres = tyres_of(problem)
        peak = tyres.peak_n * (1.0 - s.peak_margin)
        grip = peak > 0.0
        n_grip = int(np.count_nonzero(grip))
        if n_grip == n:
            f_ref = float(peak.sum()) / n  # = peak.mean(), without its Python wrapper
        else:
            f_ref = float(peak[grip].mean()) if n_grip else 1.0
        f_ref = max(f_ref, 1.0)
        eta_p = np.asarray(problem.efficiency_positive, dtype=float)
        eta_n = np.asarray(problem.efficiency_negative, dtype=float)
        self._update_yaw_row(problem.y_m)
        y_ref = max(float(np.abs(problem.y_m).max()), 0.1)

        f0 = self._start_point(problem, peak)
        model = CycleLossModel(tyres, eta_p, eta_n)
        warm = self._warm if self._last_force is not None else None
        self._warm = None
        ev0 = model.evaluate(f0) if warm is None else model.evaluate_near(warm[1], warm[0], f0)
        solve_us = 0.0
        iterations = 0
        osqp_iters = 0
        note = ""
        f1 = f0
        ev1 = ev0
        # Up to LOOP_MAX_WHEELS the per-wheel vector work around each QP runs on Python
        # floats (one numpy call costs as much as ~30 float operations on short arrays).
        loop = n <= CycleLossModel.LOOP_MAX_WHEELS
        parts = BoundParts(problem, s.peak_margin)
        bounds = parts.bounds(_power_lin(f0, ev0))
        power_ok = self._within(f0, bounds)
        have_good = False
        for iterations in range(1, s.max_relinearisations + 1):
            target = _clip_float(problem.required_force_n, bounds)
            if loop:
                h_p, h_m, px, q = qp_vectors_loop(ev0, f0, f_ref, s.yaw_weight)
            else:
                h_p, h_m = self._curvatures(ev0, f_ref)
                p0 = np.maximum(f0, 0.0) / f_ref
                m0 = np.maximum(-f0, 0.0) / f_ref
                h_yaw = s.yaw_weight * 0.5 * (float(h_p.sum()) / n + float(h_m.sum()) / n)
                px = np.concatenate((h_p, h_m, (1.0, h_yaw)))
                q = np.concatenate((ev0.pos_grad - h_p * p0, ev0.neg_grad - h_m * m0,
                                    (0.0, 0.0)))
            lo_l, hi_l = self._row_bounds(problem, bounds, target, f_ref, y_ref)
            excess = problem.required_force_n - target
            if excess != 0.0:
                p0 = np.maximum(f0, 0.0) / f_ref
                m0 = np.maximum(-f0, 0.0) / f_ref
                # Exact penalty on the unallocated force: a price above every wheel's
                # marginal loss at its bound makes the QP deliver all it can.
                a_hi = np.maximum(bounds.upper_n, 0.0) / f_ref
                a_lo = np.maximum(-bounds.lower_n, 0.0) / f_ref
                g_max = max(float(np.max(ev0.pos_grad + h_p * np.abs(a_hi - p0))),
                            float(np.max(ev0.neg_grad + h_m * np.abs(a_lo - m0))))
                q[2 * n] = np.sign(excess) * (10.0 * max(g_max, 0.0) + 1.0)
            self._solver.update(q=q, lower=lo_l, upper=hi_l, Px=px)
            res = self._solver.solve()
            solve_us += 1e6 * (res.solve_time_s + res.update_time_s)
            osqp_iters += res.iterations
            status = res.status_val
            x = res.x
            if status not in _ACCEPTED or x is None or not np.isfinite(x).all():
                return fallback_result(problem, s, f"OSQP status '{res.status}'",
                                       solve_time_us=solve_us, iterations=iterations)
            # An unfinished ADMM iterate (OSQP stopped early, or far outside its box) is not
            # a point to linearise at: solve again from the same model (OSQP resumes from its
            # iterate).  Only on the last pass is it projected and used.
            unfinished = status in (7, 8)
            if loop:
                f1, far = self._project_loop(x, bounds, target, f_ref, h_p, h_m)
            else:
                f1 = (x[:n] - x[n:2 * n]) * f_ref
                far = self._outside_bounds(f1, bounds, f_ref)
                f1 = np.minimum(np.maximum(f1, bounds.lower_n), bounds.upper_n)
                f1 = _repair_sum(f1, bounds, target, 1.0 / np.where(f1 >= 0.0, h_p, h_m))
            if unfinished or far is not None:
                note = f"; QP {iterations} unfinished ({far or res.status}), resumed"
                if iterations < s.max_relinearisations:
                    continue
                if have_good:
                    # Out of passes: keep the last finished point (its bounds and power
                    # check are still the current ``bounds`` / ``power_ok``).
                    f1, ev1 = f0, ev0
                    note += "; kept the last finished point"
                    break
            ev1 = model.evaluate_near(ev0, f0, f1)
            gap = self._gap_estimate(ev0, ev1, f0, f1, bounds, f_ref, h_p, h_m)
            loss1 = float((ev1.pos_value_w + ev1.neg_value_w).sum()) / f_ref
            # Bounds re-linearised at the new point: the next QP's, and the final check's.
            bounds_next = parts.bounds(_power_lin(f1, ev1))
            power_ok = self._within(f1, bounds_next)
            f0, ev0 = f1, ev1
            have_good = True
            done = power_ok
            if done and gap <= s.relative_gap_tol * max(loss1, 1e-12) + 1e-15:
                bounds = bounds_next
                break
            bounds = bounds_next
        else:
            note += f"; not converged in {s.max_relinearisations} re-linearisations"
        # ``bounds`` is linearised at the final point: the power limit moves with the slip.
        if not power_ok:
            # Out of re-linearisations above a power limit: step back to P (1 − s) / V,
            # which is inside the true limit, and hold those wheels there.
            safe = power_safe_forces(problem, np.minimum(np.maximum(f1, bounds.lower_n),
                                                         bounds.upper_n),
                                     ev1.slip)
            held = safe != f1
            bounds = ForceBounds(np.where(held & (safe < 0.0), safe, bounds.lower_n),
                                 np.where(held & (safe > 0.0), safe, bounds.upper_n))
            target = _clip_float(problem.required_force_n, bounds)
            h_p, h_m = self._curvatures(ev1, f_ref)
            f1 = _repair_sum(safe, bounds, target, 1.0 / np.where(safe >= 0.0, h_p, h_m))
            ev1 = model.evaluate(f1)
            note += "; power limit held conservatively"
        target = _clip_float(problem.required_force_n, bounds)
        failure = self._check_residuals(f1, bounds, target)
        if failure is not None:
            return fallback_result(problem, s, failure, solve_time_us=solve_us,
                                   iterations=iterations)
        unalloc = problem.required_force_n - float(f1.sum())
        tol = s.force_residual_abs_n + s.force_residual_rel * abs(problem.required_force_n)
        saturated = abs(unalloc) > max(tol, 1e-4 * f_ref * n)
        status_out = AllocationStatus.SATURATED if saturated else AllocationStatus.OPTIMAL
        msg = (f"mobility mode: demand {problem.required_force_n:.1f} N beyond capacity"
               if saturated else "")
        msg = (msg + f"{note}; {iterations} QP(s), {osqp_iters} OSQP iterations").lstrip("; ")
        self._warm = (f1, ev1)
        return build_result(problem, f1, ev1.slip, status_out, bounds, s, message=msg,
                            solve_time_us=solve_us, iterations=iterations)

    # ------------------------------------------------------------------ helpers
    def _start_point(self, problem: AllocationProblem, peak: FloatArray) -> FloatArray:
        if self._last_force is not None:
            return np.minimum(np.maximum(self._last_force, -peak), peak)
        total = float(peak.sum())
        share = peak / total if total > 0.0 else np.zeros_like(peak)
        lo = np.maximum(-peak, problem.min_torque_nm / problem.rolling_radius_m)
        hi = np.minimum(peak, problem.max_torque_nm / problem.rolling_radius_m)
        return np.asarray(np.clip(problem.required_force_n * share, lo, hi), dtype=float)

    @staticmethod
    def _curvatures(ev: BranchModel, f_ref: float) -> tuple[FloatArray, FloatArray]:
        """Scaled curvatures, kept strictly positive (a floor relative to each wheel's
        curvature at zero force, and an absolute floor for wheels without grip)."""
        # fmax/fmin also map NaN to the floor and inf to the ceiling.
        h_p = np.fmin(np.fmax(ev.pos_curv * f_ref, 1e-6), 1e12)
        h_m = np.fmin(np.fmax(ev.neg_curv * f_ref, 1e-6), 1e12)
        return h_p, h_m

    def _update_yaw_row(self, y_m: FloatArray) -> None:
        y = np.asarray(y_m, dtype=float)
        if self._y_cached is not None and bool((y == self._y_cached).all()):
            return
        y_ref = max(float(np.max(np.abs(y))), 0.1)
        self._Ax[self._y_idx_p] = y / y_ref
        self._Ax[self._y_idx_m] = -y / y_ref
        self._solver.update(Ax=self._Ax.copy())
        self._y_cached = y.copy()

    def _row_bounds(self, problem: AllocationProblem, bounds: ForceBounds, target: float,
                    f_ref: float, y_ref: float) -> tuple[FloatArray, FloatArray]:
        demand = problem.required_force_n / f_ref
        excess = demand - target / f_ref
        mz = problem.yaw_moment_nm
        yaw_l, yaw_u = (-_INF, _INF) if mz is None else (mz / (f_ref * y_ref),) * 2
        slack_m = (-_INF, _INF) if mz is not None else (0.0, 0.0)
        # e_F: pinned to 0 when the demand is feasible, else free on the side of the excess.
        slack_f = (0.0, _INF) if excess > 0.0 else (-_INF, 0.0) if excess < 0.0 else (0.0, 0.0)
        if self._n <= CycleLossModel.LOOP_MAX_WHEELS:
            lo_f = [v / f_ref for v in bounds.lower_n.tolist()]
            hi_f = [v / f_ref for v in bounds.upper_n.tolist()]
            low_f = [demand, yaw_l, *lo_f, *([0.0] * (2 * self._n)), slack_f[0], slack_m[0]]
            # ``v if not v < 0 else 0`` is np.maximum(v, 0.0) on a float (NaN and -0.0 kept).
            up_f = [demand, yaw_u, *hi_f, *[v if not v < 0.0 else 0.0 for v in hi_f],
                    *[-v if not -v < 0.0 else 0.0 for v in lo_f], slack_f[1], slack_m[1]]
            return np.array(low_f, dtype=float), np.array(up_f, dtype=float)
        lo = bounds.lower_n / f_ref
        hi = bounds.upper_n / f_ref
        low = np.concatenate(((demand, yaw_l), lo, np.zeros(2 * self._n),
                              (slack_f[0], slack_m[0])))
        up = np.concatenate(((demand, yaw_u), hi, np.maximum(hi, 0.0), np.maximum(-lo, 0.0),
                             (slack_f[1], slack_m[1])))
        return low, up

    def _outside_bounds(self, force: FloatArray, bounds: ForceBounds,
                        f_ref: float) -> str | None:
        """An ADMM iterate may sit slightly outside its box (it is projected back and the
        sum repaired afterwards); far outside means the solve went wrong."""
        tol = self._s.bound_tolerance_n + self._s.iterate_tolerance * f_ref
        over = force - bounds.upper_n
        under = bounds.lower_n - force
        worst = np.maximum(over, under) - tol
        if (worst > 0.0).any():
            i = int(np.argmax(worst))
            return (f"QP result outside the bounds at wheel {i}: {force[i]:.1f} N not in "
                    f"[{bounds.lower_n[i]:.1f}, {bounds.upper_n[i]:.1f}]")
        return None

    def _project_loop(self, x: FloatArray, bounds: ForceBounds, target: float, f_ref: float,
                      h_p: FloatArray, h_m: FloatArray) -> tuple[FloatArray, str | None]:
        """The QP iterate as wheel forces, checked against its box (:meth:`_outside_bounds`),
        projected onto it and its Σ F repaired (:func:`_repair_sum`), on Python floats."""
        n = self._n
        xs = x.tolist()
        lows = bounds.lower_n.tolist()
        highs = bounds.upper_n.tolist()
        tol = self._s.bound_tolerance_n + self._s.iterate_tolerance * f_ref
        raw = [(xs[i] - xs[n + i]) * f_ref for i in range(n)]
        far: str | None = None
        worst_i = -1
        worst = 0.0
        proj: list[float] = []
        for i, (f, lo, hi) in enumerate(zip(raw, lows, highs, strict=True)):
            over = f - hi
            under = lo - f
            w = (over if over >= under else under) - tol
            if w > 0.0 and (worst_i < 0 or w > worst):
                worst_i, worst = i, w
            proj.append(min(max(f, lo), hi))
        if worst_i >= 0:
            i = worst_i
            far = (f"QP result outside the bounds at wheel {i}: {raw[i]:.1f} N not in "
                   f"[{lows[i]:.1f}, {highs[i]:.1f}]")
        weight = [1.0 / (hp if f >= 0.0 else hm)
                  for f, hp, hm in zip(proj, h_p.tolist(), h_m.tolist(), strict=True)]
        return np.array(repair_sum_loop(proj, lows, highs, target, weight), dtype=float), far

    def _within(self, force: FloatArray, bounds: ForceBounds) -> bool:
        # Per wheel on Python floats (three calls a cycle; NaN compares False: not within).
        for f, lo, hi in zip(force.tolist(), bounds.lower_n.tolist(), bounds.upper_n.tolist(),
                             strict=True):
            tol = 1e-9 * (1.0 + abs(hi) + abs(lo))
            if not (f <= hi + tol and f >= lo - tol):
                return False
        return True

    def _check_residuals(self, force: FloatArray, bounds: ForceBounds, target: float) -> str | None:
        s = self._s
        if not np.isfinite(force).all():
            return "non-finite force after the solve"
        err = abs(float(force.sum()) - target)
        if err > s.force_residual_abs_n + s.force_residual_rel * abs(target):
            return f"Σ F misses the target by {err:.3g} N"
        if not self._within(force, bounds):
            return "a wheel force lies outside its limits"
        return None

    @staticmethod
    def _gap_estimate(ev0: BranchModel, ev1: BranchModel, f0: FloatArray, f1: FloatArray,
                      bounds: ForceBounds, f_ref: float, h_p: FloatArray,
                      h_m: FloatArray) -> float:
        """Loss gap (scaled) of ``f1`` estimated from the mismatch between the true gradient
        and the model's gradient at ``f1``: Σ Δg² / (2 h) over the wheels off their bounds."""
        # One wheel at a time on Python floats: a scalar result from a dozen short arrays,
        # where the numpy form costs thirty calls.
        total = 0.0
        for (f0_i, f1_i, lo, hi, pg0, ng0, pg1, ng1, pc1, nc1, hp, hm) in zip(
                f0.tolist(), f1.tolist(), bounds.lower_n.tolist(), bounds.upper_n.tolist(),
                ev0.pos_grad.tolist(), ev0.neg_grad.tolist(), ev1.pos_grad.tolist(),
                ev1.neg_grad.tolist(), ev1.pos_curv.tolist(), ev1.neg_curv.tolist(),
                h_p.tolist(), h_m.tolist(), strict=True):
            pos = f1_i >= 0.0
            a1 = abs(f1_i) / f_ref
            a0 = (max(f0_i, 0.0) if pos else max(-f0_i, 0.0)) / f_ref
            if pos:
                g_model = pg0 + hp * (a1 - a0)
                g_true = pg1
                h_true = max(pc1 * f_ref, 1e-6)
            else:
                g_model = ng0 + hm * (a1 - a0)
                g_true = ng1
                h_true = max(nc1 * f_ref, 1e-6)
            span = max(hi - lo, 1e-9)
            at_lo = (f1_i - lo) <= 1e-6 * span
            at_hi = (hi - f1_i) <= 1e-6 * span
            dg = g_true - g_model  # in the direction of |F|
            # d|F| = ±dF: a wheel held on a bound counts when the true slope would pull it
            # off.
            pulls_up = (1.0 if pos else -1.0) * dg < 0.0
            counts = (not (at_lo or at_hi)) or (at_hi and not pulls_up) or (at_lo and pulls_up)
            if counts and span > 1e-9 * f_ref:
                total += dg * dg / (2.0 * h_true)
        return total


def _clip_float(value: float, bounds: ForceBounds) -> float:
    """``clip(value, Σ lower, Σ upper)`` on Python floats (``np.clip``'s order: the upper
    end wins when the ends cross)."""
    return float(min(max(value, float(bounds.lower_n.sum())), float(bounds.upper_n.sum())))


def _power_lin(force: FloatArray, ev: BranchModel) -> PowerLinearisation:
    return PowerLinearisation(np.maximum(force, 0.0), ev.pos_power_n, ev.pos_dpower,
                              np.maximum(-force, 0.0), ev.neg_power_n, ev.neg_dpower)


def _repair_sum(force: FloatArray, bounds: ForceBounds, target: float,
                weight: FloatArray) -> FloatArray:
    """Close the small Σ F residual the ADMM iterate leaves, spreading it over the wheels with
    room in proportion to ``weight`` (1/curvature: a Newton step on the equality)."""
    f = force.copy()
    w = np.where(np.isfinite(weight) & (weight > 0.0), weight, 0.0)
    # Each pass either closes the residual or fills at least one wheel to its bound.
    for _ in range(f.shape[0] + 2):
        r = target - float(f.sum())
        if abs(r) <= 1e-9 * (1.0 + abs(target)):
            break
        room = bounds.upper_n - f if r > 0.0 else f - bounds.lower_n
        ww = np.where(room > 0.0, w, 0.0)
        total = float(ww.sum())
        if total <= 0.0:
            ww = np.where(room > 0.0, 1.0, 0.0)
            total = float(ww.sum())
            if total <= 0.0:
                break
        step = np.minimum(abs(r) * ww / total, np.maximum(room, 0.0))
        f = f + np.sign(r) * step
    return f

