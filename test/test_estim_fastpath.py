"""The estimator's compiled per-wheel kernels against the vectorised numpy equations they
replaced (kept here as the oracles), on random inputs including NaN, unknown torques and
wheels off the rolling line.

Tolerances: every elementwise operation keeps its order, so the per-wheel values agree to
the last few ulps (libm's transcendentals against numpy's, sums summed in another order);
1e-12 relative plus a tiny absolute term covers that.
"""

from __future__ import annotations

import numpy as np

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.estimation import EstimatorSettings
from wheel_power_manager.estimation import cycle as cy
from wheel_power_manager.estimation.friction import FrictionEstimator
from wheel_power_manager.estimation.gating import WheelGate
from wheel_power_manager.estimation.loads import LOADS
from wheel_power_manager.estimation.wheels import RadiusCalibration, WheelRateBank

VEH = load_vehicle("man_10t_8x8")
SURF = load_surfaces()["dry_asphalt"]


def _close(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True)


# ----------------------------------------------------------------------------- oracles
def oracle_model_slip(fe: FrictionEstimator, warm: np.ndarray, force_n: np.ndarray,
                      loads: np.ndarray, force_var: np.ndarray, rel_std: float,
                      abs_std: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vectorised model_slip (2n lanes) the kernel replaced."""
    n = force_n.shape[0]
    b2, c2, e2 = (np.concatenate((a, a)) for a in (fe.b, fe.c, fe.e))
    fa = np.abs(force_n)
    cap2 = np.concatenate((fe.mu, fe.mu_low)) * np.concatenate((loads, loads))
    fa2 = np.concatenate((fa, fa))
    ratio = np.minimum(fa2 / np.maximum(cap2, 1.0), 1.0 - 1e-6)
    ang = np.arcsin(ratio) / c2
    target = np.tan(ang)
    x = np.maximum(warm, target)
    for _ in range(3):
        x = np.maximum(x - ((1.0 - e2) * x + e2 * np.arctan(x) - target)
                       / ((1.0 - e2) + e2 / (1.0 + x * x)), target)
    slip2 = x / b2
    slip_abs, cap, xs = slip2[:n], cap2[:n], x[:n]
    slope = (cap * np.sqrt(1.0 - ratio[:n] ** 2) * fe.c * np.cos(ang[:n]) ** 2
             * (1.0 - fe.e + fe.e / (1.0 + xs * xs)) * fe.b)
    slope = np.maximum(slope, 1e-3 * np.maximum(cap, 1.0))
    dmu = 0.5 * (slip2[n:] - slip_abs)
    var = (force_var / (slope * slope) + dmu * dmu + (rel_std * slip_abs) ** 2
           + abs_std ** 2)
    beyond = fa >= (1.0 - 1e-6) * cap2[n:]
    var = np.where(beyond, np.maximum(var, fe.peak_slip ** 2), var)
    return np.copysign(slip_abs, force_n), var, x


def oracle_forces(torque: np.ndarray, radius: np.ndarray, inertia: np.ndarray,
                  omega_dot: np.ndarray, p22: np.ndarray, a: float, a_var: float, vx: float,
                  gs: float, loads: np.ndarray, rr_coef: np.ndarray, driven: np.ndarray,
                  noise: float, mass: float, drag: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vectorised ``_forces`` and rolling resistance the kernel replaced."""
    known = np.isfinite(torque)
    rolling = a / radius
    with np.errstate(invalid="ignore"):
        own = np.abs(omega_dot - rolling) > 3.0 * np.sqrt(p22) + 2.0
    wdot = np.where(own, omega_dot, rolling)
    wdot_var = np.where(own, p22, a_var / (radius * radius))
    f = (torque - inertia * wdot) / radius
    var = (noise / radius) ** 2 + (inertia / radius) ** 2 * wdot_var
    rr = rr_coef * loads * min(max(vx / 0.5, -1.0), 1.0)
    if known.all():
        return f, var, rr
    f = np.where(known, f, 0.0)
    unknown = ~known
    total = mass * (a + gs) + float(rr.sum()) + drag * vx * abs(vx)
    rest = total - float(f.sum())
    share = unknown & driven
    if not share.any():
        share = unknown
    w = np.where(share, loads, 0.0)
    wsum = float(w.sum())
    part = rest * w / wsum if wsum > 0 else np.zeros_like(f)
    f = np.where(unknown, part + rr * ~share, f)
    var = np.where(unknown, (0.5 * part) ** 2 + 100.0, var)
    return f, var, rr


def oracle_friction_update(fe: FrictionEstimator, slip: np.ndarray, slip_var: np.ndarray,
                           force: np.ndarray, force_var: np.ndarray, load: np.ndarray,
                           load_var: np.ndarray, usable: np.ndarray, s: EstimatorSettings
                           ) -> tuple[np.ndarray, np.ndarray]:
    mu, var = fe.mu.copy(), fe.var.copy()
    excite = usable & (np.abs(slip) >= s.friction_excite_slip_fraction * fe.peak_slip)
    excite &= np.sign(slip) == np.sign(force)
    x = fe.b * slip
    phi = x - fe.e * (x - np.arctan(x))
    g = np.sin(fe.c * np.arctan(phi))
    h = load * g
    dg = (np.cos(fe.c * np.arctan(phi)) * fe.c / (1.0 + phi * phi)
          * (1.0 - fe.e + fe.e / (1.0 + x * x)) * fe.b)
    r = force_var + (mu * load * dg) ** 2 * slip_var + (mu * g) ** 2 * load_var
    m = excite & (np.abs(h) > 1e-6)
    pv = var[m]
    k = pv * h[m] / (h[m] * h[m] * pv + r[m])
    mu[m] = np.clip(mu[m] + k * (force[m] - h[m] * mu[m]), s.friction_min, s.friction_max)
    var[m] = np.maximum((1.0 - k * h[m]) * pv, 1e-8)
    return mu, var


# ----------------------------------------------------------------------------- tests
def test_model_slip_kernel_equals_the_vectorised_form() -> None:
    rng = np.random.default_rng(1)
    s = EstimatorSettings()
    fe = FrictionEstimator(uniform_terrain(SURF, 8), s)
    for _ in range(300):
        fe.mu[:] = rng.uniform(0.2, 1.2, 8)
        fe.var[:] = rng.uniform(1e-4, 0.05, 8)
        fe.predict(0.0)  # μ − 2σ
        loads = rng.uniform(0.0, 3e4, 8)
        force = rng.uniform(-1.1, 1.1, 8) * fe.mu * loads
        force[rng.random(8) < 0.05] = np.nan
        fvar = rng.uniform(0.0, 1e4, 8)
        warm = np.concatenate((fe.m[3], fe.m[4])).copy()
        e_slip, e_var, e_x = oracle_model_slip(fe, warm, force, loads, fvar, 0.15, 0.001)
        slip, var = fe.model_slip(force, loads, fvar, 0.15)
        _close(slip, e_slip)
        _close(var, e_var)
        _close(np.concatenate((fe.m[3], fe.m[4])), e_x)


def test_forces_kernel_equals_the_vectorised_form() -> None:
    rng = np.random.default_rng(4)
    s = EstimatorSettings()
    par = cy.parameters(s, VEH)
    rr_coef = np.full(8, 0.012)
    cst = cy.constants(VEH, rr_coef)
    own_seen = unknown_seen = 0
    for _ in range(400):
        bank = WheelRateBank(8, 0.02, 2e4)
        rad = RadiusCalibration(VEH, s)
        rad.m[2] = rng.uniform(0.4, 0.6, 8)
        wk = np.zeros((cy.N_WORK, 8))
        loads = np.zeros((7, 8))
        loads[LOADS] = rng.uniform(0.0, 3e4, 8)
        a, a_var = float(rng.uniform(-3, 3)), float(rng.uniform(0, 0.1))
        vx, gs = float(rng.uniform(-1, 20)), float(rng.uniform(-1, 1))
        bank.p22[:] = rng.uniform(0.0, 4.0, 8)
        bank.omega_dot[:] = a / rad.m[2] + rng.normal(0.0, 2.0, 8)
        torque = rng.uniform(-3e3, 3e3, 8)
        torque[rng.random(8) < 0.3 * rng.random()] = np.nan
        wk[cy.W_TORQUE] = torque
        wk[cy.W_KNOWN] = np.isfinite(torque)
        cy._forces(par, cst, wk, bank.m, rad.m, loads, a, a_var, vx, gs,
                   float(np.isfinite(torque).sum()))
        e_f, e_var, e_rr = oracle_forces(torque, rad.m[2], cst[cy.C_INERTIA], bank.omega_dot,
                                         bank.p22, a, a_var, vx, gs, loads[LOADS], rr_coef,
                                         VEH.driven, s.torque_noise_nm, VEH.mass_kg,
                                         par[cy.P_DRAG])
        np.testing.assert_allclose(wk[cy.W_FORCE], e_f, rtol=1e-12, atol=1e-9)
        _close(wk[cy.W_FVAR], e_var)
        _close(wk[cy.W_RR], e_rr)
        own_seen += int(np.any(np.abs(bank.omega_dot - a / rad.m[2])
                               > 3.0 * np.sqrt(bank.p22) + 2.0))
        unknown_seen += int(not np.isfinite(torque).all())
    assert own_seen > 50 and unknown_seen > 50  # both branches exercised


def test_friction_update_kernel_equals_the_vectorised_form() -> None:
    rng = np.random.default_rng(5)
    s = EstimatorSettings()
    fe = FrictionEstimator(uniform_terrain(SURF, 8), s)
    updated = 0
    for _ in range(300):
        slip = rng.uniform(-0.3, 0.3, 8)
        slip[rng.random(8) < 0.05] = np.nan
        force = np.sign(rng.uniform(-0.2, 1.0, 8)) * rng.uniform(0, 2e4, 8)
        load = rng.uniform(0, 3e4, 8)
        fvar, lvar, svar = (rng.uniform(0, 1e4, 8), rng.uniform(0, 1e5, 8),
                            rng.uniform(0, 1e-3, 8))
        usable = rng.random(8) < 0.8
        e_mu, e_var = oracle_friction_update(fe, slip, svar, force, fvar, load, lvar, usable,
                                             s)
        before = fe.mu.copy()
        fe.update(slip, svar, force, fvar, load, lvar, usable)
        _close(fe.mu, e_mu)
        _close(fe.var, e_var)
        _close(fe.mu_low, np.maximum(fe.mu - 2.0 * np.sqrt(fe.var), s.friction_min))
        updated += int(np.count_nonzero(fe.mu != before))
    assert updated > 100


def test_utilisation_kernel_equals_the_vectorised_form() -> None:
    rng = np.random.default_rng(6)
    fe = FrictionEstimator(uniform_terrain(SURF, 8), EstimatorSettings())
    for _ in range(100):
        force = rng.uniform(-3e4, 3e4, 8)
        force[rng.random(8) < 0.1] = np.nan
        load = rng.uniform(-10.0, 3e4, 8)
        load[rng.random(8) < 0.2] = 0.5
        for pess in (False, True):
            cap = (fe.mu_low if pess else fe.mu) * load
            with np.errstate(invalid="ignore"):
                want = np.minimum(np.where(cap > 1.0, np.abs(force) / np.maximum(cap, 1.0),
                                           0.0), 10.0)
            _close(fe.utilisation(force, load, pess), want)


def test_slip_in_finish_by_hand() -> None:
    """s = (ω r − V)/max(|ω r|, floor), clipped to [−1, 1]; the standstill floor."""
    s = EstimatorSettings(slip_speed_floor_mps=0.5)
    est_par = cy.parameters(s, VEH)
    fe = FrictionEstimator(uniform_terrain(SURF, 8), s)
    rad = RadiusCalibration(VEH, s)
    rad.m[2] = 0.5
    bank = WheelRateBank(8, 0.02, 2e4)
    bank.m[5] = 1.0
    gate = WheelGate(VEH.wheel_names, s)
    gate.m[0] = 1.0
    wk = np.zeros((cy.N_WORK, 8))
    wk[cy.W_FACTOR] = 1.0
    loads = np.zeros((7, 8))
    sc = np.zeros(cy.N_SCALARS)
    bank.omega[:] = np.array([10.0, 11.0, 9.0, 0.0, 100.0, 0.02, 20.0, 20.0]) / 0.5
    cy.finish(est_par, wk, sc, bank.m, rad.m, fe.m, loads, gate.m, 10.0, 0.0, False)
    want = [0.0, 1 - 10 / 11, 1 - 10 / 9, -1.0, 0.9, -1.0, 0.5, 0.5]
    np.testing.assert_allclose(wk[cy.W_SLIP], want, rtol=1e-12)
    cy.finish(est_par, wk, sc, bank.m, rad.m, fe.m, loads, gate.m, 0.0, 0.0, False)
    assert wk[cy.W_SLIP][5] == 0.02 / 0.5  # below the floor: finite and small
    assert sc[cy.S_VALID] == 8


def test_contact_factor_kernel_equals_the_vectorised_form() -> None:
    from wheel_power_manager.estimation.wheels import ContactGeometry, pivot_x_m

    rng = np.random.default_rng(7)
    g = ContactGeometry(VEH)
    y = VEH.wheel_y_m
    dx = VEH.wheel_x_m - pivot_x_m(VEH)
    steered = np.repeat([a.steered for a in VEH.axles], 2)
    for _ in range(200):
        yaw, v = float(rng.normal(0.0, 0.5)), float(rng.uniform(-3.0, 30.0))
        got = g.factor(yaw, v)
        if abs(yaw) < 1e-6:
            assert np.array_equal(got, np.ones(8))
            continue
        vv = v if abs(v) > 0.5 else np.copysign(0.5, v)
        lon = 1.0 - (yaw / vv) * y
        lat = (yaw / vv) * dx
        out = np.where(steered, np.copysign(np.sqrt(lon * lon + lat * lat), lon), lon)
        _close(got, np.copysign(np.maximum(np.abs(out), 0.05), out))
