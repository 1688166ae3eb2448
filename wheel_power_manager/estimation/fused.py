"""The estimator's ordinary cycle as one compiled call.

:meth:`~.estimator.WheelStateEstimator.step` spent most of its time in the CPython glue
between the per-stage kernels of :mod:`.cycle` (a dozen kernel dispatches, the speed filter's
rows and update, scalar checks, the load model, the Estimate's copies).  :func:`fused_cycle`
runs the same stages in the same order, with the same floating-point operations in the same
order (the Python float arithmetic of the glue included: ``x ** 3`` is ``math.pow`` here,
``max``/``min`` keep Python's NaN rules), so every result is bit-identical.

It stops and hands the cycle back to the Python path where that path does something other
than arithmetic, before it has changed any state that path would not change itself:

- :data:`STOP_INPUT` first of all (nothing written): a per-wheel input of the wrong length,
  a non-finite time or one not after the last frame; the estimator's checked step then
  raises or rejects the frame with its own words;

- :data:`STOP_FUSE` after the per-wheel work: every wheel outside the gate (the re-acquisition
  counter and median), a ground speed outside its gate (counter, warnings), or no row at all;
  the estimator then runs its Python rows/update/finish (``_fuse``);
- :data:`STOP_NONFINITE` after the update: the filter became non-finite (reset);
- :data:`STOP_LIFT` in the load model: a wheel would lift (the core's full solve).

Other bits of the returned code say which warnings the Python side must word (none on an
ordinary cycle): the strings are built only then.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.jit import kernel
from ..core.vehicle import GRAVITY_MPS2, BoolArray, VehicleParams
from . import cycle as cy
from .friction import MU, MU_VAR, N_FRICTION
from .gating import MAX_YAW_RATE_RADPS, N_GATE, N_GATE_CFG
from .loads import LOAD_VAR, LOADS, N_LOADS, LoadEstimator, loads_finish, loads_linear
from .settings import EstimatorSettings
from .speed import (
    IDX_SCALE,
    KB_P,
    KB_TMP,
    KB_WORK,
    KB_X,
    KO_K,
    KO_S,
    KO_SI,
    KO_Y,
    KO_Z,
    KW_F,
    KW_H,
    KW_Q,
    KW_R,
    MAX_ROWS,
    N_SCRATCH,
    N_STATE,
    kf_predict,
    kf_update,
)
from .wheels import N_BANK, N_GEO, N_RADIUS, RADIUS, Mat

# return code bits
STOP_FUSE, STOP_NONFINITE, STOP_LIFT = 1, 2, 4
WARN_ABSURD, WARN_IMU, WARN_YAW, WARN_GROUND, WARN_DROPOUT, WARN_GATE, WARN_NO_VALID, \
    WARN_EXCLUDED, WARN_NONFINITE = (8 << i for i in range(9))
#: returned alone, before anything is written: a per-wheel input of the wrong length, or a
#: time that is not finite or not after the last frame (the checked Python step words it)
STOP_INPUT = 8 << 9

# par entries after cycle's (F_*): settings and load-model constants the glue read
(F_MAXDT, F_JERK, F_GRADE_PSD, F_BIAS_PSD, F_RADIUS_PSD, F_ACC_R, F_FORCE_R, F_GROUND_R,
 F_GROUND_GATE2, F_CAL_SPEED, F_CAL_UTIL, F_MAXACC, F_MAXGROUND, F_H_AX, F_H_GS, F_LOAD_REL,
 F_DEFL_NOISE) = range(cy.N_PAR, cy.N_PAR + 17)

# Rows of the estimator's one per-wheel matrix (``big``): each object's ``m`` is a view of
# its rows, so that the fused cycle takes one argument for all of them (a kernel call costs
# ~0.1 µs per array argument warm, more with cold caches).
B_WK = 0
B_BANK = B_WK + cy.N_WORK
B_RAD = B_BANK + N_BANK
B_FRIC = B_RAD + N_RADIUS
B_GATE = B_FRIC + N_FRICTION
B_LOADS = B_GATE + N_GATE
B_CST = B_LOADS + N_LOADS
B_GEO = B_CST + cy.N_CONST
N_BIG = B_GEO + N_GEO

# The estimator's one vector (``vec``): the parameters, the gate's configuration, the
# cycle's scalars (cycle.S_*) and Recovery's counters, as views.
V_PAR = 0
V_GCFG = F_DEFL_NOISE + 1
V_SC = V_GCFG + N_GATE_CFG
V_ST = V_SC + cy.N_SCALARS
N_VEC = V_ST + 2

#: rows of the per-wheel output array (one fresh array per Estimate)
(O_SLIP, O_SLIPV, O_LOAD, O_LOADV, O_RADIUS, O_UTIL, O_MU, O_MUV) = range(8)
N_OUT = 8


def parameters(s: EstimatorSettings, vehicle: VehicleParams, loads: LoadEstimator) -> Mat:
    """:func:`.cycle.parameters` followed by the ``F_*`` entries, each computed as the
    Python glue computes it."""
    return np.concatenate((cy.parameters(s, vehicle), [
        s.max_dt_s, s.jerk_psd, s.grade_psd, s.bias_psd, s.radius_psd, s.accel_noise_mps2 ** 2,
        s.force_balance_noise_mps2 ** 2, s.ground_speed_noise_mps ** 2, s.ground_gate_sigma ** 2,
        s.radius_cal_min_speed_mps, s.radius_cal_max_utilisation, s.max_accel_mps2,
        s.max_ground_speed_mps, 1.0 + GRAVITY_MPS2 * loads.pitch_per_ax,
        1.0 + GRAVITY_MPS2 * loads.pitch_per_gs, s.load_model_rel_std, s.deflection_noise_m]))


@kernel("void(float64[:,:], float64[:], float64[:], int64, float64, float64, float64, float64, "
        "float64, float64, float64)")
def _row(kh: Mat, kr: Mat, z: Mat, k: int, h0: float, h1: float, h2: float, h3: float,
         h4: float, zk: float, var: float) -> None:
    """SpeedFilter.add_row into row ``k``."""
    kh[k, 0] = h0
    kh[k, 1] = h1
    kh[k, 2] = h2
    kh[k, 3] = h3
    kh[k, 4] = h4
    z[k] = zk
    kr[k] = var


_F = "float64[:]"
_M = "float64[:,:]"
_RO = "Array(float64, 1, 'A', readonly=True)"
_SIG = ("UniTuple(float64, 8)(" + ", ".join(
    [_F, _M, "float64[:,:,:]",  # vec, big, the speed filter's buf
     _F, _F, _F, _RO, _RO, _F, _M, "boolean[:]",  # inputs, outputs
     "float64", "float64", "float64", "float64", "boolean", "boolean", "boolean"]) + ")")


@kernel(_SIG)
def fused_cycle(vec: Mat, big: Mat, buf: Mat, omega: Mat, torque: Mat, applied: Mat,
                acc: Mat, gyr: Mat, defl: Mat, out: Mat, valid: BoolArray, t: float,
                t_last: float, yaw: float, ground_in: float, has_acc: bool, has_gyro: bool,
                has_ground: bool) -> tuple[float, float, float, float, float, float, float,
                                           float]:
    """One cycle (module docstring).  ``vec``: entries ``V_*``; ``big``: per-wheel rows
    ``B_*``; ``buf``: SpeedFilter.buf (filterpy's x and P included).  Returns (code, rows,
    V, P00, a, P11, yaw rate, grade); ``sc`` keeps a_x, a_y and the ground speed that passed
    their checks (NaN: none) for the Python path."""
    nan = np.nan
    par = vec[V_PAR:V_GCFG]
    gcfg = vec[V_GCFG:V_SC]
    sc = vec[V_SC:V_ST]
    st = vec[V_ST:N_VEC]  # Recovery's counters [all wheels rejected, ground rejected]
    wk = big[B_WK:B_BANK]
    bank = big[B_BANK:B_RAD]
    rad = big[B_RAD:B_FRIC]
    fric = big[B_FRIC:B_GATE]
    gate = big[B_GATE:B_LOADS]
    loads = big[B_LOADS:B_CST]
    cst = big[B_CST:B_GEO]
    geo = big[B_GEO:N_BIG]
    kf_f = buf[KB_WORK, KW_F:KW_Q]
    kf_q = buf[KB_WORK, KW_Q:KW_H]
    kh = buf[KB_WORK, KW_H:KW_R]
    kr = buf[KB_WORK, KW_R, :MAX_ROWS]
    x = buf[KB_X, 0]
    x_prior = buf[KB_X, 1]
    x_post = buf[KB_X, 2]
    p = buf[KB_P, 0:N_STATE]
    p_prior = buf[KB_P, N_STATE:2 * N_STATE]
    p_post = buf[KB_P, 2 * N_STATE:3 * N_STATE]
    tmp3 = buf[KB_TMP:KB_TMP + N_SCRATCH]
    n = wk.shape[1]
    if (omega.shape[0] != n or torque.shape[0] != n or applied.shape[0] != n
            or defl.shape[0] != n or not math.isfinite(t) or not t > t_last):
        return float(STOP_INPUT), 0.0, nan, nan, nan, nan, yaw, nan
    code = 0
    # --- inputs (cycle.screen_inputs, gating.scalar_inputs)
    cy.screen_inputs(par, cst, wk, omega, torque, applied, sc)
    if sc[cy.S_ABSURD] != 0.0:
        code |= WARN_ABSURD
    ax = nan
    ay = nan
    if has_acc:
        lim = par[F_MAXACC]
        if acc.shape[0] >= 2 and math.isfinite(acc[0]) and abs(acc[0]) <= lim:
            ax = acc[0]
            if math.isfinite(acc[1]) and abs(acc[1]) <= lim:
                ay = acc[1]
        else:
            code |= WARN_IMU
    yaw_meas = nan
    if has_gyro:
        if (gyr.shape[0] == 3 and math.isfinite(gyr[2])
                and abs(gyr[2]) <= MAX_YAW_RATE_RADPS):
            yaw_meas = gyr[2]
        else:
            code |= WARN_YAW
    ground = nan
    if has_ground:
        if math.isfinite(ground_in) and abs(ground_in) <= par[F_MAXGROUND]:
            ground = ground_in
        else:
            code |= WARN_GROUND
    sc[cy.S_AX] = ax
    sc[cy.S_AY] = ay
    sc[cy.S_GROUND] = ground
    dt = t - t_last
    dropout = dt > par[F_MAXDT]
    if dropout:
        code |= WARN_DROPOUT
    # --- speed filter predict (SpeedFilter.predict)
    kf_f[0, 1] = dt
    qj = par[F_JERK]
    kf_q[0, 0] = qj * math.pow(dt, 3.0) / 3.0
    q01 = qj * math.pow(dt, 2.0) / 2.0
    kf_q[0, 1] = q01
    kf_q[1, 0] = q01
    kf_q[1, 1] = qj * dt
    sp = abs(x[0])
    if sp < 1.0:  # Python's max(|V|, 1.0), NaN kept
        sp = 1.0
    kf_q[2, 2] = par[F_GRADE_PSD] * sp * dt
    kf_q[3, 3] = par[F_BIAS_PSD] * dt
    kf_q[4, 4] = par[F_RADIUS_PSD] * dt
    kf_predict(x, p, kf_f, kf_q, x_prior, p_prior, tmp3)
    v_pred = x[0]
    v_var = p[0, 0]
    # --- every per-wheel filter up to the fused wheel row
    cy.wheel_cycle(par, cst, wk, sc, bank, rad, fric, gate, gcfg, geo, loads, t, dt, dropout,
                   yaw_meas, yaw, v_pred, v_var, x[1], p[1, 1], x[2])
    yaw = sc[cy.S_YAW]
    if sc[cy.S_GATE] != 0.0:
        code |= WARN_GATE
    if sc[cy.S_VALID] == 0.0:
        code |= WARN_NO_VALID
    # --- the rows; anything but the ordinary ones goes back to Python untouched
    fuse = sc[cy.S_FUSE]
    known = sc[cy.S_KNOWN] == n
    use_ground = False
    if not math.isnan(ground):
        nu = ground - v_pred
        use_ground = nu * nu <= par[F_GROUND_GATE2] * (v_var + par[F_GROUND_R])
        if not use_ground:
            return float(code | STOP_FUSE), 0.0, nan, nan, nan, nan, yaw, nan
    m = 0
    if not math.isnan(ax):
        m += 1
    if known:
        m += 1
    if fuse == cy.FUSE_OK:
        m += 1
    if use_ground:
        m += 1
    if fuse == cy.FUSE_REJECTED or m == 0:
        return float(code | STOP_FUSE), 0.0, nan, nan, nan, nan, yaw, nan
    z = buf[m, KO_Z, :m]
    k = 0
    if not math.isnan(ax):
        _row(kh, kr, z, k, 0.0, par[F_H_AX], par[F_H_GS], 1.0, 0.0, ax, par[F_ACC_R])
        k += 1
    if known:
        mass = par[cy.P_MASS]
        drag = par[cy.P_DRAG] * v_pred * abs(v_pred)
        _row(kh, kr, z, k, 0.0, 1.0, 1.0, 0.0, 0.0,
             (sc[cy.S_FSUM] - sc[cy.S_RRSUM] - drag) / mass,
             par[F_FORCE_R] + sc[cy.S_FVSUM] / (mass * mass))
        k += 1
    if fuse == cy.FUSE_OK:
        st[0] = 0.0
        _row(kh, kr, z, k, 1.0, 0.0, 0.0, 0.0, -v_pred, sc[cy.S_Z], sc[cy.S_ZVAR])
        k += 1
    calibrate = False
    if use_ground:
        st[1] = 0.0
        _row(kh, kr, z, k, 1.0, 0.0, 0.0, 0.0, 0.0, ground, par[F_GROUND_R])
        calibrate = (abs(ground) >= par[F_CAL_SPEED] and sc[cy.S_USED] > 0
                     and sc[cy.S_UTILMAX] <= par[F_CAL_UTIL])
    ok = kf_update(x, p, kh, z, kr[:m], -1 if calibrate else IDX_SCALE, buf[m, KO_Y, :m],
                   buf[m, KO_S:KO_S + m, :m], buf[m, KO_SI:KO_SI + m, :m],
                   buf[m, KO_K:KO_K + N_STATE, :m], x_post, p_post, tmp3)
    if not ok:
        return float(code | STOP_NONFINITE), float(m), nan, nan, nan, nan, yaw, nan
    if calibrate:
        eps = x[IDX_SCALE]  # SpeedFilter.take_scale
        x[IDX_SCALE] = 0.0
        cy.calibrate(par, wk, rad, fric, loads, ground, eps)
    # --- the finish (estimator._finish, LoadEstimator.update)
    v = x[0]
    a = x[1]
    gs = x[2]
    p00 = p[0, 0]
    p11 = p[1, 1]
    p22 = p[2, 2]
    accel_y = ay if not math.isnan(ay) else v * yaw
    sin_th = gs / GRAVITY_MPS2  # loads.clamp_sin: min(max(., -0.99), 0.99)
    if sin_th < -0.99:
        sin_th = -0.99
    if sin_th > 0.99:
        sin_th = 0.99
    cos_th = math.sqrt(1.0 - sin_th * sin_th)
    if loads_linear(loads, cos_th, a, accel_y, gs):
        return float(code | STOP_LIFT), float(m), nan, nan, nan, nan, yaw, nan
    loads_finish(loads, p11, p22, par[F_LOAD_REL], par[F_DEFL_NOISE], defl)
    common = p00 - 2.0 * v * p[0, 4] + v * v * p[4, 4]
    cy.finish(par, wk, sc, bank, rad, fric, loads, gate, v, common, True)
    g = gs / GRAVITY_MPS2
    if g < -1.0:
        g = -1.0
    if g > 1.0:
        g = 1.0
    grade = math.asin(g)
    if sc[cy.S_VALID] < n:
        code |= WARN_EXCLUDED
    if not math.isfinite(sc[cy.S_TOTAL] + v + p00 + a + p11 + yaw + grade):
        code |= WARN_NONFINITE
    for i in range(n):
        out[O_SLIP, i] = wk[cy.W_SLIP, i]
        out[O_SLIPV, i] = wk[cy.W_SLIPV, i]
        out[O_LOAD, i] = loads[LOADS, i]
        out[O_LOADV, i] = loads[LOAD_VAR, i]
        out[O_RADIUS, i] = rad[RADIUS, i]
        out[O_UTIL, i] = wk[cy.W_UTIL, i]
        out[O_MU, i] = fric[MU, i]
        out[O_MUV, i] = fric[MU_VAR, i]
        valid[i] = wk[cy.W_VALID, i] != 0.0
    return float(code), float(m), v, p00, a, p11, yaw, grade
