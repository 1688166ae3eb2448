"""The estimator's fast step takes the frame's arrays as they are: anything the fused kernel
cannot take unconverted (other dtypes, lists, 2-D vectors, times that are not plain floats)
or rejects first (wrong lengths, a time not after the last frame) goes through the checked
step, with the same results, errors and warnings as before."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from test_estim_fused import _assert_same_estimate, _estimator, _same, _state, harsh_drive

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core.types import SensorFrame
from wheel_power_manager.errors import InputError
from wheel_power_manager.estimation import WheelStateEstimator
from wheel_power_manager.estimation import estimator as em
from wheel_power_manager.estimation import fused as fu

VEH = load_vehicle("man_10t_8x8")


def _warm() -> tuple[WheelStateEstimator, SensorFrame]:
    """An estimator past its first frames (so the next frame takes the fast step) and the
    last frame it saw."""
    est = _estimator(VEH, True)
    drive = harsh_drive(VEH, 11)
    frame = None
    for _ in range(20):
        frame, applied = next(drive)
        est.step(frame, applied)
    assert frame is not None and est._t_last is not None
    return est, frame


def _count_checked(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The ids of the estimators whose step went through the checked step, per call."""
    calls: list[int] = []
    checked = em.WheelStateEstimator._step_checked

    def counted(self: WheelStateEstimator, *args: Any) -> Any:
        calls.append(id(self))
        return checked(self, *args)

    monkeypatch.setattr(em.WheelStateEstimator, "_step_checked", counted)
    return calls


def _other_forms(frame: SensorFrame, k: int) -> SensorFrame:
    """The same values in another form (one kind per cycle)."""
    kind = k % 5
    if kind == 0:
        return replace(frame, wheel_speed_radps=frame.wheel_speed_radps.tolist())
    if kind == 1:
        return replace(frame, wheel_speed_radps=frame.wheel_speed_radps.astype(np.float32))
    if kind == 2:
        return replace(frame, t_s=np.float64(frame.t_s))
    if kind == 3 and frame.accel_mps2 is not None:
        return replace(frame, accel_mps2=np.asarray(frame.accel_mps2).reshape(-1, 1))
    torque: object = (None if frame.wheel_torque_nm is None
                      else list(frame.wheel_torque_nm))
    return replace(frame, wheel_torque_nm=torque)  # type: ignore[arg-type]


def test_inputs_of_other_forms_give_the_same_estimates(monkeypatch: pytest.MonkeyPatch
                                                       ) -> None:
    plain, other = _estimator(VEH, True), _estimator(VEH, True)
    calls = _count_checked(monkeypatch)
    refused: list[int] = []
    kernel = fu.fused_cycle

    def call(*args: Any) -> Any:
        try:
            return kernel(*args)
        except TypeError:
            refused.append(1)
            raise

    monkeypatch.setattr(em, "fused_cycle", call)
    steps = 0
    for k, (frame, applied) in enumerate(harsh_drive(VEH, 12, steps=400)):
        # float32-exact values, so that the float32 form holds the very same numbers
        frame = replace(frame, wheel_speed_radps=np.asarray(
            frame.wheel_speed_radps, dtype=np.float32).astype(np.float64))
        _assert_same_estimate(other.step(_other_forms(frame, k), applied),
                              plain.step(frame, applied), f"step {k}")
        steps += 1
    for x, y in zip(_state(other), _state(plain), strict=True):
        assert _same(x, y)
    # the other forms all went through the checked step, the plain frames took the fast
    # step but for the first frame and the rejected ones (repeated, out of order, NaN time)
    assert calls.count(id(other)) == steps
    assert 1 < calls.count(id(plain)) < 10
    # all of them are sent to the checked step without a (slow) refused call
    assert not refused


@pytest.mark.parametrize("field", ["wheel_speed_radps", "wheel_torque_nm",
                                   "suspension_deflection_m", "applied"])
def test_a_wrong_length_raises_as_before(field: str) -> None:
    est, frame = _warm()
    before = [np.copy(x) if isinstance(x, np.ndarray) else x for x in _state(est)]
    bad = np.ones(VEH.n_wheels + 1)
    nxt = replace(frame, t_s=frame.t_s + 0.01)
    with pytest.raises(InputError, match="expected"):
        if field == "applied":
            est.step(nxt, bad)
        else:
            est.step(replace(nxt, **{field: bad}))  # type: ignore[arg-type]
    for x, y in zip(_state(est), before, strict=True):
        assert _same(x, y)  # nothing written


def test_a_2d_wheel_speed_array_is_refused_by_the_kernel_and_rejected_as_before() -> None:
    est, frame = _warm()
    w = np.asarray(frame.wheel_speed_radps).reshape(-1, 1)
    with pytest.raises(InputError, match="expected"):
        est.step(replace(frame, t_s=frame.t_s + 0.01, wheel_speed_radps=w))


@pytest.mark.parametrize("dt", [0.0, -0.5, math.nan, math.inf])
def test_a_rejected_time_holds_the_state(dt: float) -> None:
    est, frame = _warm()
    last = est.step(replace(frame, t_s=frame.t_s + 0.01))
    before = [np.copy(x) if isinstance(x, np.ndarray) else x for x in _state(est)]
    held = est.step(replace(frame, t_s=frame.t_s + 0.01 + dt))
    assert held.warnings[0].startswith("frame rejected")
    assert held.speed_mps == last.speed_mps
    for x, y in zip(_state(est), before, strict=True):
        assert _same(x, y)


def test_a_read_only_wheel_speed_array_still_raises() -> None:
    """As it always did: the kernels want writeable arrays (and the checked step does not
    send it back to the fast one)."""
    est, frame = _warm()
    w = np.array(frame.wheel_speed_radps)
    w.flags.writeable = False
    with pytest.raises(TypeError):
        est.step(replace(frame, t_s=frame.t_s + 0.01, wheel_speed_radps=w))
