"""An independent reference optimum for the allocation tests, and checks of the reference.

For the separable convex problem without a yaw constraint (positive demand, so no wheel
brakes at the optimum) the KKT conditions are: every wheel not on a bound has the same
marginal loss dℓ_i/dF = λ.  The reference finds λ by bisection and, for each λ, each wheel's
force by a bisection on its slip (the marginal loss is explicit in the slip: F(s) is the Magic
Formula, ds/dF = 1/F'(s)), all vectorised over a batch of problems.  It uses only the core
tyre functions, not the allocator's loss model.  With a yaw moment demanded as well
(:func:`reference_with_yaw`) the common marginal loss becomes λ_F + y_i λ_M, found by a
bisection on λ_M around the one on λ_F.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from wheel_power_manager.core import tire
from wheel_power_manager.core.types import AllocationProblem

PEAK_MARGIN = 0.005  # the allocator's default: the reference uses the same feasible set
_BISECT_SLIP = 45  # bracket 0.3 → 1e-14 in slip
_BISECT_LAMBDA = 40  # bracket ~1 → 1e-12 in the marginal loss, then interpolated

SURFACES = (  # (friction, B, C, E) from config/terrains.yaml
    (1.0, 10.0, 1.9, 0.97), (0.82, 12.0, 2.3, 1.0), (0.9, 10.0, 1.9, 0.97),
    (0.6, 6.0, 1.6, 0.7), (0.3, 5.0, 2.0, 1.0), (0.1, 4.0, 2.0, 1.0),
    (0.45, 4.0, 1.5, 0.3), (0.35, 5.0, 1.5, 0.5),
)


@dataclass
class Batch:
    """A batch of problems padded to the same wheel count (padding wheels have zero
    bounds).  Arrays are (n_problems, n_wheels); speed (n_problems,)."""

    load: np.ndarray
    mu: np.ndarray
    b: np.ndarray
    c: np.ndarray
    e: np.ndarray
    radius: np.ndarray
    eta: np.ndarray
    max_torque: np.ndarray
    max_power: np.ndarray
    speed: np.ndarray
    mask: np.ndarray


def _force(s: np.ndarray, bt: Batch) -> np.ndarray:
    return tire.force_n(s, bt.load, bt.mu, bt.b, bt.c, bt.e)


def marginal_loss(s: np.ndarray, bt: Batch) -> np.ndarray:
    """dℓ/dF per unit speed at slip s (driving branch): ℓ = F/(η(1−s)) − F."""
    f = _force(s, bt)
    dfds = tire.dforce_dslip(s, bt.load, bt.mu, bt.b, bt.c, bt.e)
    u = 1.0 / (1.0 - s)
    return (u + f * u * u / np.maximum(dfds, 1e-300)) / bt.eta - 1.0


def loss_w(force: np.ndarray, bt: Batch) -> np.ndarray:
    """Σ_i loss in W for drive forces (n_problems,)."""
    s = tire.slip_from_force(force, bt.load, bt.mu, bt.b, bt.c, bt.e)
    per = force * bt.speed[:, None] / (bt.eta * (1.0 - s)) - force * bt.speed[:, None]
    return np.sum(np.where(bt.mask, per, 0.0), axis=1)


def upper_slip(bt: Batch) -> np.ndarray:
    """The slip at each wheel's upper force bound: the smallest of the friction (with the
    margin), torque and power limits, the power limit solved on the slip since V_t moves."""
    s_pk = tire.peak_slip(bt.b.ravel(), bt.c.ravel(), bt.e.ravel()).reshape(bt.b.shape)
    lo = np.zeros_like(s_pk)
    hi = s_pk.copy()
    f_cap = np.minimum(bt.load * bt.mu * (1.0 - PEAK_MARGIN), bt.max_torque / bt.radius)
    v = bt.speed[:, None]
    for _ in range(_BISECT_SLIP):
        mid = 0.5 * (lo + hi)
        f = _force(mid, bt)
        over = (f > f_cap) | (f * v / (1.0 - mid) > bt.max_power)
        hi = np.where(over, mid, hi)
        lo = np.where(over, lo, mid)
    return np.where(bt.mask, lo, 0.0)


def reference_optimum(bt: Batch, demand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(forces, capacity): the minimum-loss split of ``demand`` (clipped to the capacity
    Σ F_max) for every problem of the batch."""
    s_hi = upper_slip(bt)
    f_hi = np.where(bt.mask, _force(s_hi, bt), 0.0)
    capacity = f_hi.sum(axis=1)
    target = np.minimum(demand, capacity)
    g0 = np.where(bt.mask, 1.0 / bt.eta - 1.0, np.inf)
    g_hi = np.where(bt.mask, marginal_loss(s_hi, bt), -np.inf)
    lam_lo = np.min(g0, axis=1)
    lam_hi = np.max(g_hi, axis=1) + 1e-9

    def forces_at(lam: np.ndarray) -> np.ndarray:
        lo = np.zeros_like(s_hi)
        hi = s_hi.copy()
        for _ in range(_BISECT_SLIP):
            mid = 0.5 * (lo + hi)
            above = marginal_loss(mid, bt) > lam[:, None]
            hi = np.where(above, mid, hi)
            lo = np.where(above, lo, mid)
        s = 0.5 * (lo + hi)
        f = _force(s, bt)
        f = np.where(lam[:, None] <= g0, 0.0, f)
        f = np.where(lam[:, None] >= g_hi, f_hi, f)
        return np.where(bt.mask, f, 0.0)

    for _ in range(_BISECT_LAMBDA):
        mid = 0.5 * (lam_lo + lam_hi)
        too_much = forces_at(mid).sum(axis=1) > target
        lam_hi = np.where(too_much, mid, lam_hi)
        lam_lo = np.where(too_much, lam_lo, mid)
    f_lo = forces_at(lam_lo)
    f_up = forces_at(lam_hi)
    # Between the two brackets the sum is linear enough: interpolate to hit the target.
    t_lo, t_up = f_lo.sum(axis=1), f_up.sum(axis=1)
    w = np.where(t_up > t_lo, (target - t_lo) / np.where(t_up > t_lo, t_up - t_lo, 1.0), 0.5)
    return f_lo + np.clip(w, 0.0, 1.0)[:, None] * (f_up - f_lo), capacity


def reference_with_yaw(bt: Batch, demand: np.ndarray, y: np.ndarray, mz: np.ndarray,
                       n_bisect: int = 40) -> np.ndarray:
    """The minimum-loss split with Σ F = demand and Σ y F = mz both exact (drive only, as
    :func:`reference_optimum`): every wheel off its bounds has the marginal loss
    λ_F + y_i λ_M.  Bisection on λ_M (Σ y F grows with it), inside it on λ_F, inside that on
    each wheel's slip; the innermost Σ F is interpolated between the λ_F brackets."""
    s_hi = upper_slip(bt)
    f_hi = np.where(bt.mask, _force(s_hi, bt), 0.0)
    g0 = np.where(bt.mask, 1.0 / bt.eta - 1.0, np.inf)
    g_hi = np.where(bt.mask, marginal_loss(s_hi, bt), -np.inf)
    span = float(np.max(g_hi) - np.min(g0)) + 1.0
    yy = y[None, :]

    def forces_at(lam: np.ndarray) -> np.ndarray:
        lo = np.zeros_like(s_hi)
        hi = s_hi.copy()
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            above = marginal_loss(mid, bt) > lam
            hi = np.where(above, mid, hi)
            lo = np.where(above, lo, mid)
        f = _force(0.5 * (lo + hi), bt)
        f = np.where(lam <= g0, 0.0, f)
        f = np.where(lam >= g_hi, f_hi, f)
        return np.where(bt.mask, f, 0.0)

    def split(lam_m: np.ndarray) -> np.ndarray:
        a_lo = np.full_like(lam_m, -span - np.max(np.abs(y)) * span)
        a_hi = -a_lo
        for _ in range(n_bisect):
            mid = 0.5 * (a_lo + a_hi)
            too_much = forces_at(mid[:, None] + yy * lam_m[:, None]).sum(axis=1) > demand
            a_hi = np.where(too_much, mid, a_hi)
            a_lo = np.where(too_much, a_lo, mid)
        f_lo = forces_at(a_lo[:, None] + yy * lam_m[:, None])
        f_up = forces_at(a_hi[:, None] + yy * lam_m[:, None])
        t_lo, t_up = f_lo.sum(axis=1), f_up.sum(axis=1)
        w = np.where(t_up > t_lo, (demand - t_lo) / np.where(t_up > t_lo, t_up - t_lo, 1.0),
                     0.5)
        return np.asarray(f_lo + np.clip(w, 0.0, 1.0)[:, None] * (f_up - f_lo))

    m_lo = np.full(demand.shape, -span)
    m_hi = np.full(demand.shape, span)
    for _ in range(n_bisect):
        mid = 0.5 * (m_lo + m_hi)
        too_much = (split(mid) * yy).sum(axis=1) > mz
        m_hi = np.where(too_much, mid, m_hi)
        m_lo = np.where(too_much, m_lo, mid)
    return split(0.5 * (m_lo + m_hi))


def random_batch(rng: np.random.Generator, n_problems: int, n_max: int = 32) -> Batch:
    """Random problems: 4–n_max wheels (even), mixed surfaces under different wheels,
    loads 3–45 kN, efficiencies 0.85–0.99, radii 0.3–0.65 m, speeds 0.5–30 m/s; torque and
    power limits that bind on some wheels and not on others."""
    n_wheels = rng.integers(2, n_max // 2 + 1, size=n_problems) * 2
    shape = (n_problems, n_max)
    mask = np.arange(n_max)[None, :] < n_wheels[:, None]
    surf = np.asarray(SURFACES)[rng.integers(0, len(SURFACES), size=shape)]
    load = rng.uniform(3e3, 45e3, size=shape)
    radius = rng.uniform(0.3, 0.65, size=shape)
    mu = surf[..., 0] * rng.uniform(0.8, 1.2, size=shape)
    max_torque = np.where(rng.random(shape) < 0.3, rng.uniform(0.3, 1.0, size=shape)
                          * mu * load * radius, 1e6)
    max_power = np.where(rng.random(shape) < 0.3, rng.uniform(2e4, 2e5, size=shape), 1e9)
    return Batch(load=load, mu=mu, b=surf[..., 1], c=surf[..., 2], e=surf[..., 3],
                 radius=radius, eta=rng.uniform(0.85, 0.99, size=shape),
                 max_torque=max_torque, max_power=max_power,
                 speed=rng.uniform(0.5, 30.0, size=n_problems), mask=mask)


def problem_of(bt: Batch, k: int, demand: float) -> AllocationProblem:
    """Problem k of the batch as an AllocationProblem (drive only: min torque 0)."""
    m = bt.mask[k]
    n = int(m.sum())

    def row(a: np.ndarray) -> np.ndarray:
        return np.asarray(a[k, :n], dtype=float)

    return AllocationProblem(
        speed_mps=float(bt.speed[k]), required_force_n=float(demand),
        normal_load_n=row(bt.load), friction=row(bt.mu), tire_b=row(bt.b),
        tire_c=row(bt.c), tire_e=row(bt.e), rolling_radius_m=row(bt.radius),
        efficiency_positive=row(bt.eta), efficiency_negative=row(bt.eta),
        max_torque_nm=row(bt.max_torque), min_torque_nm=np.zeros(n),
        max_power_w=row(bt.max_power),
        y_m=np.tile([1.0, -1.0], n // 2), yaw_moment_nm=None)


# ------------------------------------------------------------------ checks of the reference
def test_reference_meets_demand_and_bounds() -> None:
    rng = np.random.default_rng(7)
    bt = random_batch(rng, 50)
    s_hi = upper_slip(bt)
    f_hi = np.where(bt.mask, _force(s_hi, bt), 0.0)
    demand = rng.uniform(0.01, 0.99, size=50) * f_hi.sum(axis=1)
    f, cap = reference_optimum(bt, demand)
    np.testing.assert_allclose(f.sum(axis=1), demand, rtol=1e-6)
    assert np.all(f >= 0.0) and np.all(f <= f_hi * (1 + 1e-9) + 1e-9)
    np.testing.assert_allclose(cap, f_hi.sum(axis=1))


def test_reference_beats_a_general_nlp_solver() -> None:
    """scipy SLSQP from several starts never finds a lower loss than the reference."""
    rng = np.random.default_rng(11)
    bt = random_batch(rng, 6, n_max=6)
    s_hi = upper_slip(bt)
    f_hi = np.where(bt.mask, _force(s_hi, bt), 0.0)
    demand = 0.6 * f_hi.sum(axis=1)
    f_ref, _ = reference_optimum(bt, demand)
    loss_ref = loss_w(f_ref, bt)
    for k in range(6):
        n = int(bt.mask[k].sum())
        sub = Batch(*(getattr(bt, name)[k:k + 1, :n] if name != "speed" else bt.speed[k:k + 1]
                      for name in Batch.__dataclass_fields__))
        scale = float(np.max(f_hi[k, :n]))

        def fun(x: np.ndarray, sub: Batch = sub, scale: float = scale) -> float:
            return float(loss_w(x[None, :] * scale, sub)[0])

        best = np.inf
        for start in range(3):
            x0 = rng.dirichlet(np.ones(n)) * demand[k] / scale
            if start == 0:
                x0 = np.full(n, demand[k] / n / scale)
            res = minimize(fun, np.minimum(x0, f_hi[k, :n] / scale), method="SLSQP",
                           bounds=[(0.0, f_hi[k, i] / scale) for i in range(n)],
                           constraints=[{"type": "eq", "fun": lambda x, k=k: float(
                               np.sum(x) - demand[k] / scale)}],
                           options={"ftol": 1e-12, "maxiter": 500})
            if res.success and abs(np.sum(res.x) * scale - demand[k]) < 1e-3 * demand[k]:
                best = min(best, fun(res.x))
        assert loss_ref[k] <= best * (1 + 1e-6) + 1e-6


def test_reference_with_yaw_meets_both_rows_and_beats_slsqp() -> None:
    """The yaw reference meets Σ F and Σ y F, and scipy SLSQP with both equalities never
    finds a lower loss."""
    rng = np.random.default_rng(13)
    bt = random_batch(rng, 10, n_max=8)
    s_hi = upper_slip(bt)
    f_hi = np.where(bt.mask, _force(s_hi, bt), 0.0)
    y = np.tile([1.0, -1.0], 4)
    demand = 0.5 * f_hi.sum(axis=1)
    mz = 0.1 * demand * rng.uniform(-1.0, 1.0, 10)
    f_ref = reference_with_yaw(bt, demand, y, mz)
    ym = np.where(bt.mask, y[None, :], 0.0)
    np.testing.assert_allclose(f_ref.sum(axis=1), demand, rtol=1e-7)
    assert np.all(f_ref >= 0.0) and np.all(f_ref <= f_hi * (1 + 1e-9) + 1e-9)
    loss_ref = loss_w(f_ref, bt)
    checked = 0
    for k in range(10):
        n = int(bt.mask[k].sum())
        sub = Batch(*(getattr(bt, name)[k:k + 1, :n] if name != "speed" else bt.speed[k:k + 1]
                      for name in Batch.__dataclass_fields__))
        scale = float(np.max(f_hi[k, :n]))

        def fun(x: np.ndarray, sub: Batch = sub, scale: float = scale) -> float:
            return float(loss_w(x[None, :] * scale, sub)[0])

        cons = [{"type": "eq", "fun": lambda x, k=k: float(np.sum(x) - demand[k] / scale)},
                {"type": "eq", "fun": lambda x, k=k, n=n: float(
                    np.dot(y[:n], x) - mz[k] / scale)}]
        res = minimize(fun, np.minimum(np.full(n, demand[k] / n / scale), f_hi[k, :n] / scale),
                       method="SLSQP", bounds=[(0.0, f_hi[k, i] / scale) for i in range(n)],
                       constraints=cons, options={"ftol": 1e-12, "maxiter": 500})
        # A yaw moment the wheels cannot give with the force has no exact reference.
        if res.success and abs(np.dot(y[:n], res.x) * scale - mz[k]) < 1e-6 * demand[k]:
            checked += 1
            assert abs(np.dot(ym[k], f_ref[k]) - mz[k]) < 1e-6 * demand[k]
            assert loss_ref[k] <= fun(res.x) * (1 + 1e-6) + 1e-6
    assert checked >= 3  # SLSQP often stops early on this problem; the rest are judged
