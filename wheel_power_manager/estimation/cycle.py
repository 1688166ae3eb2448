"""The estimator's per-wheel chain as a few compiled kernels over preallocated rows.

One :class:`~.estimator.WheelStateEstimator.step` calls, in order: :func:`screen_inputs`
(sample and torque checks), the speed filter's predict, :func:`wheel_cycle` (every per-wheel
filter's predict, jump test, yaw, turn geometry, the sensor gate, the wheel-rate update,
forces, the tyre inversion, each wheel's speed equivalent and the inverse-variance fusion),
the speed filter's update, :func:`calibrate` (only on ground-speed cycles that may learn the
radii) and :func:`finish` (slip, peak μ, utilisation).  On an ordinary cycle
:func:`.fused.fused_cycle` makes all these calls from compiled code; the Python path
(``WheelStateEstimator._step_python``) makes them one by one.  The per-object kernels of
:mod:`.wheels`, :mod:`.friction`, :mod:`.gating` and :mod:`.loads` do the work;
test_estim_fastpath checks the chain against the vectorised numpy equations it replaced.

Layout: ``wk`` holds this cycle's per-wheel quantities (rows ``W_*``, flags as 1/0), ``cst``
the vehicle's per-wheel constants (``C_*``), ``par`` the settings the kernels read (``P_*``)
and ``sc`` the scalars they hand back (``S_*``).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.jit import kernel
from ..core.vehicle import VehicleParams
from .friction import (
    MU,
    MU_VAR,
    friction_predict,
    friction_update,
    model_slip_kernel,
    utilisation_kernel,
)
from .gating import MAX_YAW_RATE_RADPS, VALID, gate_judge
from .kmath import fclip, fmax
from .loads import LOAD_VAR, LOADS
from .settings import EstimatorSettings
from .wheels import (
    GEO_STEERED,
    INIT,
    OMEGA,
    OMEGA_DOT,
    P11,
    P22,
    RADIUS,
    RVAR,
    Mat,
    bank_predict,
    bank_reset,
    bank_update,
    contact_factor,
    radius_predict,
    radius_set,
    radius_update_relative,
)

(W_OMEGA, W_FRESH, W_TORQUE, W_KNOWN, W_JUMP, W_GOOD, W_NEW, W_FACTOR, W_REFF, W_VRAW,
 W_FORCE, W_FVAR, W_RR, W_FX, W_SM, W_SMV, W_VEQ, W_VEQV, W_SLIP, W_SLIPV, W_VALID, W_UTIL,
 W_TMP, W_TMP2, W_MASK) = range(25)
N_WORK = 25
C_INERTIA, C_RR, C_TLIM, C_DRIVEN, C_TRACK = range(5)
N_CONST = 5
(P_WR, P_WQ, P_WNOISE, P_GATE, P_MAXACC, P_MAXW, P_TNOISE, P_SREL, P_SREL_NT, P_SABS,
 P_FLOOR, P_RPSD, P_RPRIOR, P_RDEV, P_CALU, P_FPSD, P_FMIN, P_FMAX, P_MASS, P_DRAG,
 P_GNOISE) = range(21)
N_PAR = 21
(S_ABSURD, S_KNOWN, S_GATE, S_FUSE, S_Z, S_ZVAR, S_FSUM, S_RRSUM, S_FVSUM,
 S_UTILMAX, S_USED, S_YAW, S_VALID, S_TOTAL, S_AX, S_AY, S_GROUND) = range(17)
N_SCALARS = 17
#: S_FUSE: no wheel in the gate's candidates / fused row in S_Z, S_ZVAR / none in the gate
FUSE_NONE, FUSE_OK, FUSE_REJECTED = 0, 1, 2

_ROLLING_FADE_MPS = 0.5
_YAW_TIME_CONSTANT_S = 0.05


def parameters(s: EstimatorSettings, vehicle: VehicleParams) -> Mat:
    """The ``par`` vector (layout ``P_*``)."""
    return np.array([
        s.wheel_speed_noise_radps ** 2, s.wheel_jerk_psd, s.wheel_speed_noise_radps,
        s.wheel_gate_sigma, s.max_wheel_accel_radps2, s.max_wheel_speed_radps,
        s.torque_noise_nm, s.slip_model_rel_std, s.slip_model_rel_std_no_torque,
        s.slip_model_abs_std, s.slip_speed_floor_mps, s.radius_psd,
        s.radius_prior_rel_std ** 2, s.radius_max_rel_dev, s.radius_cal_max_utilisation,
        s.friction_psd, s.friction_min, s.friction_max, vehicle.mass_kg,
        0.5 * vehicle.air_density_kgpm3 * vehicle.drag_area_m2, s.ground_speed_noise_mps],
        dtype=float)


def constants(vehicle: VehicleParams, rolling_resistance: Mat) -> Mat:
    """The ``cst`` matrix (layout ``C_*``)."""
    lim = np.maximum(np.abs(vehicle.max_torque_nm), np.abs(vehicle.min_torque_nm))
    return np.vstack([np.asarray(vehicle.wheel_inertia_kgm2, dtype=float),
                      np.asarray(rolling_resistance, dtype=float),
                      2.0 * lim + 1.0,  # beyond this a torque sample is corrupt
                      vehicle.driven.astype(float),
                      np.repeat([a.track_m for a in vehicle.axles], 2)])


@kernel("void(float64[:], float64[:,:], float64[:,:], float64[:], float64[:], float64[:], "
        "float64[:])")
def screen_inputs(par: Mat, cst: Mat, wk: Mat, omega: Mat, torque: Mat, applied: Mat,
                  sc: Mat) -> None:
    """Raw samples into ``wk``: ω, usable (finite, |ω| ≤ limit; NaN = no sample, neither
    usable nor absurd), torque (measured, else applied; NaN if unknown or far beyond the
    actuator).  Counts absurd samples and known torques into ``sc``."""
    absurd = 0
    known = 0
    for i in range(wk.shape[1]):
        w = omega[i]
        wk[W_OMEGA, i] = w
        ok = abs(w) <= par[P_MAXW]
        wk[W_FRESH, i] = 1.0 if ok else 0.0
        absurd += not ok and not math.isnan(w)
        tq = torque[i]
        if math.isnan(tq):
            tq = applied[i]
        if not abs(tq) <= cst[C_TLIM, i]:
            tq = np.nan
        wk[W_TORQUE, i] = tq
        wk[W_KNOWN, i] = 1.0 if math.isfinite(tq) else 0.0
        known += math.isfinite(tq)
    sc[S_ABSURD] = absurd
    sc[S_KNOWN] = known


@kernel("float64(float64[:,:], float64[:,:], float64[:,:], float64[:,:], float64[:,:], "
        "float64, float64)")
def _yaw_from_wheels(bank: Mat, rad: Mat, gate: Mat, geo: Mat, cst: Mat, yaw: float,
                     dt: float) -> float:
    """No gyro: the speed difference across the axles that do not steer, low-passed."""
    total = 0.0
    count = 0
    for k in range(bank.shape[1] // 2):
        i = 2 * k
        j = i + 1
        if (geo[GEO_STEERED, i] == 0.0 and gate[VALID, i] != 0.0 and bank[INIT, i] != 0.0
                and gate[VALID, j] != 0.0 and bank[INIT, j] != 0.0):
            total += (bank[OMEGA, j] * rad[RADIUS, j]
                      - bank[OMEGA, i] * rad[RADIUS, i]) / cst[C_TRACK, i]
            count += 1
    if count == 0:
        return yaw
    alpha = dt / (_YAW_TIME_CONSTANT_S + dt)
    meas = fclip(total / count, -MAX_YAW_RATE_RADPS, MAX_YAW_RATE_RADPS)
    return yaw + alpha * (meas - yaw)


@kernel("void(float64[:], float64[:,:], float64[:,:], float64[:,:], float64[:,:], "
        "float64[:,:], float64, float64, float64, float64, float64)")
def _forces(par: Mat, cst: Mat, wk: Mat, bank: Mat, rad: Mat, loads: Mat, a: float,
            a_var: float, vx: float, gs: float, known: float) -> None:
    """Circumferential force per wheel into ``W_FORCE``/``W_FVAR``, N: ``(T − I ω̇)/r``
    where the torque is known, otherwise the rest of the total force split over the driven
    wheels by load; rolling resistance into ``W_RR``."""
    n = wk.shape[1]
    fade = fclip(vx / _ROLLING_FADE_MPS, -1.0, 1.0)
    tn = par[P_TNOISE]
    for i in range(n):
        r = rad[RADIUS, i]
        # ω̇ ≈ a/r while the slip is steady: the vehicle's acceleration is known far better
        # than a differentiated wheel speed.  A wheel spinning up or down leaves that line
        # (its own filter's ω̇ disagrees beyond its noise) and then uses its own ω̇.
        rolling = a / r
        wd = bank[OMEGA_DOT, i]
        p22 = bank[P22, i]
        if abs(wd - rolling) > 3.0 * math.sqrt(p22) + 2.0:
            wdot = wd
            wdot_var = p22
        else:
            wdot = rolling
            wdot_var = a_var / (r * r)
        j = cst[C_INERTIA, i]
        wk[W_FORCE, i] = (wk[W_TORQUE, i] - j * wdot) / r
        tr = tn / r
        jr = j / r
        wk[W_FVAR, i] = tr * tr + jr * jr * wdot_var
        wk[W_RR, i] = cst[C_RR, i] * loads[LOADS, i] * fade
    if known == n:
        return
    total = par[P_MASS] * (a + gs) + par[P_DRAG] * vx * abs(vx)
    driven_unknown = 0
    for i in range(n):
        total += wk[W_RR, i]
        if wk[W_KNOWN, i] == 0.0 and cst[C_DRIVEN, i] != 0.0:
            driven_unknown += 1
    rest = total
    wsum = 0.0
    for i in range(n):
        if wk[W_KNOWN, i] != 0.0:
            rest -= wk[W_FORCE, i]
            continue
        share = cst[C_DRIVEN, i] != 0.0 or driven_unknown == 0
        if share:
            wsum += loads[LOADS, i]
    for i in range(n):
        if wk[W_KNOWN, i] != 0.0:
            continue
        share = cst[C_DRIVEN, i] != 0.0 or driven_unknown == 0
        part = rest * loads[LOADS, i] / wsum if (share and wsum > 0.0) else 0.0
        # Undriven wheels with unknown torque roll (resistance only); driven ones carry
        # their load share, with a large error: the true split is unknown.
        wk[W_FORCE, i] = part if share else wk[W_RR, i]
        half = 0.5 * part
        wk[W_FVAR, i] = half * half + 100.0


@kernel("void(float64[:], float64[:,:], float64[:,:], float64[:], float64[:,:], float64[:,:], "
        "float64[:,:], float64[:,:], float64[:], float64[:,:], float64[:,:], float64, float64, "
        "boolean, float64, float64, float64, float64, float64, float64, float64)")
def wheel_cycle(par: Mat, cst: Mat, wk: Mat, sc: Mat, bank: Mat, rad: Mat, fric: Mat,
                gate: Mat, gate_cfg: Mat, geo: Mat, loads: Mat, t: float, dt: float,
                dropout: bool, yaw_meas: float, yaw: float, v_pred: float, v_var: float,
                a: float, a_var: float, gs: float) -> None:
    """One cycle of every per-wheel filter up to the fused wheel-speed row (see module
    docstring); the scalars go to ``sc``.  ``yaw_meas`` NaN: no gyro."""
    n = wk.shape[1]
    if dropout:
        # Do not extrapolate the wheels' old angular accelerations across the gap.
        for i in range(n):
            bank[OMEGA_DOT, i] = 0.0
    bank_predict(bank, dt, par[P_WQ])
    radius_predict(rad, dt, par[P_RPSD], par[P_RPRIOR])
    friction_predict(fric, dt, par[P_FPSD], par[P_FMIN])
    max_step = par[P_MAXACC] * dt
    for i in range(n):
        nu = wk[W_OMEGA, i] - bank[OMEGA, i]
        s_nu = bank[P11, i] + par[P_WR]
        jump = (wk[W_FRESH, i] != 0.0 and bank[INIT, i] != 0.0
                and abs(nu) > par[P_GATE] * math.sqrt(s_nu) + max_step)
        wk[W_JUMP, i] = 1.0 if jump else 0.0
    yaw = (_yaw_from_wheels(bank, rad, gate, geo, cst, yaw, dt) if math.isnan(yaw_meas)
           else yaw_meas)
    sc[S_YAW] = yaw
    contact_factor(geo, yaw, v_pred, wk[W_FACTOR])
    for i in range(n):
        # NaN where no usable sample (absurd values must not reach any arithmetic).
        r_eff = rad[RADIUS, i] / wk[W_FACTOR, i]
        wk[W_REFF, i] = r_eff
        wk[W_VRAW, i] = (wk[W_OMEGA, i] if wk[W_FRESH, i] != 0.0 else np.nan) * r_eff
    sc[S_GATE] = gate_judge(gate, gate_cfg, t, wk[W_OMEGA], wk[W_FRESH], wk[W_JUMP],
                            wk[W_VRAW], v_pred, math.sqrt(v_var), a)
    n_valid = 0
    for i in range(n):
        fresh = wk[W_FRESH, i] != 0.0
        valid = gate[VALID, i] != 0.0
        n_valid += valid
        ini = bank[INIT, i] != 0.0
        good = fresh and wk[W_JUMP, i] == 0.0 and valid
        wk[W_GOOD, i] = 1.0 if good else 0.0
        # Newcomers and excluded wheels follow their own sensor, so the jump test tells a
        # sensor that is merely wrong from one that is erratic.
        wk[W_NEW, i] = 1.0 if (fresh and not (ini and valid)) else 0.0
        wk[W_MASK, i] = 1.0 if (good and ini) else 0.0
    sc[S_VALID] = n_valid
    bank_update(bank, wk[W_OMEGA], wk[W_MASK], par[P_WR])
    bank_reset(bank, wk[W_OMEGA], wk[W_NEW], par[P_WR])

    _forces(par, cst, wk, bank, rad, loads, a, a_var, v_pred, gs, sc[S_KNOWN])
    for i in range(n):
        wk[W_FX, i] = wk[W_FORCE, i] - wk[W_RR, i]  # the tyre's: less rolling resistance
    rel = par[P_SREL] if sc[S_KNOWN] == n else par[P_SREL_NT]
    model_slip_kernel(fric, wk[W_FX], loads[LOADS], wk[W_FVAR], rel, par[P_SABS], wk[W_SM],
                      wk[W_SMV])
    fsum = 0.0
    rrsum = 0.0
    fvsum = 0.0
    wsum = 0.0
    wz = 0.0
    cand = 0
    inside = 0
    used = 0
    util_max = -np.inf
    gate2 = par[P_GATE] * par[P_GATE]
    utilisation_kernel(fric, wk[W_FX], loads[LOADS], True, wk[W_TMP])
    for i in range(n):
        fsum += wk[W_FORCE, i]
        rrsum += wk[W_RR, i]
        fvsum += wk[W_FVAR, i]
        one_minus = 1.0 - wk[W_SM, i]
        vw = wk[W_VRAW, i]
        v_eq = vw * one_minus
        e = wk[W_REFF, i] * par[P_WNOISE] * one_minus
        var = vw * vw * (wk[W_SMV, i] + rad[RVAR, i]) + e * e
        wk[W_VEQ, i] = v_eq
        wk[W_VEQV, i] = var
        if wk[W_GOOD, i] == 0.0:
            continue
        cand += 1
        nu = v_eq - v_pred
        if nu * nu <= gate2 * (v_var + var):
            inside += 1
            w = 1.0 / var
            wsum += w
            wz += w * v_eq
        if math.isfinite(v_eq):
            used += 1
            util_max = fmax(util_max, wk[W_TMP, i])
    sc[S_FSUM] = fsum
    sc[S_RRSUM] = rrsum
    sc[S_FVSUM] = fvsum
    sc[S_USED] = used
    sc[S_UTILMAX] = util_max
    if cand == 0:
        sc[S_FUSE] = FUSE_NONE
    elif inside == 0:
        sc[S_FUSE] = FUSE_REJECTED
    else:
        sc[S_FUSE] = FUSE_OK
        sc[S_Z] = wz / wsum
        sc[S_ZVAR] = 1.0 / wsum


@kernel("void(float64[:], float64[:,:], float64[:,:], float64[:,:], float64[:,:], float64, "
        "float64)")
def calibrate(par: Mat, wk: Mat, rad: Mat, fric: Mat, loads: Mat, ground: float,
              eps: float) -> None:
    """The ground speed has told the filter how far off the radii are (ε): move them all,
    then each lightly loaded wheel's radius relative to the others, from
    ``V_ground·c / (ω r̂ (1 − s_model))`` (c: contact speed factor in a turn)."""
    radius_set(rad, eps, par[P_RDEV])
    utilisation_kernel(fric, wk[W_FX], loads[LOADS], True, wk[W_TMP])
    gn = par[P_GNOISE] / ground
    for i in range(wk.shape[1]):
        om = wk[W_OMEGA, i]
        cal = wk[W_GOOD, i] != 0.0 and wk[W_TMP, i] <= par[P_CALU] and abs(om) > 0.5
        wk[W_MASK, i] = 1.0 if cal else 0.0
        if not cal:
            om = 1.0
        one_minus = 1.0 - wk[W_SM, i]
        wk[W_TMP, i] = ground * wk[W_FACTOR, i] / (om * rad[RADIUS, i] * one_minus)
        wn = par[P_WNOISE] / om
        wk[W_TMP2, i] = gn * gn + wk[W_SMV, i] / (one_minus * one_minus) + wn * wn
    radius_update_relative(rad, wk[W_TMP], wk[W_TMP2], wk[W_MASK], par[P_RDEV])


@kernel("void(float64[:], float64[:,:], float64[:], float64[:,:], float64[:,:], float64[:,:], "
        "float64[:,:], float64[:,:], float64, float64, boolean)")
def finish(par: Mat, wk: Mat, sc: Mat, bank: Mat, rad: Mat, fric: Mat, loads: Mat,
           gate: Mat, v: float, common: float, have_force: bool) -> None:
    """Slip and its variance per wheel, the peak-μ update, utilisation; ``common`` is the
    variance of ``V − V ε`` (δs = −(δV − V δε)/(ω r̂): speed and common radius errors partly
    cancel).  Counts the valid wheels and sums every output (finite check) into ``sc``."""
    n = wk.shape[1]
    floor = par[P_FLOOR]
    n_valid = 0
    for i in range(n):
        om = bank[OMEGA, i]
        vw = om * rad[RADIUS, i] / wk[W_FACTOR, i]
        den = fmax(abs(vw), floor)
        slip = fclip((vw - v) / den, -1.0, 1.0)
        var = (common + vw * vw * (bank[P11, i] / fmax(om * om, 1e-6) + rad[RVAR, i])) / (
            den * den)
        valid = gate[VALID, i] != 0.0 and bank[INIT, i] != 0.0
        n_valid += valid
        if not valid:
            slip = wk[W_SM, i] if have_force else 0.0
            var = wk[W_SMV, i] + 0.01 if have_force else 1.0
        wk[W_SLIP, i] = slip
        wk[W_SLIPV, i] = var
        wk[W_VALID, i] = 1.0 if valid else 0.0
        wk[W_MASK, i] = 1.0 if (valid and wk[W_KNOWN, i] != 0.0
                                and wk[W_FRESH, i] != 0.0) else 0.0
    if have_force and abs(v) > 1.0:
        friction_update(fric, wk[W_SLIP], wk[W_SLIPV], wk[W_FX], wk[W_FVAR], loads[LOADS],
                        loads[LOAD_VAR], wk[W_MASK], par[P_FMIN], par[P_FMAX])
    utilisation_kernel(fric, wk[W_FX], loads[LOADS], False, wk[W_UTIL])
    total = 0.0
    for i in range(n):
        total += (wk[W_SLIP, i] + wk[W_SLIPV, i] + loads[LOADS, i] + loads[LOAD_VAR, i]
                  + rad[RADIUS, i] + wk[W_UTIL, i] + fric[MU, i] + fric[MU_VAR, i])
    sc[S_VALID] = n_valid
    sc[S_TOTAL] = total
