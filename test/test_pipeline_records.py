"""The control cycle's cheap forms equal the forms they replace: records made with
``new_record``, the diagnostics formatted on first read, the OSQP workspace's cached info."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from wheel_power_manager.allocation import AllocatorSettings, build_problem
from wheel_power_manager.allocation.qp import OptimalAllocator
from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.dynamics import TractionDemand
from wheel_power_manager.core.efficiency import MobilityIndices, PowerBalance
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import (
    AllocationProblem,
    AllocationResult,
    AllocationStatus,
    Demand,
    SensorFrame,
    TorqueCommand,
    new_record,
)
from wheel_power_manager.diagnostics import ERROR, OK, WARN, DeferredDiagnostic, Diagnostic
from wheel_power_manager.errors import InputError
from wheel_power_manager.pipeline import CycleOutput, Pipeline, PipelineSettings
from wheel_power_manager.safety import SafetyGate

V = load_vehicle("man_10t_8x8")
TERRAIN = uniform_terrain(load_surfaces()["concrete"], V.n_wheels)
DT = 0.01

#: every record class the control cycle builds with new_record
RECORDS = (AllocationProblem, AllocationResult, TorqueCommand, PowerBalance, MobilityIndices,
           TractionDemand, CycleOutput)


def _fields_of(record: Any) -> dict[str, Any]:
    return {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (type(a) is type(b) and a.dtype == b.dtype
                and np.array_equal(a, b, equal_nan=True))
    if isinstance(a, float) and isinstance(b, float):
        return np.float64(a).tobytes() == np.float64(b).tobytes()
    return type(a) is type(b) and bool(a == b)


def _cycle_outputs(strategy: str, n: int = 60) -> list[CycleOutput]:
    p = Pipeline(V, TERRAIN, PipelineSettings(strategy=strategy))
    outs = []
    for k in range(n):
        t = k * DT
        speed = 3.0 + 0.5 * t
        w = speed / (V.rolling_radius_m * 0.99)
        frame = SensorFrame(t_s=t, wheel_speed_radps=w,
                            wheel_torque_nm=np.full(V.n_wheels, np.nan),
                            accel_mps2=np.array([0.5, 0.0, 9.80665]), gyro_radps=np.zeros(3),
                            ground_speed_mps=speed)
        # Large demands part of the time: saturated cycles, with a message and flags.
        accel = 0.5 if k % 20 < 10 else 8.0
        outs.append(p.step(t, frame, Demand(t_s=t, accel_x_mps2=accel,
                                            yaw_accel_radps2=0.2 if k % 3 else 0.0)))
    return outs


@pytest.mark.parametrize("cls", RECORDS)
def test_record_classes_have_nothing_new_record_would_skip(cls: type) -> None:
    # new_record sets the attributes only: a __post_init__ (validation, derived fields)
    # would be skipped, so none of these may have one.
    assert dataclasses.is_dataclass(cls)
    assert "__post_init__" not in vars(cls)
    assert cls.__dataclass_params__.frozen  # type: ignore[attr-defined]


@pytest.mark.parametrize("strategy", ["optimal", "equal_torque", "locked"])
def test_records_of_a_cycle_equal_the_ones_init_makes(strategy: str) -> None:
    for out in _cycle_outputs(strategy, 30):
        for rec in (out, out.allocation, out.command, out.balance, out.mobility,
                    out.traction):
            fields = _fields_of(rec)
            again = type(rec)(**fields)
            # The same attributes, in the same order (pickles and __dict__ readers agree).
            assert list(vars(rec))[:len(fields)] == list(vars(again))
            assert all(_same(getattr(rec, k), getattr(again, k)) for k in fields)
            assert repr(rec) == repr(again)
            with pytest.raises(dataclasses.FrozenInstanceError):
                rec.t_s = 0.0  # type: ignore[misc]


def test_new_record_is_a_frozen_instance_like_init() -> None:
    t = np.arange(3.0)
    made = new_record(TorqueCommand, {"t_s": 1.5, "torque_nm": t, "safe_state": True,
                                      "reasons": ("x",)})
    ref = TorqueCommand(t_s=1.5, torque_nm=t, safe_state=True, reasons=("x",))
    assert type(made) is TorqueCommand and vars(made) == vars(ref) and repr(made) == repr(ref)
    assert dataclasses.replace(made, t_s=2.0).t_s == 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.safe_state = False  # type: ignore[misc]


def _allocator_record(out: CycleOutput, names: tuple[str, ...]) -> Diagnostic:
    """The allocator's diagnostic as the pipeline made it eagerly before (by hand)."""
    r = out.allocation
    msg = f"{r.status.value}: unallocated {r.unallocated_force_n:.0f} N"
    if r.message:
        msg += f" ({r.message})"
    level = {AllocationStatus.OPTIMAL: OK, AllocationStatus.BASELINE: OK,
             AllocationStatus.SATURATED: WARN}.get(r.status, ERROR)
    sat = ",".join(names[i] for i in np.flatnonzero(r.saturated))
    return Diagnostic("allocator", level, msg, (("solve_time_us", f"{r.solve_time_us:.1f}"),
                                                ("iterations", str(r.iterations)),
                                                ("saturated_wheels", sat)))


@pytest.mark.parametrize("strategy", ["optimal", "equal_torque"])
def test_deferred_diagnostics_are_the_eager_records(strategy: str) -> None:
    outs = _cycle_outputs(strategy)
    saw_saturated = False
    for out in outs:
        diags = out.diagnostics
        assert diags is out.diagnostics  # built once, then the same tuple
        assert all(type(d) is Diagnostic for d in diags)
        assert out.diagnostic_levels == tuple((d.name, d.level) for d in diags)
        alloc = [d for d in diags if d.name == "allocator"]
        assert alloc == [_allocator_record(out, V.wheel_names)]
        saw_saturated = saw_saturated or bool(np.any(out.allocation.saturated))
        assert [d.name for d in diags][-1] == "safety_gate"
    assert saw_saturated  # the flags' text was exercised
    # The allocator's status comes before the gate's, after the estimator's.
    names = [d.name for d in outs[-1].diagnostics]
    assert names.index("estimator") < names.index("allocator") < names.index("safety_gate")


def test_saturation_text_is_taken_when_the_cycle_runs() -> None:
    out = next(o for o in _cycle_outputs("equal_torque") if np.any(o.allocation.saturated))
    want = _allocator_record(out, V.wheel_names)
    out.allocation.saturated[:] = False  # a reader's later edit does not reach the text
    assert [d for d in out.diagnostics if d.name == "allocator"] == [want]


def test_deferred_diagnostic_checks_its_level() -> None:
    with pytest.raises(InputError):
        DeferredDiagnostic("x", 7, Diagnostic, ("x", 7, "m"))
    d = DeferredDiagnostic("x", WARN, Diagnostic, ("x", WARN, "m"))
    assert (d.name, d.level) == ("x", WARN) and d.record() == Diagnostic("x", WARN, "m")


def test_gate_limit_view_is_the_limits_read_only() -> None:
    gate = SafetyGate(V)
    view = gate.max_torque_view
    assert np.array_equal(view, gate.max_torque_nm) and not view.flags.writeable
    with pytest.raises(ValueError):
        view[0] = 0.0
    gate.set_limits(-0.5 * np.asarray(V.max_torque_nm), 0.5 * np.asarray(V.max_torque_nm))
    assert np.array_equal(gate.max_torque_view, 0.5 * np.asarray(V.max_torque_nm))
    assert np.array_equal(view, gate.max_torque_nm * 2.0)  # the old array is left as it was


def test_osqp_cached_info_and_solution_follow_every_solve() -> None:
    alloc = OptimalAllocator(V.n_wheels, AllocatorSettings(structured_start=False))
    ws = alloc._solver
    assert ws.fast_path
    base = build_problem(V, speed_mps=5.0, required_force_n=8000.0,
                         normal_load_n=np.full(V.n_wheels, V.weight_n / V.n_wheels),
                         friction=np.full(V.n_wheels, 0.8), tire_b=TERRAIN.tire_b,
                         tire_c=TERRAIN.tire_c, tire_e=TERRAIN.tire_e)
    rng = np.random.default_rng(5)
    for _ in range(20):
        prob = dataclasses.replace(base, required_force_n=float(rng.uniform(-5e3, 2e4)))
        alloc.allocate(prob)
        fresh = ws._fast.info
        for key in ("status_val", "iter", "solve_time", "update_time", "obj_val"):
            assert getattr(ws._info, key) == getattr(fresh, key)
        assert ws.x is not None and np.array_equal(ws.x, ws._fast.solution.x)


def test_read_only_estimate_arrays_give_the_same_cycle() -> None:
    # The problem takes the estimate's arrays as they are: read-only ones (views of a
    # message buffer) must still be staged, with the same result.
    outs = []
    for read_only in (False, True):
        p = Pipeline(V, TERRAIN, PipelineSettings(strategy="optimal", closed_loop=False))
        ref = Pipeline(V, TERRAIN, PipelineSettings(strategy="optimal", closed_loop=False))
        seq = []
        for k in range(20):
            t = k * DT
            speed = 4.0 + 0.2 * t
            w = speed / (V.rolling_radius_m * 0.99)
            frame = SensorFrame(t_s=t, wheel_speed_radps=w,
                                wheel_torque_nm=np.full(V.n_wheels, np.nan),
                                accel_mps2=np.array([0.2, 0.0, 9.80665]),
                                gyro_radps=np.zeros(3), ground_speed_mps=speed)
            est = ref.step(t, frame, None).estimate
            if read_only:
                arrays = {}
                for name in ("slip", "normal_load_n", "rolling_radius_m", "friction_peak"):
                    a = np.array(getattr(est, name))
                    a.setflags(write=False)
                    arrays[name] = a
                est = dataclasses.replace(est, **arrays)
            out = p.step_from_estimate(t, est, Demand(t_s=t, accel_x_mps2=0.5),
                                       wheel_speed_radps=w)
            seq.append((out.command.torque_nm.tobytes(), out.allocation.force_n.tobytes(),
                        out.allocation.message, out.diagnostic_levels))
        outs.append(seq)
    assert outs[0] == outs[1]


def test_osqp_positional_update_equals_the_keyword_update() -> None:
    # Two allocators' workspaces fed the same QPs, one through update_qp, one through
    # update(): the same iterates, statuses and iteration counts.
    a = OptimalAllocator(V.n_wheels)
    b = OptimalAllocator(V.n_wheels)
    for alloc in (a, b):  # the same state (iterate, rho) in both
        alloc.allocate(dataclasses.replace(_problem_8(), required_force_n=5000.0))
    wa, wb = a._solver, b._solver
    rng = np.random.default_rng(7)
    for _ in range(30):
        q = a._q * rng.uniform(0.5, 1.5, a._q.shape)
        px = np.abs(a._px) * rng.uniform(0.5, 1.5, a._px.shape) + 1e-3
        lo, hi = a._lower.copy(), a._upper.copy()
        wa.update_qp(q, lo, hi, px)
        wb.update(q=q, lower=lo, upper=hi, Px=px)
        ra, rb = wa.solve(), wb.solve()
        assert ra[:2] == rb[:2]
        assert wa.x is not None and wb.x is not None and wa.x.tobytes() == wb.x.tobytes()


def _problem_8() -> AllocationProblem:
    return build_problem(V, speed_mps=6.0, required_force_n=8000.0,
                         normal_load_n=np.full(V.n_wheels, V.weight_n / V.n_wheels),
                         friction=np.full(V.n_wheels, 0.8), tire_b=TERRAIN.tire_b,
                         tire_c=TERRAIN.tire_c, tire_e=TERRAIN.tire_e)


def test_cycle_outputs_pickle_and_copy_with_their_diagnostics() -> None:
    import copy
    import pickle

    for out in _cycle_outputs("optimal", 15)[-3:]:
        for twin in (pickle.loads(pickle.dumps(out)), copy.deepcopy(out)):
            assert twin.diagnostics == out.diagnostics
            assert twin.diagnostic_levels == out.diagnostic_levels
            assert twin.command.torque_nm.tobytes() == out.command.torque_nm.tobytes()
