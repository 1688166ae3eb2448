"""The fused cycle's output arrays (record.OutputRing): a set is reused only when nothing
refers to it any more, so an estimate (or a view, a buffer of its arrays) that is still
alive never changes; and the record built on a set's rows is the constructor's."""

from __future__ import annotations

import copy
import pickle
from dataclasses import fields

import numpy as np
from test_estim_fused import _assert_same_estimate, _estimator, _same, harsh_drive

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core.types import Estimate
from wheel_power_manager.estimation import record

VEH = load_vehicle("man_10t_8x8")


def _arrays(e: Estimate) -> list[np.ndarray]:
    return [getattr(e, f.name) for f in fields(Estimate)
            if isinstance(getattr(e, f.name), np.ndarray)]


def test_a_set_is_reused_only_when_nothing_refers_to_it() -> None:
    ring = record.OutputRing(8, 3, size=2)
    first = ring.take()
    ids = [id(first[0]), id(first[2])]
    del first
    ring.take()  # the other set
    again = ring.take()
    assert [id(again[0]), id(again[2])] == ids  # nothing held it: the same arrays
    again[0][:] = 1.0
    again[2][:] = False
    buffer = memoryview(again[2])  # type: ignore[arg-type]
    holders: list[object] = [again[1][3][1:], buffer, again[0][2:], again[1][0], again[2]]
    saved = [np.array(h).copy() for h in holders]
    del again
    for _ in range(6):  # every set taken and filled (as the kernel does) three times over
        got = ring.take()
        got[0][:] = 7.0
        got[2][:] = True
        del got
    for h, c in zip(holders, saved, strict=True):
        assert _same(np.array(h), c), type(h)


def test_estimates_kept_anywhere_never_change() -> None:
    est = _estimator(VEH, True)
    kept: list[tuple[object, list[np.ndarray]]] = []
    for k, (frame, applied) in enumerate(harsh_drive(VEH, 9, steps=300)):
        e = est.step(frame, applied)
        # keep a few in different ways: the record, one array, a view of one
        holder: object = (e if k % 7 == 0 else e.slip if k % 7 == 1
                          else e.wheel_valid[2:] if k % 7 == 2 else None)
        if holder is not None:
            kept.append((holder, [a.copy() for a in _arrays(e)]))
    for holder, copies in kept:
        if isinstance(holder, Estimate):
            assert all(_same(a, c) for a, c in zip(_arrays(holder), copies, strict=True))
        elif holder is not None and isinstance(holder, np.ndarray):
            assert any(_same(holder, c) or _same(holder, c[2:]) for c in copies)


def test_the_rows_record_is_the_constructors() -> None:
    out = np.arange(16.0).reshape(8, 2)
    rows = tuple(out[i] for i in range(8))
    valid = np.array([True, False])
    e = record.estimate_rows(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, rows, valid)
    r = Estimate(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, rows[0], rows[1], rows[2], rows[3],
                 rows[4], rows[5], rows[6], rows[7], valid, ())
    _assert_same_estimate(e, r, "rows")
    assert list(vars(e)) == list(vars(r))


def test_a_copied_ring_makes_new_linked_sets() -> None:
    ring = record.OutputRing(8, 3, size=2)
    for dup in (copy.deepcopy(ring), pickle.loads(pickle.dumps(ring))):
        out, rows, valid = dup.take()
        assert all(r.base is out for r in rows) and valid.shape == (3,)


def test_the_set_template_record_is_the_constructors() -> None:
    ring = record.OutputRing(8, 3, size=2)
    out, rows, valid, template = ring.take_set()
    assert list(template) == [f.name for f in fields(Estimate)]
    out[:] = np.arange(24.0).reshape(8, 3)
    valid[:] = [True, False, True]
    e = record.estimate_rows(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, rows, valid, template)
    r = Estimate(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, rows[0], rows[1], rows[2], rows[3],
                 rows[4], rows[5], rows[6], rows[7], valid, ())
    _assert_same_estimate(e, r, "template")
    assert list(vars(e)) == list(vars(r))
    assert all(getattr(e, f.name) is getattr(r, f.name) for f in fields(Estimate)
               if isinstance(getattr(r, f.name), np.ndarray))
    # the template is the set's own and stays as it was (the record has a copy)
    assert template["t_s"] is None and vars(e) is not template
    first = id(template)
    del out, rows, valid, template, r
    ring.take_set()  # (the other set)
    busy = ring.take_set()  # e still holds the first set's rows: a new one
    assert id(busy[3]) != first and busy[3]["slip"] is busy[1][0]
    assert e.slip.tobytes() == np.arange(3.0).tobytes()
