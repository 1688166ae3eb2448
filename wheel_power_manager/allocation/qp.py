"""The energy-optimal allocator: a sequence of QPs (OSQP) on local quadratic models of the
exact per-wheel loss, iterated inside the cycle until the model agrees with the loss.

The QP's layout is in qp_layout.py; the per-wheel work around each QP runs as compiled
kernels (sqp_kernels.py and the modules it builds on) on work arrays allocated once here.
When osqp exports its C API (osqp_native.py), an ordinary cycle is one kernel call that
calls OSQP too (native_kernels.py, driven by native_path.py), and the loop in ``_solve``
below is its reference and the path of everything the kernel hands back; else ``_solve``
runs every cycle on the pybind workspace (osqp_workspace.py).

The loss is proportional to V_x (the tyre's slip depends on the force only), so the cost is
the loss divided by the speed: the split is well defined down to standstill.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.types import AllocationProblem, AllocationResult, AllocationStatus
from ..errors import InputError
from .cycle_kernels import (
    I_Y,
    N_BPART,
    N_INPUT,
    SPEED_EPS_MPS,
    STAGE_BAD_NUMBER,
    STAGE_BAD_SHAPE,
    STAGE_OK,
    clip_to_sum,
    repair_sum,
)
from .fused_kernels import prepare_and_start, staged_setup_cycle
from .model_kernels import M_NEG_CURV, M_POS_CURV, M_SLIP, N_CONST, N_MODEL, evaluate_model
from .native_kernels import (
    C_ABS_TOL,
    C_BOUND_TOL,
    C_GAP_TOL,
    C_ITER_TOL,
    C_MAX_RELIN,
    C_PEAK_MARGIN,
    C_REL_TOL,
    C_SAT_FRACTION,
    C_STRUCTURED,
    C_YAW_WEIGHT,
    N_EVENT,
    N_WORK,
    W_BND,
    W_BPARTS,
    W_CON,
    W_F,
    W_LAST_F,
    W_LAST_M,
    W_M,
    W_SCRATCH,
    W_Y_CACHE,
    W_YHAT,
    vec_layout,
)
from .native_path import far_text, run_native
from .osqp_native import NativeOsqp, NativeUnavailableError
from .osqp_workspace import OsqpWorkspace
from .problem import check_structure, describe_bad_numbers, power_safe_forces
from .qp_layout import qp_layout
from .qp_result import finish
from .result import fallback_result
from .settings import AllocatorSettings
from .sqp_kernels import after_qp, relinearise, setup_cycle
from .staging import rate_inputs, stage

_ACCEPTED = {1, 2, 7, 8}  # solved, solved inaccurate, max iter, time limit: residuals decide
_UNFINISHED = {7, 8}


class OptimalAllocator:
    """Minimum-loss split (design.md eq. 19–23).  One OSQP workspace, set up once."""

    name = "optimal"

    def __init__(self, n_wheels: int, settings: AllocatorSettings | None = None, *,
                 use_fast_path: bool = True, use_native: bool = True) -> None:
        if n_wheels < 1:
            raise ValueError("n_wheels must be ≥ 1")
        self._n = n = n_wheels
        self._s = s = settings or AllocatorSettings()
        layout = qp_layout(n)
        self._layout = layout
        nv, nr, nnz = layout.n_vars, layout.n_rows, layout.a_data.shape[0]
        # Work arrays, allocated once (kernels write into them): the per-wheel rows in one
        # block and the QP's vectors in another, so the compiled cycle (native_kernels.py)
        # takes each in one argument; the names below are views of them.
        self._work = w = np.zeros((N_WORK, n))
        n_events = max(s.max_relinearisations, 1)
        o = vec_layout(nv, nr, nnz, n_events)
        self._vec = v = np.zeros(o[-1])
        self._px, self._q, self._lower, self._upper, self._x0, self._y0, self._a_data, \
            self._xbuf, self._cfg = (v[o[k]:o[k + 1]] for k in range(9))
        self._events = v[o[9]:o[10]].reshape(n_events, N_EVENT)
        self._info = v[o[10]:o[11]]
        self._a_data[:] = layout.a_data
        self._px[:] = 1.0  # as before (qp_vectors writes it before any use)
        self._y_cached = w[W_Y_CACHE]
        self._y_cached[:] = np.nan  # NaN ≠ anything: the first cycle sets the row
        self._yhat = w[W_YHAT]  # the yaw row's coefficients y / y_ref, for the start
        # Each QP starts from its structured optimum (qp_start.py), so OSQP's first
        # termination check passes: check every iteration
        # (check_termination=1).  The variables are scaled to O(1) here, and OSQP's own data
        # scaling would be recomputed on every P update (20 µs instead of 4 µs for 8
        # wheels): off.  The rho adaptation interval is fixed (a multiple of
        # check_termination by default, i.e. a refactorisation every few iterations).
        osqp_settings: dict[str, Any] = dict(
            verbose=False, warm_starting=True, polishing=False, max_iter=s.osqp_max_iter,
            time_limit=s.osqp_time_limit_s, eps_abs=s.osqp_eps_abs, eps_rel=s.osqp_eps_rel,
            adaptive_rho=True, adaptive_rho_interval=25, check_termination=1, scaling=0)
        qp_data = (layout.P, np.zeros(nv), layout.A, np.zeros(nr), np.ones(nr))
        # OSQP's C API called from the compiled cycle when this osqp exports it (the same C
        # calls as the pybind workspace's, so the same numbers); else the pybind workspace.
        self._native: NativeOsqp | None = None
        if use_fast_path and use_native:
            try:
                self._native = NativeOsqp(*qp_data, **osqp_settings)
            except NativeUnavailableError:
                self._native = None
        self._solver: NativeOsqp | OsqpWorkspace = (
            self._native if self._native is not None
            else OsqpWorkspace(*qp_data, use_fast_path=use_fast_path, **osqp_settings))
        for key, value in ((C_PEAK_MARGIN, s.peak_margin), (C_YAW_WEIGHT, s.yaw_weight),
                           (C_STRUCTURED, float(s.structured_start)),
                           (C_GAP_TOL, s.relative_gap_tol),
                           (C_MAX_RELIN, s.max_relinearisations),
                           (C_BOUND_TOL, s.bound_tolerance_n), (C_ITER_TOL, s.iterate_tolerance),
                           (C_ABS_TOL, s.force_residual_abs_n),
                           (C_REL_TOL, s.force_residual_rel),
                           (C_SAT_FRACTION, s.saturation_fraction)):
            self._cfg[key] = value
        self._inp = np.zeros((N_INPUT, n))
        self._con = w[W_CON:W_CON + N_CONST]
        self._bparts = w[W_BPARTS:W_BPARTS + N_BPART]
        self._f = (w[W_F], w[W_F + 1])
        self._m = (w[W_M:W_M + N_MODEL], w[W_M + N_MODEL:W_M + 2 * N_MODEL])
        self._bnd = (w[W_BND:W_BND + 2], w[W_BND + 2:W_BND + 4])
        self._scratch = w[W_SCRATCH]
        # The last cycle's final point and its model: the next cycle starts there, and its
        # tyre-inverse Newton from that slip instead of cold.
        self._last_f = w[W_LAST_F]
        self._last_m = w[W_LAST_M:W_LAST_M + N_MODEL]
        self._warm = False

    def reset(self) -> None:
        """Forget the previous operating point (the OSQP iterate is overwritten next solve)."""
        self._warm = False

    # ------------------------------------------------------------------ public entry
    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        # First the fused path (staging and the cycle's setup in one kernel call); a problem
        # that does not stage cleanly (bad numbers, lengths or types) takes the step-by-step
        # path below, which stages it again and decides as it always did.
        if self._native is not None:
            result = run_native(self, problem)
            return self._allocate_stepwise(problem) if result is None else result
        setup = self._stage_and_set_up(problem)
        if setup is None:
            return self._allocate_stepwise(problem)
        return self._solve_or_fall_back(problem, setup)

    def _allocate_stepwise(self, problem: AllocationProblem) -> AllocationResult:
        code = stage(problem, self._inp)
        if code == STAGE_BAD_SHAPE:
            n = check_structure(problem)  # raises for a malformed problem
            raise InputError(f"problem has {n} wheels, this allocator was built for {self._n}")
        if code == STAGE_BAD_NUMBER and describe_bad_numbers(problem) is not None:
            self._warm = False
            return fallback_result(problem, self._s, "invalid input")
        return self._solve_or_fall_back(problem, None)

    def _solve_or_fall_back(self, problem: AllocationProblem,
                            setup: tuple[float, float, float, float] | None
                            ) -> AllocationResult:
        try:
            result = self._solve(problem, setup)
        except (FloatingPointError, ValueError, ArithmeticError) as exc:
            result = fallback_result(problem, self._s, f"numerical error: {exc}")
        if result.status is AllocationStatus.FALLBACK:
            self._warm = False
        return result

    def _stage_and_set_up(self, problem: AllocationProblem
                          ) -> tuple[float, float, float, float] | None:
        """Stage ``problem`` and set the cycle up in one kernel call: setup_cycle's values,
        or None when the problem does not stage cleanly (wheel speeds of another length,
        arrays that are not float64 1-D, a bad number), and then nothing but ``self._inp``
        was written."""
        p = problem
        w = p.wheel_speed_radps  # only its length is checked (staging.stage)
        if w is not None and getattr(w, "shape", None) != (self._n,):
            return None
        has_rate, prev, step = rate_inputs(p)
        mz = p.yaw_moment_nm
        try:
            speed = float(p.speed_mps)
            code, f_ref, y_ref, ok0, y_changed = staged_setup_cycle(
                speed, float(p.required_force_n), 0.0 if mz is None else float(mz),
                mz is not None, p.normal_load_n, p.friction, p.tire_b, p.tire_c, p.tire_e,
                p.rolling_radius_m, p.efficiency_positive, p.efficiency_negative,
                p.max_torque_nm, p.min_torque_nm, p.max_power_w, p.y_m, has_rate,
                prev, step, self._inp,
                self._s.peak_margin, speed > SPEED_EPS_MPS, self._warm, self._last_f,
                self._last_m, self._con, self._bparts, self._f[0], self._m[0], self._bnd[0],
                self._y_cached)
        except (TypeError, ValueError):  # the dispatch refused the types: nothing ran
            return None
        if code != STAGE_OK:
            return None
        return f_ref, y_ref, ok0, y_changed

    # ------------------------------------------------------------------ the SQP loop
    def _solve(self, problem: AllocationProblem,
               setup: tuple[float, float, float, float] | None) -> AllocationResult:
        """The SQP cycle on ``problem``, staged into ``self._inp``; ``setup``: setup_cycle's
        values when _stage_and_set_up ran it already."""
        s = self._s
        speed = problem.speed_mps
        demand = problem.required_force_n
        mz = problem.yaw_moment_nm
        has_yaw = mz is not None
        has_rate = problem.previous_torque_nm is not None and \
            problem.max_torque_step_nm is not None
        has_power = speed > SPEED_EPS_MPS
        bparts = self._bparts
        con = self._con
        f0, f_other = self._f
        m0, m_other = self._m
        bnd, bnd_other = self._bnd
        px = self._px
        if setup is None:
            setup = setup_cycle(
                self._inp, s.peak_margin, has_rate, speed, has_power, demand, self._warm,
                self._last_f, self._last_m, con, bparts, f0, m0, bnd, self._y_cached)
        f_ref, y_ref, ok0, y_changed = setup
        self._warm = False
        if y_changed > 0.0:
            self._update_yaw_row(y_ref)
        power_ok = ok0 > 0.0
        tol_far = s.bound_tolerance_n + s.iterate_tolerance * f_ref
        solver = self._solver
        q, lower, upper, x0, y0 = self._q, self._lower, self._upper, self._x0, self._y0
        mz_value = 0.0 if mz is None else mz
        solve_s = 0.0
        iterations = 0
        osqp_iters = 0
        note = ""
        f1, m1 = f0, m0
        have_good = False
        gap_tol = s.relative_gap_tol
        trust_start = True
        for iterations in range(1, s.max_relinearisations + 1):
            # The QP's vectors and, where it has one, its structured optimum (x0) taken as
            # the SQP step, in one call.  OSQP solves the QP whose point is returned: when
            # this step converges, the same QP is solved by OSQP (from this point) below,
            # and its solution is the one used.
            try_start = trust_start and iterations < s.max_relinearisations
            target, started, code, gap, loss1, ok1 = prepare_and_start(
                m0, f0, bnd, f_ref, y_ref, demand, has_yaw, mz_value, s.yaw_weight,
                s.structured_start, px, q, lower, upper, self._yhat, x0, y0, try_start,
                f_other, m_other, con, tol_far, bparts, has_power, has_rate, self._scratch,
                bnd_other)
            use_osqp = True
            if started > 0.0 and try_start:
                use_osqp = code != -1.0 or (
                    ok1 > 0.0 and gap <= gap_tol * max(loss1, 1e-12) + 1e-15)
            if use_osqp:
                # A new P costs OSQP a KKT refactorisation; without its data scaling (off,
                # see the settings above) that is ~4 µs for 8 wheels, against 20 µs with it.
                solver.update_qp(q, lower, upper, px)
                if started > 0.0:
                    solver.warm_start(x0, y0)
                status, n_iter, t_s = solver.solve()
                solve_s += t_s
                osqp_iters += n_iter
                # OSQP moved away from the structured start: it was not this QP's optimum
                # (a wheel using both its parts); from now on OSQP solves every QP.
                trust_start = trust_start and n_iter <= 1
                x = solver.x
                if x is None or status not in _ACCEPTED:
                    return fallback_result(problem, s,
                                           f"OSQP status '{solver.status_name(status)}'",
                                           solve_time_us=1e6 * solve_s, iterations=iterations)
                finished = status not in _UNFINISHED
                code, gap, loss1, ok1 = after_qp(x, finished, f0, f_other, m0, m_other, con,
                                                 bnd, target, f_ref, tol_far, px, bparts,
                                                 has_power, has_rate, demand, self._scratch,
                                                 bnd_other)
                if code == -2.0:
                    return fallback_result(problem, s, "OSQP iterate not finite",
                                           solve_time_us=1e6 * solve_s, iterations=iterations)
                # An unfinished ADMM iterate (OSQP stopped early, or far outside its box) is
                # not a point to linearise at: solve again from the same model (OSQP resumes
                # from its iterate).  Only on the last pass is it projected and used.
                if not finished or code >= 0.0:
                    why = (solver.status_name(status) if code < 0.0
                           else self._far_message(x, int(code), bnd, f_ref))
                    note = f"; QP {iterations} unfinished ({why}), resumed"
                    if iterations < s.max_relinearisations:
                        continue
                    if have_good:
                        # Out of passes: keep the last finished point (its bounds and power
                        # check are still the current ``bnd`` / ``power_ok``).
                        f1, m1 = f0, m0
                        note += "; kept the last finished point"
                        break
                    gap, loss1, ok1 = relinearise(f0, f_other, m0, m_other, con, bnd, px,
                                                  f_ref, bparts, has_power, has_rate, demand,
                                                  self._scratch, bnd_other)
            f1 = f_other
            m1 = m_other
            power_ok = ok1 > 0.0
            # The new point becomes the linearisation point; its buffers swap with the old.
            f_other, f0 = f0, f1
            m_other, m0 = m0, m1
            bnd_other, bnd = bnd, bnd_other
            have_good = True
            if use_osqp and power_ok and gap <= gap_tol * max(loss1, 1e-12) + 1e-15:
                break
        else:
            note += f"; not converged in {s.max_relinearisations} re-linearisations"
        return self._conclude(problem, f1, m1, bnd, f_ref, power_ok, note, osqp_iters, solve_s,
                              iterations)

    def _conclude(self, problem: AllocationProblem, f1: np.ndarray, m1: np.ndarray,
                  bnd: np.ndarray, f_ref: float, power_ok: bool, note: str, osqp_iters: int,
                  solve_s: float, iterations: int) -> AllocationResult:
        """The end of the cycle at the final point ``f1`` / ``m1`` (bounds ``bnd``): the
        power-limit hold when it is above a limit, the final checks and the result."""
        s = self._s
        # ``bnd`` is linearised at the final point: the power limit moves with the slip.
        if not power_ok:
            f1, m1, bnd = self._hold_power_limit(problem, f1, m1, bnd, f_ref)
            note += "; power limit held conservatively"
        out = finish(problem, self._inp, f1, m1[M_SLIP], bnd, s, f_ref, note=note,
                     osqp_iterations=osqp_iters, solve_time_us=1e6 * solve_s,
                     iterations=iterations)
        if isinstance(out, str):
            return fallback_result(problem, s, out, solve_time_us=1e6 * solve_s,
                                   iterations=iterations)
        self._last_f[:] = f1
        self._last_m[:] = m1
        self._warm = True
        return out

    # ------------------------------------------------------------------ helpers
    def _update_yaw_row(self, y_ref: float) -> None:
        y = self._inp[I_Y]
        self._yhat[:] = y / y_ref
        self._a_data[self._layout.y_idx_p] = self._yhat
        self._a_data[self._layout.y_idx_m] = -y / y_ref
        self._solver.update(Ax=self._a_data.copy())

    @staticmethod
    def _far_message(x: np.ndarray, i: int, bnd: np.ndarray, f_ref: float) -> str:
        n = bnd.shape[1]
        return far_text(i, (float(x[i]) - float(x[n + i])) * f_ref, bnd[0, i], bnd[1, i])

    def _hold_power_limit(self, problem: AllocationProblem, f1: np.ndarray, m1: np.ndarray,
                          bnd: np.ndarray, f_ref: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Out of re-linearisations above a power limit: step back to P (1 − s) / V, which
        is inside the true limit, hold those wheels there and repair Σ F (rare)."""
        lo, hi = bnd[0], bnd[1]
        safe = power_safe_forces(problem, np.minimum(np.maximum(f1, lo), hi), m1[M_SLIP])
        held = safe != f1
        held_bnd = np.array([np.where(held & (safe < 0.0), safe, lo),
                             np.where(held & (safe > 0.0), safe, hi)])
        target = clip_to_sum(problem.required_force_n, held_bnd)
        h_p = np.fmin(np.fmax(m1[M_POS_CURV] * f_ref, 1e-6), 1e12)
        h_m = np.fmin(np.fmax(m1[M_NEG_CURV] * f_ref, 1e-6), 1e12)
        force = np.array(safe, dtype=float)
        repair_sum(force, held_bnd, target, 1.0 / np.where(safe >= 0.0, h_p, h_m))
        model = np.zeros_like(m1)
        evaluate_model(force, self._con, False, force, model, model)
        return force, model, held_bnd

