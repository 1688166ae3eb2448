"""The control cycle's compiled inverse dynamics (core.dynamics.cycle_traction, one
traction_kernel call) against the Python functions it replaces, alone and inside whole
pipelines: every output record equal bit for bit, with bad inputs (which must raise the
same errors), stale inputs and the e-stop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.dynamics import (
    TractionDemand,
    cycle_traction,
    rolling_resistance_sum_n,
    traction_from_rolling_sum,
    traction_kernel,
)
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import Demand, Estimate
from wheel_power_manager.diagnostics import Diagnostic
from wheel_power_manager.errors import InputError
from wheel_power_manager.pipeline import Pipeline, PipelineSettings

V = load_vehicle("man_10t_8x8")
TERRAIN = uniform_terrain(load_surfaces()["concrete"], V.n_wheels)
N = V.n_wheels


class PythonPathPipeline(Pipeline):
    """Every step on its Python path (_accept_estimate, _traction, the allocator's Python
    loop, SafetyGate.apply, CycleMonitor.evaluate): the record-for-record tests' reference."""

    _fast_paths = False


def _bits(a: object) -> bytes:
    return np.asarray(a, dtype=float).tobytes()


def test_traction_kernel_equals_the_python_functions() -> None:
    rng = np.random.default_rng(7)
    f = np.asarray(TERRAIN.rolling_resistance, dtype=float)
    for k in range(3000):
        loads = rng.uniform(0, 5e4, 8)
        loads[rng.random(8) < 0.1] = np.nan
        speed = float(rng.choice([0.0, 1e-4, -1e-3, 1e-3, -3.0, rng.uniform(-30, 30)]))
        accel = float(rng.choice([0.0, -1.0, rng.uniform(-3, 3)]))
        grade = float(rng.choice([0.0, rng.uniform(-0.6, 0.6), rng.uniform(-7, 7)]))
        yaw = float(rng.choice([0.0, rng.uniform(-2, 2)]))
        if k % 10 == 0:  # something not finite: the kernel declines, Python raises
            bad = int(rng.integers(0, 5))
            vals = [speed, accel, grade, yaw]
            if bad < 4:
                vals[bad] = float(rng.choice([np.nan, np.inf, -np.inf]))
                speed, accel, grade, yaw = vals
            else:
                loads[0] = 1e308
                speed, accel = 1e308, 1e308
        ok, terms = traction_kernel(f, loads, speed, accel, grade, yaw, V.mass_kg,
                                    V.rotating_mass_factor, V.air_density_kgpm3,
                                    V.drag_area_m2, V.yaw_inertia_kgm2)
        try:
            want = traction_from_rolling_sum(V, speed, accel,
                                             rolling_resistance_sum_n(f, loads),
                                             grade_rad=grade, yaw_accel_radps2=yaw)
        except InputError as exc:
            assert not ok
            with pytest.raises(InputError, match=str(exc).split("(")[0]):
                cycle_traction(V, f, loads, speed, accel, grade, yaw)
            continue
        assert ok
        assert _bits(terms) == _bits(dataclasses.astuple(want))
        got = cycle_traction(V, f, loads, speed, accel, grade, yaw)
        assert type(got) is TractionDemand and got == want
        assert _bits(dataclasses.astuple(got)) == _bits(dataclasses.astuple(want))


class PythonTractionPipeline(Pipeline):
    """The cycle with the inverse dynamics as it was: rolling_resistance_sum_n, then
    traction_from_rolling_sum in Python, records made by their own __init__; and every other
    step on its Python path too (no fused calls)."""

    _fast_paths = False

    def _traction(self, estimate: Estimate) -> TractionDemand:
        d = self._demand
        accel = d.accel_x_mps2 if d is not None else 0.0
        yaw_acc = d.yaw_accel_radps2 if d is not None else 0.0
        rolling = rolling_resistance_sum_n(self._f, estimate.normal_load_n)
        traction = traction_from_rolling_sum(self.vehicle, estimate.speed_mps, accel, rolling,
                                             grade_rad=estimate.grade_rad,
                                             yaw_accel_radps2=yaw_acc)
        if d is not None and d.force_n is not None:
            yaw = d.yaw_moment_nm if d.yaw_moment_nm is not None else 0.0
            traction = TractionDemand(
                total_force_n=d.force_n, inertia_force_n=d.force_n - traction.resistance_n,
                grade_force_n=traction.grade_force_n,
                rolling_resistance_n=traction.rolling_resistance_n,
                air_drag_n=traction.air_drag_n, yaw_moment_nm=yaw)
        return traction


def assert_same(a: object, b: object, where: str) -> None:
    if dataclasses.is_dataclass(b) and not isinstance(b, type):
        assert type(a) is type(b), where
        for f in dataclasses.fields(b):
            # diagnostic_parts: compared as the diagnostics they make; the solver's time is
            # a clock reading
            if not f.compare or f.name == "solve_time_us":
                continue
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and a.dtype == b.dtype, where
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), where
    elif isinstance(b, float):
        assert type(a) is float and _bits(a) == _bits(b), (where, a, b)
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def _untimed(diags: tuple[Diagnostic, ...]) -> list[tuple[object, ...]]:
    return [(d.name, d.level, d.message, tuple(v for v in d.values if v[0] != "solve_time_us"))
            for d in diags]


def random_demand(rng: np.random.Generator, t: float, max_force_n: float = 9e4
                  ) -> Demand | None:
    """The record-for-record tests' demand at ``t``: none (a stale demand), an acceleration
    with or without a yaw acceleration, a force with or without a yaw moment, or NaN."""
    demand: Demand | None = None
    r = rng.random()
    if r < 0.8:
        demand = Demand(t_s=t, accel_x_mps2=float(rng.uniform(-3, 3)),
                        yaw_accel_radps2=float(rng.choice([0.0, rng.uniform(-1, 1)])))
    if r < 0.2:
        demand = Demand(t_s=t, force_n=float(rng.uniform(-6e4, max_force_n)),
                        yaw_moment_nm=rng.choice([None, 0.0, float(rng.uniform(-1e4, 1e4))]))
    elif r < 0.23:
        demand = Demand(t_s=t, accel_x_mps2=math.nan)
    return demand


def disturb_gates(pipelines: tuple[Pipeline, ...], x: float, k: int) -> None:
    """The operator's actions the record-for-record tests apply to every pipeline alike in
    cycle ``k`` (``x``: a uniform draw): an e-stop toggled, new torque or power limits, new
    rates."""
    for p in pipelines:
        max_torque = np.asarray(p.vehicle.max_torque_nm)
        if x < 0.02:
            p.set_emergency_stop(bool(k % 2), "test")
        elif x < 0.03:
            p.gate.set_limits(-0.6 * max_torque, (0.5 + 0.01 * (k % 40)) * max_torque)
        elif x < 0.035:
            p.gate.set_power_limit(np.full(p.vehicle.n_wheels, 2e4 + 100.0 * k))
        elif x < 0.04:
            p.gate.set_rates(0.2 + 0.001 * k, 0.05)


def random_estimate(base: Estimate, rng: np.random.Generator) -> Estimate:
    n = V.n_wheels
    speed = float(rng.choice([0.0, rng.uniform(0.0, 20.0), rng.uniform(0.0, 20.0), np.nan]))
    est = dataclasses.replace(
        base, speed_mps=speed, grade_rad=float(rng.uniform(-0.1, 0.1)),
        slip=rng.uniform(-0.05, 0.2, n),
        normal_load_n=base.normal_load_n * rng.uniform(0.5, 1.5, n),
        friction_peak=rng.uniform(0.3, 1.0, n), wheel_valid=rng.random(n) < 0.95)
    if rng.random() < 0.05:
        loads = est.normal_load_n.copy()
        loads[int(rng.integers(0, n))] = np.nan
        est = dataclasses.replace(est, normal_load_n=loads)
    return est


@pytest.mark.parametrize("strategy", ["optimal", "equal_torque"])
def test_compiled_traction_equals_the_python_stages(strategy: str) -> None:
    rng = np.random.default_rng(21)
    cfg = PipelineSettings(strategy=strategy)
    fast, ref = Pipeline(V, TERRAIN, cfg), PythonTractionPipeline(V, TERRAIN, cfg)
    base = fast._prior
    t = 0.0
    counts = {"safe": 0, "stale": 0, "estop": 0, "raised": 0, "force": 0}
    for _ in range(600):
        t += float(rng.choice([0.01, 0.01, 0.01, 0.0, -0.01, 0.2, 1.0]))
        demand: Demand | None = None
        r = rng.random()
        if r < 0.85:
            demand = Demand(t_s=t, accel_x_mps2=float(rng.uniform(-2, 2)),
                            yaw_accel_radps2=float(rng.choice([0.0, rng.uniform(-1, 1)])))
        if r < 0.15:
            demand = Demand(t_s=t, force_n=float(rng.uniform(-2e4, 4e4)),
                            yaw_moment_nm=float(rng.choice([0.0, rng.uniform(-1e4, 1e4)])))
            counts["force"] += 1
        elif r < 0.18:
            demand = Demand(t_s=t, accel_x_mps2=math.nan)
        if rng.random() < 0.02:
            stop = bool(rng.random() < 0.6)
            for p in (fast, ref):
                p.set_emergency_stop(stop, "test")
        supply = rng.random() < 0.9
        est = random_estimate(base, rng)
        speeds = rng.uniform(0.0, 40.0, V.n_wheels)
        speeds[rng.random(V.n_wheels) < 0.05] = np.nan
        given = speeds if rng.random() < 0.8 else None
        outs = []
        errors = []
        for p in (fast, ref):
            try:
                if supply:
                    p.supply_estimate(t, est, given)
                outs.append(p.step(t, None, demand))
                errors.append(None)
            except InputError as exc:
                outs.append(None)
                errors.append(str(exc))
        assert errors[0] == errors[1]
        if outs[1] is None:
            counts["raised"] += 1
            continue
        assert_same(outs[0], outs[1], "CycleOutput")
        assert _untimed(outs[0].diagnostics) == _untimed(outs[1].diagnostics)
        cmd = outs[0].command
        assert np.all(np.isfinite(cmd.torque_nm))
        counts["safe"] += cmd.safe_state
        counts["stale"] += any("stale" in r for r in cmd.reasons)
        counts["estop"] += fast.gate.emergency_stop
        assert fast.gate.last_torque_nm.tobytes() == ref.gate.last_torque_nm.tobytes()
    assert all(v > 0 for v in counts.values()), counts
