"""Benchmark of the torque allocators (issue 3 §6).

Per wheel count (4, 8, 16, 32), one varying drive trace of N cycles (default 10 000): speed
0.5 → 22 m/s and back, demand between 5 % and 110 % of what the wheels can give, surfaces
changing under individual wheels (dry / wet / gravel / snow / ice patches), loads fluctuating
with the road, rolling radii spread ±1 % (tyre wear).  The optimal allocator runs warm-started
cycle after cycle, as on the vehicle; the baselines run after it (``--interleaved``: between
its cycles, so their work evicts the optimal allocator's data from the caches as other stages
of a control cycle would).  Printed:

- time per allocation around ``allocate()``, so including all the Python around the solver:
  wall clock p50, p99, max, and CPU time of the process (``time.process_time``) p50, p99,
  max, which is what to compare on a shared machine (a descheduled process adds wall time,
  not CPU time); and OSQP's own solve+update time (median);
- the loss gap to the exact reference optimum (test/test_alloc_reference.py) on every
  ``--ref-every``-th cycle with a feasible demand: median and max;
- the savings of the optimum against each baseline (median and max % of the baseline's loss,
  on cycles where both deliver the demand), and how often a baseline cannot deliver the
  demand where the optimum can.

``--yaw`` demands a yaw moment every cycle (M_z = 0.25 F_req · 1 m · sin(2π t / 4 s), more than
the wheels can give together with the force on some cycles); the loss gap is then taken to a
reference with both equalities exact (:func:`reference_with_yaw`), on cycles the allocator
solves ``optimal`` cold.

Run: ``.venv/bin/python bench/bench_allocation.py`` (``--quick`` for a short run).
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
from test_alloc_reference import (
    Batch,
    loss_w,
    reference_optimum,
    reference_with_yaw,
    upper_slip,
)

from wheel_power_manager.allocation import STRATEGIES, make_allocator
from wheel_power_manager.core import tire
from wheel_power_manager.core.types import AllocationProblem, AllocationStatus

# (friction, B, C, E): dry asphalt, wet asphalt, gravel, snow, ice (config/terrains.yaml)
SURFACES = np.array([(1.0, 10.0, 1.9, 0.97), (0.82, 12.0, 2.3, 1.0), (0.6, 6.0, 1.6, 0.7),
                     (0.3, 5.0, 2.0, 1.0), (0.1, 4.0, 2.0, 1.0)])
BASELINES = tuple(s for s in STRATEGIES if s != "optimal")
_ADMM = re.compile(r"(\d+) OSQP iterations")


@dataclass
class Trace:
    """Per-cycle inputs, arrays (cycles, wheels) unless 1-D."""

    speed: np.ndarray
    demand_frac: np.ndarray
    load: np.ndarray
    surf: np.ndarray  # (cycles, wheels, 4)
    radius: np.ndarray  # (wheels,)
    eta_pos: np.ndarray
    eta_neg: np.ndarray
    max_torque: np.ndarray
    max_power: np.ndarray


def make_trace(n_wheels: int, cycles: int, seed: int) -> Trace:
    rng = np.random.default_rng(seed)
    t = np.arange(cycles) * 0.01
    phase = np.linspace(0.0, 1.0, cycles)
    speed = 0.5 + 21.5 * np.sin(np.pi * phase) ** 2
    demand = 0.45 + 0.35 * np.sin(2 * np.pi * t / 7.0) + 0.3 * np.sin(2 * np.pi * t / 1.3)
    demand = np.clip(demand + 0.05 * rng.standard_normal(cycles).cumsum() / np.sqrt(cycles),
                     0.05, 1.1)
    axle = np.arange(n_wheels) // 2
    static = 30e3 - 8e3 * axle / max(1, n_wheels // 2 - 1)
    rough = 0.08 * np.sin(2 * np.pi * (t[:, None] * 1.7 + rng.random(n_wheels)[None, :]))
    load = static[None, :] * (1.0 + rough + 0.02 * rng.standard_normal((cycles, n_wheels)))
    # Surface patches: each wheel changes surface at random moments (a few per trace).
    idx = np.zeros((cycles, n_wheels), dtype=int)
    for w in range(n_wheels):
        cuts = np.sort(rng.integers(0, cycles, size=6))
        kinds = rng.choice(len(SURFACES), size=7, p=[0.45, 0.2, 0.15, 0.12, 0.08])
        for j, start in enumerate(np.r_[0, cuts]):
            idx[start:, w] = kinds[j]
    radius = 0.6 * (1.0 + 0.01 * rng.uniform(-1.0, 1.0, n_wheels))
    return Trace(speed=speed, demand_frac=demand, load=load, surf=SURFACES[idx],
                 radius=radius, eta_pos=rng.uniform(0.93, 0.97, n_wheels),
                 eta_neg=rng.uniform(0.90, 0.95, n_wheels), max_torque=np.full(n_wheels, 12e3),
                 max_power=np.full(n_wheels, 1.6e5))


def batch_of(tr: Trace, rows: np.ndarray) -> Batch:
    n = tr.load.shape[1]
    k = rows.shape[0]

    def rep(a: np.ndarray) -> np.ndarray:
        return np.broadcast_to(a, (k, n)).copy()

    s = tr.surf[rows]
    return Batch(load=tr.load[rows], mu=s[..., 0], b=s[..., 1], c=s[..., 2], e=s[..., 3],
                 radius=rep(tr.radius), eta=rep(tr.eta_pos), max_torque=rep(tr.max_torque),
                 max_power=rep(tr.max_power), speed=tr.speed[rows], mask=np.ones((k, n), bool))


def capacity(bt: Batch) -> np.ndarray:
    s_hi = upper_slip(bt)
    return np.asarray(tire.force_n(s_hi, bt.load, bt.mu, bt.b, bt.c, bt.e).sum(axis=1))


def yaw_demand(tr: Trace, k: int, demand: float) -> float:
    """M_z of cycle k for ``--yaw``: a quarter of the force times 1 m, swept in sign."""
    return 0.25 * demand * float(np.sin(2.0 * np.pi * 0.01 * k / 4.0))


def problem_at(tr: Trace, k: int, demand: float, prev: np.ndarray | None,
               yaw: bool = False) -> AllocationProblem:
    s = tr.surf[k]
    n = tr.load.shape[1]
    return AllocationProblem(
        speed_mps=float(tr.speed[k]), required_force_n=demand, normal_load_n=tr.load[k],
        friction=s[:, 0], tire_b=s[:, 1], tire_c=s[:, 2], tire_e=s[:, 3],
        rolling_radius_m=tr.radius, efficiency_positive=tr.eta_pos,
        efficiency_negative=tr.eta_neg, max_torque_nm=tr.max_torque,
        min_torque_nm=-tr.max_torque, max_power_w=tr.max_power,
        y_m=np.tile([1.0, -1.0], n // 2),
        yaw_moment_nm=yaw_demand(tr, k, demand) if yaw else None,
        previous_torque_nm=prev, max_torque_step_nm=None if prev is None else
        np.full(n, 4e3))


def run(n_wheels: int, cycles: int, ref_every: int, seed: int,
        interleaved: bool = False, yaw: bool = False) -> dict[str, object]:
    tr = make_trace(n_wheels, cycles, seed)
    all_rows = np.arange(cycles)
    cap = capacity(batch_of(tr, all_rows))
    demand = tr.demand_frac * cap
    opt = make_allocator("optimal", n_wheels)
    bases = {b: make_allocator(b, n_wheels) for b in BASELINES}
    wall = np.empty(cycles)
    cpu = np.empty(cycles)
    osqp_us = np.empty(cycles)
    loss_opt = np.empty(cycles)
    force_opt = np.empty((cycles, n_wheels))
    status_opt = []
    admm = np.empty(cycles)
    loss_base = {b: np.empty(cycles) for b in BASELINES}
    ok_base = {b: np.empty(cycles, bool) for b in BASELINES}
    def run_baselines(k: int) -> None:
        # Baselines see the same problem without the rate limit (they keep no history).
        free = problem_at(tr, k, float(demand[k]), None, yaw)
        for b, alloc in bases.items():
            rb = alloc.allocate(free)
            loss_base[b][k] = rb.total_loss_w
            ok_base[b][k] = rb.status is not AllocationStatus.SATURATED

    prev: np.ndarray | None = None
    for k in range(cycles):
        prob = problem_at(tr, k, float(demand[k]), prev, yaw)
        c0 = time.process_time()
        t0 = time.perf_counter()
        res = opt.allocate(prob)
        wall[k] = time.perf_counter() - t0
        cpu[k] = time.process_time() - c0
        osqp_us[k] = res.solve_time_us
        hit = _ADMM.search(res.message)
        admm[k] = float(hit.group(1)) if hit else np.nan
        loss_opt[k] = res.total_loss_w
        force_opt[k] = res.force_n
        status_opt.append(res.status)
        prev = res.torque_nm
        if interleaved:
            run_baselines(k)

    if not interleaved:
        for k in range(cycles):
            run_baselines(k)
    st = np.array([s.value for s in status_opt])
    delivered = st == "optimal"
    # Loss gap on a subsample of feasible cycles.  The rate limit may hold the optimum off
    # the unconstrained reference, so compare on cycles where no wheel sat on a rate bound:
    # re-solve those cycles without a rate limit, cold, for a clean comparison.
    rows = np.arange(0, cycles, ref_every)
    rows = rows[tr.demand_frac[rows] < 0.99]
    gap = np.array([])
    if rows.size:
        probe = make_allocator("optimal", n_wheels)
        f_alloc = np.empty((rows.size, n_wheels))
        solved = np.empty(rows.size, bool)
        for i, k in enumerate(rows):
            probe.reset()
            r = probe.allocate(problem_at(tr, int(k), float(demand[k]), None, yaw))
            f_alloc[i] = r.force_n
            solved[i] = r.status is AllocationStatus.OPTIMAL
        if yaw:
            # A yaw demand the wheels cannot meet with the force has no exact reference.
            rows, f_alloc = rows[solved], f_alloc[solved]
            bt = batch_of(tr, rows)
            mz = np.array([yaw_demand(tr, int(k), float(demand[k])) for k in rows])
            f_ref = reference_with_yaw(bt, demand[rows], np.tile([1.0, -1.0], n_wheels // 2),
                                       mz)
        else:
            bt = batch_of(tr, rows)
            f_ref, _ = reference_optimum(bt, demand[rows])
        l_ref = loss_w(f_ref, bt)
        gap = (loss_w(f_alloc, bt) - l_ref) / l_ref
    savings = {}
    for b in BASELINES:
        both = delivered & ok_base[b] & (loss_base[b] > 0.0)
        sv = 100.0 * (loss_base[b][both] - loss_opt[both]) / loss_base[b][both]
        savings[b] = (float(np.median(sv)) if sv.size else float("nan"),
                      float(np.max(sv)) if sv.size else float("nan"),
                      int(np.sum(delivered & ~ok_base[b])))
    return {"wall_us": wall * 1e6, "cpu_us": cpu * 1e6, "osqp_us": osqp_us, "admm": admm,
            "gap": gap, "savings": savings,
            "n_optimal": int(delivered.sum()), "n_saturated": int(np.sum(st == "saturated")),
            "n_fallback": int(np.sum(st == "fallback")), "cycles": cycles}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="1 000 cycles, 4 and 8 wheels")
    parser.add_argument("--cycles", type=int, default=10_000)
    parser.add_argument("--ref-every", type=int, default=10,
                        help="compare with the reference optimum on every k-th cycle")
    parser.add_argument("--wheels", type=int, nargs="*", default=[4, 8, 16, 32])
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--interleaved", action="store_true",
                        help="run the baselines between the optimal allocator's cycles (as in "
                             "a pipeline, other work evicts its caches), not after them")
    parser.add_argument("--yaw", action="store_true",
                        help="demand a yaw moment every cycle (see the module docstring)")
    args = parser.parse_args(argv)
    cycles = 1000 if args.quick else args.cycles
    wheels = [4, 8] if args.quick and args.wheels == [4, 8, 16, 32] else args.wheels
    print(f"allocation benchmark: {cycles} cycles per wheel count, warm-started, "
          f"reference on every {args.ref_every}th feasible cycle"
          + ("; yaw moment demanded" if args.yaw else ""))
    print(f"{'wheels':>6} {'p50_us':>8} {'p99_us':>8} {'max_us':>8} {'cpu50':>6} {'cpu99':>6} "
          f"{'cpumax':>7} {'osqp50':>7} {'admm':>5} "
          f"{'gap_med':>9} {'gap_max':>9} {'opt/sat/fb':>14}  savings vs baseline "
          f"(median %, max %, cycles it cannot deliver)")
    for n in wheels:
        r = run(n, cycles, args.ref_every, args.seed, args.interleaved, args.yaw)
        w = r["wall_us"]
        c = r["cpu_us"]
        g = r["gap"]
        admm = r["admm"]
        assert isinstance(admm, np.ndarray)
        assert isinstance(w, np.ndarray) and isinstance(c, np.ndarray)
        assert isinstance(g, np.ndarray)
        sv = r["savings"]
        assert isinstance(sv, dict)
        sav = "  ".join(f"{b}: {m:.2f}/{x:.1f}/{c}" for b, (m, x, c) in sv.items())
        gm = f"{np.median(g):9.2e}" if g.size else f"{'-':>9}"
        gx = f"{np.max(g):9.2e}" if g.size else f"{'-':>9}"
        counts = f"{r['n_optimal']}/{r['n_saturated']}/{r['n_fallback']}"
        print(f"{n:>6} {np.percentile(w, 50):8.0f} {np.percentile(w, 99):8.0f} "
              f"{np.max(w):8.0f} {np.percentile(c, 50):6.0f} {np.percentile(c, 99):6.0f} "
              f"{np.max(c):7.0f} {np.median(r['osqp_us']):7.0f} {np.nanmean(admm):5.1f} {gm} {gx} {counts:>14}  {sav}",
              flush=True)
    print("times in µs around allocate(): p50/p99/max wall clock (noisy on a shared machine), "
          "cpu50/cpu99/cpumax process CPU time; osqp50 = OSQP's own update+solve time, median; "
          "admm = ADMM iterations per cycle, mean")
    return 0


if __name__ == "__main__":
    sys.exit(main())
