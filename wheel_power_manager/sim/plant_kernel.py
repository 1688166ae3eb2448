"""The plant's compiled step: driveline → wheels, tyres, chassis, suspension, energy books.

:func:`advance` runs ``n_steps`` fixed plant steps (the 10 steps of a control period) in one
call: each step asks the driveline for the wheel torques at the start-of-step wheel speeds,
integrates the plant (equations in ``sim.plant``), then books the driveline's energy with
the mid-step speeds.  Every array is owned by the Python objects (``Plant``, the drivelines),
which read their results from it.  One call costs ~3 µs of dispatch plus ~2 µs per step on
8 wheels, where the same step in Python floats cost ~50 µs.

Everything a kernel here calls, and every row and index constant it compiles in, lives in
this file: numba invalidates a cached kernel only when its own source file changes, so a
helper or constant imported from another module could stay stale in the cache.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..core.jit import kernel

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

V_EPS_MPS = 0.3
V_LAT_FLOOR_MPS = 3.0
#: rolling resistance fades in over this speed (tanh), so a parked vehicle is not pushed
V_ROLL_MPS = 0.05
_INV_V_ROLL = 1.0 / V_ROLL_MPS
#: the terrain is looked up every this many steps; the road input to the suspension is
#: interpolated linearly in between, μ, f and the tyre shape are held (10 ms: 5 cm of road at
#: 5 m/s, the grid spacing; at 20 m/s wavelengths below ~0.4 m are smoothed, which the tyre's
#: contact patch does anyway)
TERRAIN_EVERY = 10

# chassis state ``cs`` (float64): time, pose, velocities, suspension, books, held terrain
(C_T, C_S, C_ELEV, C_PSI, C_Y, C_VX, C_VY, C_R, C_AX, C_AY, C_Q0, C_Q1, C_Q2, C_QD0, C_QD1,
 C_QD2, C_E_SLIP, C_E_LAT, C_E_ROLL, C_E_DRAG, C_GRADE, C_SIN_G, C_W_COS, C_FORWARD,
 C_ROLL_FULL, C_DT, N_CHASSIS) = range(27)
# counters ``cnt`` (int64): steps taken, steps since the last terrain lookup
K_STEPS, K_SLOW = range(2)
# plant parameters ``pp`` (float64)
(P_M, P_IZ, P_INV_M, P_INV_IP, P_INV_IR, P_H, P_DRAG_K, P_WEIGHT, P_SENS, P_MEAN_STATIC,
 P_MAX_ABS_B, P_LENGTH, P_INV_GRID, P_GRADE_CONST, N_PARAMS) = range(15)
# per-wheel constants ``pw`` (rows × wheels): suspension, wheel, steering geometry
(W_K, W_C, W_KA, W_KB, W_CA, W_CB, W_A, W_B, W_J, W_R0, W_KD0, W_COS, W_SIN, W_UR, W_WR,
 W_MZL, W_MZS, N_WHEEL_CONST) = range(18)
# per-wheel state ``ws`` (rows × wheels): states, last-step results, held terrain, scratch
(S_OM, S_OM_MID, S_TQ, S_WPOS, S_WALL, S_SLIP, S_FL, S_FS, S_RZ, S_ROLL, S_RAD, S_MU, S_FROLL,
 S_TB, S_TC, S_TE, S_ROAD, S_DROAD, S_F0, S_KW, S_G, S_AW, S_D, S_U, S_W, S_BC, S_DOM,
 N_WHEEL_STATE) = range(28)
# drivelines: kind ``dk[D_KIND]``, unit kinds ``dk[D_AXLE]``, ``dk[D_WHEEL]``; per-wheel rows
# ``dw``, scalars ``ds``, per driven axle ``aw`` (wind-ups, then scratch)
DL_HOLD, DL_MECHATRONIC, DL_MECHANICAL = range(3)
U_OPEN, U_LOCKED, U_LSD = range(3)
D_KIND, D_AXLE, D_WHEEL, D_LIMIT_K = range(4)
R_ACT, R_CMD, R_LO, R_HI, R_PMAX, R_TMIN, R_TMAX, R_BRANCH, R_EP, R_INV_EN, N_DL_WHEEL = range(11)
(G_ALPHA, G_DEMAND, G_GOVERNOR, G_INPUT, G_PMAX, G_MAX_BIAS, G_INTERNAL, G_K_AXLE, G_C_AXLE,
 G_K_WHEEL, G_C_WHEEL, N_DL_SCALARS) = range(12)
A_AXLE_WU, A_WHEEL_WU, A_AXLE_W, A_AXLE_T, A_TL, A_TR, N_AXLE_ROWS = range(7)

#: the stiffest lock coupling (what the heavy vehicles get; ``sim.driveline.lock_coupling``
#: softens it where the wheels are too light for the explicit step)
LOCK_STIFFNESS_NMPRAD = 2.0e6
LOCK_DAMPING_NMSPRAD = 1.0e4
BIAS_DW_LO_RADPS, BIAS_DW_HI_RADPS = 0.25, 0.5
#: steps between refreshes of the mechatronic bounds |T ω| ≤ P_max (ω moves little in 5 ms)
LIMIT_EVERY = 5

_DL_SIG = "float64[:, :], float64[:], int64[:], int64[:, :], float64[:, :]"
#: wheel speeds from outside may be read-only arrays (a read-only signature takes both)
_RO = 'Array(float64, 1, "A", readonly=True)'
_TERRAIN_SIG = "float64[:, :], int64[:], float64[:], float64[:, :, :], float64[:], float64[:]"


@kernel("float64(float64, float64)")
def _bias(dw_abs: float, max_bias: float) -> float:
    """Chrono XWD bias ratio: 1 up to BIAS_DW_LO, linear to ``max_bias`` at BIAS_DW_HI."""
    ramp = (dw_abs - BIAS_DW_LO_RADPS) * (1.0 / (BIAS_DW_HI_RADPS - BIAS_DW_LO_RADPS))
    ramp = 0.0 if ramp < 0.0 else (1.0 if ramp > 1.0 else ramp)
    return 1.0 + (max_bias - 1.0) * ramp


@kernel("void(float64, " + _RO + ", " + _DL_SIG + ", float64[:])")
def driveline_torque(dt: float, omega: F64, dw: F64, ds: F64, dk: I64, axles: I64, aw: F64,
                     out: F64) -> None:
    """The wheel torques for the start-of-step speeds ``omega`` into ``dw[R_ACT]`` and
    ``out`` (the models: ``sim.driveline``; DL_HOLD leaves ``out`` as it is)."""
    n = omega.shape[0]
    kind = dk[D_KIND]
    if kind == DL_MECHATRONIC:
        if dk[D_LIMIT_K] <= 0:
            for i in range(n):
                aw_i = abs(omega[i])
                lim = dw[R_PMAX, i] / (aw_i if aw_i > 1e-3 else 1e-3)
                tmin, tmax = dw[R_TMIN, i], dw[R_TMAX, i]
                dw[R_LO, i] = tmin if tmin > -lim else -lim
                dw[R_HI, i] = tmax if tmax < lim else lim
            dk[D_LIMIT_K] = LIMIT_EVERY
        dk[D_LIMIT_K] -= 1
        alpha = ds[G_ALPHA]
        for i in range(n):
            a = dw[R_ACT, i]
            t = a + alpha * (dw[R_CMD, i] - a)
            if t < dw[R_LO, i]:
                t = dw[R_LO, i]
            dw[R_ACT, i] = out[i] = t if t < dw[R_HI, i] else dw[R_HI, i]
        return
    if kind != DL_MECHANICAL:
        return
    na = axles.shape[1]
    mean_w = 0.0
    for k in range(na):
        aw[A_AXLE_W, k] = (omega[axles[0, k]] + omega[axles[1, k]]) * 0.5
        mean_w += aw[A_AXLE_W, k]
    mean_w /= na
    t_in = ds[G_DEMAND]
    gov = ds[G_GOVERNOR]
    over = (abs(mean_w) - gov) / (0.1 * gov)
    if over > 0.0 and t_in * mean_w > 0.0:
        t_in *= max(1.0 - over, 0.0)
    if abs(t_in * mean_w) > ds[G_PMAX]:
        t_in = math.copysign(ds[G_PMAX] / abs(mean_w), t_in)
    ds[G_INPUT] = t_in
    mb = ds[G_MAX_BIAS]
    # inter-axle unit → aw[A_AXLE_T]
    unit = dk[D_AXLE]
    max_dev = 0.0
    for k in range(na):
        max_dev = max(max_dev, abs(aw[A_AXLE_W, k] - mean_w))
    if unit == U_OPEN or (unit == U_LSD and max_dev <= 0.5 * BIAS_DW_LO_RADPS):
        for k in range(na):
            aw[A_AXLE_T, k] = t_in / na
    elif unit == U_LOCKED:
        for k in range(na):
            aw[A_AXLE_T, k] = (t_in / na) - (ds[G_K_AXLE] * aw[A_AXLE_WU, k]
                                             + ds[G_C_AXLE] * (aw[A_AXLE_W, k] - mean_w))
    else:
        tot = 0.0
        for k in range(na):
            d = aw[A_AXLE_W, k] - mean_w
            # bias^(∓1/2), the slower side +; d t_in = 0 means bias 1 or no torque to split
            aw[A_AXLE_T, k] = _bias(2.0 * abs(d), mb) ** (-0.5 * math.copysign(1.0, d * t_in))
            tot += aw[A_AXLE_T, k]
        for k in range(na):
            aw[A_AXLE_T, k] = t_in * aw[A_AXLE_T, k] / tot
    # inter-wheel unit per axle → aw[A_TL], aw[A_TR]
    unit = dk[D_WHEEL]
    max_dev = 0.0
    for k in range(na):
        max_dev = max(max_dev, abs((omega[axles[0, k]] - omega[axles[1, k]]) * 0.5))
    for k in range(na):
        t = aw[A_AXLE_T, k]
        d = (omega[axles[0, k]] - omega[axles[1, k]]) * 0.5
        if unit == U_OPEN or (unit == U_LSD and max_dev <= 0.5 * BIAS_DW_LO_RADPS):
            aw[A_TL, k] = t * 0.5
            aw[A_TR, k] = t * 0.5
        elif unit == U_LOCKED:
            tau = ds[G_K_WHEEL] * aw[A_WHEEL_WU, k] + ds[G_C_WHEEL] * d
            aw[A_TL, k] = t * 0.5 - tau
            aw[A_TR, k] = t * 0.5 + tau
        else:
            bias = _bias(2.0 * abs(d), mb)
            # the slower wheel (under drive) gets bias / (1 + bias)
            share = (bias if d * t < 0.0 else 1.0) / (1.0 + bias)
            aw[A_TL, k] = t * share
            aw[A_TR, k] = t - aw[A_TL, k]
    for i in range(n):
        dw[R_BRANCH, i] = 0.0
    for k in range(na):
        dw[R_BRANCH, axles[0, k]] = aw[A_TL, k]
        dw[R_BRANCH, axles[1, k]] = aw[A_TR, k]
    # at the wheel T_w = η⁺ T_b on positive flow, T_b / η⁻ on negative
    for i in range(n):
        tb = dw[R_BRANCH, i]
        dw[R_ACT, i] = out[i] = tb * (dw[R_EP, i] if tb * omega[i] >= 0.0 else dw[R_INV_EN, i])


@kernel("void(float64, " + _RO + ", " + _DL_SIG + ")")
def driveline_book(dt: float, omega_mid: F64, dw: F64, ds: F64, dk: I64, axles: I64,
                   aw: F64) -> None:
    """A mechanical driveline's internal loss (input power at the carrier speed minus what
    the branches took) and the lock couplings' wind-up, with the mid-step speeds."""
    if dk[D_KIND] != DL_MECHANICAL:
        return
    na = axles.shape[1]
    sum_w = 0.0
    for k in range(na):
        aw[A_AXLE_W, k] = (omega_mid[axles[0, k]] + omega_mid[axles[1, k]]) * 0.5
        sum_w += aw[A_AXLE_W, k]
    mean_w = sum_w / na
    src = ds[G_INPUT] * sum_w / na
    wheel = 0.0
    for i in range(omega_mid.shape[0]):
        wheel += dw[R_BRANCH, i] * omega_mid[i]
    ds[G_INTERNAL] += (src - wheel) * dt
    if dk[D_AXLE] == U_LOCKED:
        for k in range(na):
            aw[A_AXLE_WU, k] += (aw[A_AXLE_W, k] - mean_w) * dt
    if dk[D_WHEEL] == U_LOCKED:
        for k in range(na):
            aw[A_WHEEL_WU, k] += (omega_mid[axles[0, k]] - omega_mid[axles[1, k]]) * (0.5 * dt)


@kernel("float64(float64, float64, float64, int64)")
def _grid_u(pos: float, length: float, inv_grid: float, n_grid: int) -> float:
    """Fractional index of path distance ``pos`` on the periodic grid (``pos % length`` may
    round up to ``length`` itself: wrap that too)."""
    u = (pos % length) * inv_grid
    return u - n_grid if u >= n_grid else u


@kernel("void(float64, float64[:], float64[:], float64[:, :], float64[:, :], "
        + _TERRAIN_SIG + ")")
def _sample_terrain(dt: float, cs: F64, pp: F64, pw: F64, ws: F64, flat: F64, track: I64,
                    starts: F64, surf: F64, grade_d: F64, grade_v: F64) -> None:
    """The terrain under the wheels now and ``TERRAIN_EVERY`` steps ahead: μ, f, B, C, E
    held, the road input to the suspension interpolated linearly in between.  ``flat`` is
    ``PathTerrain``'s table ((grid point · 2 + track, [μ mult, f mult, z, dz/ds]), linear in
    distance, periodic); ``surf`` the nominal (segment, wheel, [μ, f, B, C, E])."""
    vx = cs[C_VX]
    horizon = TERRAIN_EVERY * dt * vx
    length, inv_grid = pp[P_LENGTH], pp[P_INV_GRID]
    n_grid = (flat.shape[0] - 2) // 2
    inv = 1.0 / TERRAIN_EVERY
    for i in range(ws.shape[1]):
        pos = cs[C_S] + pw[W_A, i]
        seg = 0
        for s0 in starts[1:]:
            if s0 <= pos:
                seg += 1
        road0 = road = 0.0
        for ahead in range(2):
            u = _grid_u(pos + horizon if ahead else pos, length, inv_grid, n_grid)
            i0 = int(u) if u == u else 0  # NaN: any row, the NaN fraction propagates
            j = i0 * 2 + track[i]
            fr = u - i0
            z = flat[j, 2] + (flat[j + 2, 2] - flat[j, 2]) * fr
            dz = flat[j, 3] + (flat[j + 2, 3] - flat[j, 3]) * fr
            road = pw[W_KD0, i] + pw[W_K, i] * z + pw[W_C, i] * dz * vx
            if not ahead:
                road0 = road
                ws[S_MU, i] = (flat[j, 0] + (flat[j + 2, 0] - flat[j, 0]) * fr) * surf[seg, i, 0]
                ws[S_FROLL, i] = (flat[j, 1] + (flat[j + 2, 1] - flat[j, 1]) * fr) * surf[seg, i, 1]
        ws[S_DROAD, i] = (road - road0) * inv
        # the first step of the period adds droad back
        ws[S_ROAD, i] = road0 - ws[S_DROAD, i]
        ws[S_TB, i], ws[S_TC, i], ws[S_TE, i] = surf[seg, i, 2], surf[seg, i, 3], surf[seg, i, 4]
        ws[S_BC, i] = surf[seg, i, 2] * surf[seg, i, 3]
    grade = pp[P_GRADE_CONST] if grade_d.shape[0] == 1 else \
        math.atan(np.interp(cs[C_S], grade_d, grade_v))
    cs[C_GRADE] = grade
    cs[C_SIN_G] = math.sin(grade)
    cs[C_W_COS] = pp[P_WEIGHT] * math.cos(grade)
    rb = abs(cs[C_R]) * pp[P_MAX_ABS_B]
    # every contact point moves forward faster than v_eps and no wheel can turn backwards
    # that fast within one terrain period: the slip denominator is max(ω r, u)
    cs[C_FORWARD] = 1.0 if vx - rb > 4.0 * V_EPS_MPS else 0.0
    # tanh(u / 0.05) is 1 to 1e-4 above 0.25 m/s: skip it while every wheel is faster
    cs[C_ROLL_FULL] = 1.0 if vx > 0.5 and rb < 0.1 else 0.0


@kernel("void(float64, float64[:], float64[:], float64[:, :], float64[:, :])")
def _plant_step(dt: float, cs: F64, pp: F64, pw: F64, ws: F64) -> None:
    """One plant step with the torques in ``ws[S_TQ]`` (the equations: ``sim.plant``)."""
    n = ws.shape[1]
    vx, vy, r = cs[C_VX], cs[C_VY], cs[C_R]
    q0, q1, q2 = cs[C_Q0], cs[C_Q1], cs[C_Q2]
    qd0, qd1, qd2 = cs[C_QD0], cs[C_QD1], cs[C_QD2]
    sens, mean_static = pp[P_SENS], pp[P_MEAN_STATIC]
    forward, roll_full = cs[C_FORWARD] != 0.0, cs[C_ROLL_FULL] != 0.0
    sum_fw = sum_kj = 0.0
    g0 = g1 = g2 = 0.0
    for i in range(n):
        rd = ws[S_ROAD, i] + ws[S_DROAD, i]
        ws[S_ROAD, i] = rd
        rz = rd - (q0 * pw[W_K, i] + q1 * pw[W_KA, i] + q2 * pw[W_KB, i] + qd0 * pw[W_C, i]
                   + qd1 * pw[W_CA, i] + qd2 * pw[W_CB, i])
        if rz < 0.0:  # lifted off (a NaN passes through to the finiteness checks)
            rz = 0.0
        g0 += rz
        g1 += rz * pw[W_A, i]
        g2 += rz * pw[W_B, i]
        r0 = pw[W_R0, i]
        rad = r0 if sens == 0.0 else r0 - sens * (rz - mean_static)
        dt_rad = rad * dt
        cs_i, sn_i = pw[W_COS, i], pw[W_SIN, i]
        u = vx * cs_i + vy * sn_i + r * pw[W_UR, i]
        w = vx * -sn_i + vy * cs_i + r * pw[W_WR, i]
        vt = ws[S_OM, i] * rad
        inv_den = 1.0 / ((vt if vt > u else u) if forward else max(abs(vt), abs(u), V_EPS_MPS))
        slip = (vt - u) * inv_den
        # Magic Formula (core.tire.force_n, written out so F and its slope share work)
        d = ws[S_MU, i] * rz
        x = ws[S_TB, i] * slip
        phi = x - ws[S_TE, i] * (x - math.atan(x))
        cat = ws[S_TC, i] * math.atan(phi)
        f0 = d * math.sin(cat)
        # dF/dω for the implicit step, without the factor (1 − E + E/(1 + x²)) ≤ 1: a
        # slightly stiffer Jacobian, i.e. it errs on the stable (over-damped) side.
        dc = d * math.cos(cat)
        kw = (dc if dc > 0.0 else 0.0) * (ws[S_BC, i] / (phi * phi + 1.0)) * (rad * inv_den)
        j = pw[W_J, i]
        g = 1.0 / (j + dt_rad * kw)
        a_w = ws[S_TQ, i] * dt - dt_rad * f0
        kwg = kw * g
        roll = ws[S_FROLL, i] * rz if roll_full else \
            (ws[S_FROLL, i] * rz) * math.tanh(u * _INV_V_ROLL)
        sum_fw += (f0 + kwg * a_w) - roll
        sum_kj += kwg * (j / rad)
        ws[S_RZ, i], ws[S_ROLL, i], ws[S_RAD, i], ws[S_F0, i] = rz, roll, rad, f0
        ws[S_KW, i], ws[S_G, i], ws[S_AW, i], ws[S_D, i] = kw, g, a_w, d
        ws[S_U, i], ws[S_W, i], ws[S_SLIP, i] = u, w, slip
    # Wheels and chassis implicitly together (linearised): F_i = f0 + kw (Δω_i − Δu/r_i),
    # J Δω_i = dt (T_i − r_i F_i), m Δu = dt (Σ F_i − rest).  Eliminating Δω_i gives
    # F_i = F_i^w − kw J Δu / (r D_i), D_i = J + dt r kw, and a scalar equation for Δu.
    # Without the chassis term the tyre would see the new ω against the old speed: a
    # one-step lag that biases the slip by ~10 % while accelerating.
    m = pp[P_M]
    sin_g = cs[C_SIN_G]
    weight = pp[P_WEIGHT]
    drag = pp[P_DRAG_K] * vx * abs(vx)
    rest = drag + weight * sin_g - m * vy * r
    du = dt * (sum_fw - rest) / (m + dt * sum_kj)
    dudt = dt * du
    fx = fy = mz = 0.0
    for i in range(n):
        kw, rad = ws[S_KW, i], ws[S_RAD, i]
        d_om = (ws[S_AW, i] + dudt * kw) * ws[S_G, i]
        fl = ws[S_F0, i] + kw * (d_om - du / rad)
        # side force inside the friction ellipse, cornering stiffness B C F_y,max
        d = ws[S_D, i]
        e2 = (d - fl) * (d + fl)
        au = abs(ws[S_U, i])
        # fs is minus the side force (it opposes w); the force rows account for the sign
        fs = (math.sqrt(e2) if e2 > 0.0 else 0.0) * math.tanh(
            ws[S_BC, i] * ws[S_W, i] / (au if au > V_LAT_FLOOR_MPS else V_LAT_FLOOR_MPS))
        fl_ch = fl - ws[S_ROLL, i]
        cs_i, sn_i = pw[W_COS, i], pw[W_SIN, i]
        fx += cs_i * fl_ch + sn_i * fs
        fy += sn_i * fl_ch + -cs_i * fs
        mz += pw[W_MZL, i] * fl_ch + pw[W_MZS, i] * fs
        ws[S_DOM, i], ws[S_FL, i], ws[S_FS, i] = d_om, fl, fs
    ax_body = (fx - drag - weight * sin_g) / m
    vx_new = vx + dt * (ax_body + vy * r)
    vy_new = vy + dt * (fy / m - vx * r)
    r_new = r + dt * mz / pp[P_IZ]
    vx_m, vy_m, r_m = 0.5 * (vx + vx_new), 0.5 * (vy + vy_new), 0.5 * (r + r_new)
    # books with mid-step velocities: slip F (ω r − u); lateral −F_y w (fs is −F_y);
    # rolling R u; per wheel ∫max(Tω, 0)dt and ∫Tω dt (the driveline's branch losses)
    e_slip = e_lat = e_roll = 0.0
    for i in range(n):
        om = ws[S_OM, i]
        d_om = ws[S_DOM, i]
        om_m = om + 0.5 * d_om
        ws[S_OM, i] = om + d_om
        ws[S_OM_MID, i] = om_m
        cs_i, sn_i = pw[W_COS, i], pw[W_SIN, i]
        u_m = vx_m * cs_i + vy_m * sn_i + r_m * pw[W_UR, i]
        e_slip += ws[S_FL, i] * (ws[S_RAD, i] * om_m - u_m)
        e_lat += ws[S_FS, i] * (vx_m * -sn_i + vy_m * cs_i + r_m * pw[W_WR, i])
        e_roll += ws[S_ROLL, i] * u_m
        p_dt = ws[S_TQ, i] * om_m * dt
        if p_dt > 0.0:
            ws[S_WPOS, i] += p_dt
        ws[S_WALL, i] += p_dt
    cs[C_E_SLIP] += e_slip * dt
    cs[C_E_LAT] += e_lat * dt
    cs[C_E_ROLL] += e_roll * dt
    cs[C_E_DRAG] += drag * vx_m * dt
    # suspension: semi-implicit Euler on heave, pitch, roll (G @ R_z = Σ R, Σ R a, Σ R b)
    qd0 += (g0 - cs[C_W_COS]) * (pp[P_INV_M] * dt)
    qd1 += (g1 + pp[P_H] * fx) * (pp[P_INV_IP] * dt)
    qd2 += (g2 + pp[P_H] * fy) * (pp[P_INV_IR] * dt)
    cs[C_Q0], cs[C_Q1], cs[C_Q2] = q0 + qd0 * dt, q1 + qd1 * dt, q2 + qd2 * dt
    cs[C_QD0], cs[C_QD1], cs[C_QD2] = qd0, qd1, qd2
    # chassis pose along the path
    cs[C_S] += vx_m * dt
    cs[C_ELEV] += sin_g * vx_m * dt
    cs[C_PSI] += r_m * dt
    cs[C_Y] += vy_m * dt
    cs[C_VX], cs[C_VY], cs[C_R] = vx_new, vy_new, r_new
    cs[C_AX], cs[C_AY] = ax_body, fy / m
    cs[C_T] += dt


@kernel("void(int64, float64, float64[:], int64[:], float64[:], float64[:, :], float64[:, :], "
        + _TERRAIN_SIG + ", " + _DL_SIG + ")")
def advance(n_steps: int, dt: float, cs: F64, cnt: I64, pp: F64, pw: F64, ws: F64,
            flat: F64, track: I64, starts: F64, surf: F64, grade_d: F64, grade_v: F64,
            dw: F64, ds: F64, dk: I64, axles: I64, aw: F64) -> None:
    """``n_steps`` plant steps of ``dt`` s: driveline torque, plant step, driveline books;
    the terrain is looked up every TERRAIN_EVERY steps (and whenever ``dt`` changes)."""
    for _ in range(n_steps):
        if cnt[K_SLOW] >= TERRAIN_EVERY or dt != cs[C_DT]:
            cs[C_DT] = dt
            _sample_terrain(dt, cs, pp, pw, ws, flat, track, starts, surf, grade_d, grade_v)
            cnt[K_SLOW] = 0
        cnt[K_SLOW] += 1
        driveline_torque(dt, ws[S_OM], dw, ds, dk, axles, aw, ws[S_TQ])
        _plant_step(dt, cs, pp, pw, ws)
        driveline_book(dt, ws[S_OM_MID], dw, ds, dk, axles, aw)
        cnt[K_STEPS] += 1
