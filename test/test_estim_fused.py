"""The estimator's fused cycle (one kernel call per ordinary frame, :mod:`.fused`) against
its Python reference path (the per-stage kernels and Python glue it replaced, kept for the
rare cycles), bit for bit, on drives that hit every rare path: dropouts, absurd and missing
samples, rejected and trusted ground speeds, re-acquisition, gate exclusions and
re-admissions, garbage IMU data, lift-off loads, inputs of other dtypes and shapes, held
frames and a non-finite filter.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import fields
from typing import Any

import numpy as np
import pytest

from wheel_power_manager.config import load_surfaces, load_vehicle
from wheel_power_manager.core.terrain import uniform_terrain
from wheel_power_manager.core.types import Estimate, SensorFrame
from wheel_power_manager.core.vehicle import VehicleParams
from wheel_power_manager.estimation import WheelStateEstimator, record
from wheel_power_manager.estimation import estimator as em
from wheel_power_manager.estimation import fused as fu

Step = tuple[SensorFrame, np.ndarray | None]


def harsh_drive(vehicle: VehicleParams, seed: int, steps: int = 1500) -> Iterator[Step]:
    """100 Hz frames of a drive that speeds up, turns, brakes, with faults injected on a
    schedule (times in cycles), deterministic for a seed."""
    rng = np.random.default_rng(seed)
    n = vehicle.n_wheels
    r = vehicle.rolling_radius_m
    y = vehicle.wheel_y_m
    v = 3.0
    t = 0.0
    frozen = np.zeros(n)
    for k in range(steps):
        t += 0.01
        if 300 <= k < 340 or 900 <= k < 1050:
            continue  # dropouts of 0.4 s and 1.5 s
        acc = 1.5 if k < 500 else (-2.0 if k < 800 else 0.5)
        v = max(v + acc * 0.01, 0.0)
        yaw = 0.2 * math.sin(k / 150.0) if 400 <= k < 1200 else 0.0
        slip = 0.01 * np.sign(acc) + 0.003 * rng.standard_normal(n)
        omega = v * (1.0 - yaw * y / max(v, 0.5)) / (r * (1.0 - slip))
        omega = omega + 0.02 * rng.standard_normal(n)
        torque: np.ndarray | None = (0.02 * vehicle.mass_kg * 9.81 / n * r * np.sign(acc)
                                     + 5.0 * rng.standard_normal(n))
        applied = None
        accel: object = np.array([acc + 0.05 * rng.standard_normal(), v * yaw, 9.81])
        gyro: object = np.array([0.0, 0.0, yaw]) if k % 3 else None
        ground: object = v + 0.05 * rng.standard_normal() if k % 10 == 0 else None
        defl = None
        # --- faults on a schedule
        if 100 <= k < 140:
            omega[1] = np.nan  # stale, then re-admitted
        if k in (150, 151, 152, 153, 154, 155, 170):
            omega[n - 1] = (1e4, np.inf, -np.inf, 600.0, 1e4, 1e4, np.nan)[k % 7]
        if 200 <= k < 360:
            if k == 200:
                frozen = omega.copy()
            omega[2] = frozen[2]  # frozen while the speed changes
        if 420 <= k < 480:
            omega[0] *= 0.3  # reads far below the vehicle speed
        if 500 <= k < 540:
            omega[3] += 30.0 * ((k // 2) % 2)  # jumping
        if 560 <= k < 575:
            omega *= 1.4  # every wheel outside the gate: re-acquired from the wheels
        if 600 <= k < 840 and k % 10 == 0:
            ground = v + 5.0  # rejected, then trusted
        if k in (610, 611):
            ground = (np.nan, 500.0)[k % 2]
        if 620 <= k < 640:
            torque = None
        if 640 <= k < 660 and torque is not None:
            torque[::2] = np.nan
            applied = np.full(n, 100.0)
        if 660 <= k < 670:
            applied = np.full(n, 50.0)
            torque = None
        if k == 680:
            torque = np.full(n, 1e9)  # far beyond the actuator: unknown
        if 700 <= k < 705:
            accel = (np.array([np.inf, 0.0, 9.8]), np.array([1.0]), [0.3, 0.1, 9.8],
                     np.array([[0.2], [0.5], [9.8]]), np.array([0.1, 99.0, 9.8]))[k - 700]
        if 705 <= k < 710:
            gyro = (np.array([0.0, 0.0, 9.0]), np.zeros(2), [0.0, 0.0, 0.1],
                    np.array([0.0, 0.0, np.nan]), np.zeros((3, 1)))[k - 705]
        if 720 <= k < 760:
            defl = 0.01 + 0.001 * rng.standard_normal(n)
            if k % 5 == 0:
                defl[0] = np.nan
        if 1100 <= k < 1160:
            omega[:] = np.nan  # no wheel at all, IMU says 3.9 g: a wheel lifts
            accel = np.array([39.0, 0.0, 9.8])
            ground = None
        if k == 1200:
            omega = omega.astype(np.float32).astype(np.float64)
            torque = None if torque is None else torque.tolist()
        if k == 1210:
            ground = int(v)
        frame = SensorFrame(t_s=t, wheel_speed_radps=omega,
                            wheel_torque_nm=torque,  # type: ignore[arg-type]
                            accel_mps2=accel,  # type: ignore[arg-type]
                            gyro_radps=gyro,  # type: ignore[arg-type]
                            ground_speed_mps=ground,  # type: ignore[arg-type]
                            suspension_deflection_m=defl)
        yield frame, applied
        if k in (250, 251):
            yield frame, applied  # repeated
        if k == 252:
            yield SensorFrame(t_s=t - 0.5, wheel_speed_radps=omega,
                              wheel_torque_nm=None), None  # type: ignore[arg-type]
        if k == 253:
            yield SensorFrame(t_s=math.nan, wheel_speed_radps=omega,
                              wheel_torque_nm=None), None  # type: ignore[arg-type]


def _estimator(vehicle: VehicleParams, fused: bool) -> WheelStateEstimator:
    est = WheelStateEstimator(vehicle, uniform_terrain(load_surfaces()["dry_asphalt"],
                                                       vehicle.n_wheels))
    est._fused = fused
    return est


def _same(a: object, b: object) -> bool:
    """Bit for bit: same type, dtype, shape and bytes (NaN, -0.0 included)."""
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    if isinstance(a, float):
        return type(b) is float and np.array(a).tobytes() == np.array(b).tobytes()
    return type(a) is type(b) and a == b


def _assert_same_estimate(e: Estimate, r: Estimate, where: str) -> None:
    assert type(e) is Estimate
    for f in fields(Estimate):
        assert _same(getattr(e, f.name), getattr(r, f.name)), (where, f.name)


def _state(est: WheelStateEstimator) -> list[object]:
    kf = est._speed.kf
    return [kf.x, kf.P, kf.x_prior, kf.P_prior, kf.x_post, kf.P_post, kf.y, kf.S, kf.SI, kf.K,
            kf.z, est._bank.m, est._radius.m, est._friction.m, est._gate.m, est._loads.m,
            est._rec.st, est._speed._q, est._yaw, est._t_last, list(est._gate.reason)]


def _assert_same_state(a: WheelStateEstimator, b: WheelStateEstimator, where: str) -> None:
    for i, (x, y) in enumerate(zip(_state(a), _state(b), strict=True)):
        assert _same(x, y), (where, i)


@pytest.mark.parametrize(("vehicle", "seed"), [("man_10t_8x8", 1), ("hmmwv_4x4", 3)])
def test_fused_cycle_equals_the_python_path_bit_for_bit(vehicle: str, seed: int,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    veh = load_vehicle(vehicle)
    fast, ref = _estimator(veh, True), _estimator(veh, False)
    codes: Counter[int] = Counter()
    kernel = fu.fused_cycle

    def counted(*args: Any) -> Any:
        res = kernel(*args)
        code = int(res[0])
        codes[code & 7] += 1
        for bit in range(3, 12):
            codes[code & (1 << bit)] += 1
        return res

    monkeypatch.setattr(em, "fused_cycle", counted)
    for k, (frame, applied) in enumerate(harsh_drive(veh, seed)):
        e, r = fast.step(frame, applied), ref.step(frame, applied)
        _assert_same_estimate(e, r, f"step {k}")
        if k % 50 == 0:
            _assert_same_state(fast, ref, f"step {k}")
    _assert_same_state(fast, ref, "end")
    # the drive went through the ordinary cycle, every hand-back and every warning bit
    # but the non-finite ones (next test)
    assert codes[0] > 800
    for bit in (fu.STOP_FUSE, fu.STOP_LIFT, fu.WARN_ABSURD, fu.WARN_IMU, fu.WARN_YAW,
                fu.WARN_GROUND, fu.WARN_DROPOUT, fu.WARN_GATE, fu.WARN_NO_VALID,
                fu.WARN_EXCLUDED):
        assert codes[bit] > 0, bit


def test_a_non_finite_filter_resets_as_on_the_python_path() -> None:
    veh = load_vehicle("man_10t_8x8")
    fast, ref = _estimator(veh, True), _estimator(veh, False)
    drive = harsh_drive(veh, 5)
    for _ in range(60):
        frame, applied = next(drive)
        fast.step(frame, applied)
        ref.step(frame, applied)
    for est in (fast, ref):
        est._speed.kf.x[3] = np.inf  # nothing finite can do this: force it
    frame, applied = next(drive)
    e, r = fast.step(frame, applied), ref.step(frame, applied)
    _assert_same_estimate(e, r, "reset")
    assert "speed filter became non-finite: estimator reset" in e.warnings
    assert fast._t_last is None
    for k, (frame, applied) in enumerate(drive):  # and both start again the same way
        _assert_same_estimate(fast.step(frame, applied), ref.step(frame, applied), str(k))
        if k == 100:
            break
    _assert_same_state(fast, ref, "after the reset")


def test_a_failing_update_leaves_the_state_as_the_python_path_does() -> None:
    """A non-finite covariance makes the update's inverse raise (as it always did): the
    fused cycle raises the same error and leaves the same state behind."""
    veh = load_vehicle("man_10t_8x8")
    fast, ref = _estimator(veh, True), _estimator(veh, False)
    drive = harsh_drive(veh, 6)
    for _ in range(130):  # into the stale wheel's exclusion: gate changes pending
        frame, applied = next(drive)
        fast.step(frame, applied)
        ref.step(frame, applied)
    for est in (fast, ref):
        est._speed.kf.P[1, 1] = np.nan
    frame, applied = next(drive)
    for est in (fast, ref):
        with pytest.raises(np.linalg.LinAlgError):
            est.step(frame, applied)
    _assert_same_state(fast, ref, "after the error")


def test_the_direct_estimate_is_the_constructors() -> None:
    assert record._DIRECT  # Estimate is still the plain frozen dataclass the fast build assumes
    out = np.arange(16.0).reshape(8, 2)
    valid = np.array([True, False])
    e = record.estimate(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, out, valid, ("w",))
    r = Estimate(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, out[0], out[1], out[2], out[3], out[4],
                 out[5], out[6], out[7], valid, ("w",))
    _assert_same_estimate(e, r, "direct")
    assert list(vars(e)) == list(vars(r))
    with pytest.raises(AttributeError):
        e.speed_mps = 0.0  # type: ignore[misc]  # still frozen


def test_estimates_own_their_arrays() -> None:
    """No estimate shares memory with the filters or with another estimate, so later cycles
    cannot change one already handed out."""
    veh = load_vehicle("man_10t_8x8")
    est = _estimator(veh, True)
    drive = harsh_drive(veh, 7)
    kept: list[tuple[Estimate, list[np.ndarray]]] = []
    state = [est._wk, est._sc, est._bank.m, est._radius.m, est._friction.m, est._gate.m,
             est._loads.m, est._speed.kf.x, est._speed.kf.P]
    for k in range(80):
        frame, applied = next(drive)
        e = est.step(frame, applied)
        arrays = [getattr(e, f.name) for f in fields(Estimate)
                  if isinstance(getattr(e, f.name), np.ndarray)]
        for a in arrays:
            assert not any(np.shares_memory(a, s) for s in state), k
            for old, _ in kept[-3:]:
                assert not any(np.shares_memory(a, getattr(old, f.name)) for f in fields(old)
                               if isinstance(getattr(old, f.name), np.ndarray)), k
        kept.append((e, [a.copy() for a in arrays]))
    for e, copies in kept:
        arrays = [getattr(e, f.name) for f in fields(Estimate)
                  if isinstance(getattr(e, f.name), np.ndarray)]
        assert all(_same(a, c) for a, c in zip(arrays, copies, strict=True))


def test_rebound_filter_arrays_send_the_cycle_to_the_python_path(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The fused cycle writes filterpy's x and P where SpeedFilter bound them; if anything
    rebinds them, the Python path (which reads them from filterpy) takes over."""
    veh = load_vehicle("man_10t_8x8")
    fast, ref = _estimator(veh, True), _estimator(veh, False)
    drive = harsh_drive(veh, 8)
    for _ in range(50):
        frame, applied = next(drive)
        fast.step(frame, applied)
        ref.step(frame, applied)
    calls: list[int] = []
    kernel = fu.fused_cycle

    def counted(*args: Any) -> Any:
        calls.append(1)
        return kernel(*args)

    monkeypatch.setattr(em, "fused_cycle", counted)
    for est in (fast, ref):
        kf = est._speed.kf
        kf.x = kf.x.copy()
        kf.P_prior = kf.P_prior.copy()
    assert not fast._speed.bound()
    for k in range(50):
        frame, applied = next(drive)
        _assert_same_estimate(fast.step(frame, applied), ref.step(frame, applied), str(k))
    assert not calls
    _assert_same_state(fast, ref, "rebound")


def test_objects_built_in_storage_equal_the_standalone_ones() -> None:
    """The estimator's per-wheel objects live in rows of one matrix; built there (over
    garbage) they start exactly as built on their own."""
    from wheel_power_manager.estimation.friction import FrictionEstimator
    from wheel_power_manager.estimation.gating import WheelGate
    from wheel_power_manager.estimation.loads import LoadEstimator
    from wheel_power_manager.estimation.settings import EstimatorSettings
    from wheel_power_manager.estimation.wheels import (
        ContactGeometry,
        RadiusCalibration,
        WheelRateBank,
    )

    veh = load_vehicle("man_10t_8x8")
    s = EstimatorSettings()
    ter = uniform_terrain(load_surfaces()["dry_asphalt"], veh.n_wheels)
    makers: list[Callable[[np.ndarray | None], Any]] = [lambda st: WheelRateBank(8, 0.02, 2e4, storage=st),
              lambda st: RadiusCalibration(veh, s, storage=st),
              lambda st: FrictionEstimator(ter, s, storage=st),
              lambda st: WheelGate(veh.wheel_names, s, storage=st),
              lambda st: LoadEstimator(veh, s, storage=st),
              lambda st: ContactGeometry(veh, storage=st)]
    for make in makers:
        alone = make(None)
        big = np.full((alone.m.shape[0] + 4, 8), np.nan)
        inside = make(big[2:-2])
        assert _same(inside.m.copy(), alone.m), type(alone).__name__
        assert np.shares_memory(inside.m, big)
        assert np.isnan(big[:2]).all() and np.isnan(big[-2:]).all()
        with pytest.raises(ValueError, match="storage of shape"):
            make(big)


def test_the_fast_step_leaves_filterpy_as_publish_does() -> None:
    """The usual step publishes the update's y, S, SI, K, z itself (SpeedFilter.publish
    written out, keyed by the kernel's float row count): after every cycle filterpy's
    attributes are the very arrays publish(m) sets, and a likelihood filterpy cached in
    between (its properties store them) is cleared as publish clears it, also where the
    row count is the last cycle's."""
    veh = load_vehicle("man_10t_8x8")
    est = _estimator(veh, True)
    counts: Counter[str] = Counter()
    last_m = -1
    for k, (frame, applied) in enumerate(harsh_drive(veh, 5, 900)):
        kf = est._speed.kf
        cached = k % 4  # (one at a time, as filterpy's properties leave them)
        if cached:
            setattr(kf, ("_log_likelihood", "_likelihood", "_mahalanobis")[cached - 1], 0.5)
        e = est.step(frame, applied)
        made = est._ring.made
        if made is None or made[0] is not e:  # (not the usual step: its own ways)
            last_m = -1
            continue
        m = len(kf.z)
        pub = est._speed._pub[m]
        assert all(kf.__dict__[key] is value for key, value in pub.items()), k
        counts["usual"] += 1
        counts["same rows"] += m == last_m
        counts[f"cached {cached}, same rows"] += m == last_m
        last_m = m
    assert counts["usual"] > 500, counts
    assert counts["same rows"] > 100, counts
    assert all(counts[f"cached {c}, same rows"] > 10 for c in range(4)), counts
