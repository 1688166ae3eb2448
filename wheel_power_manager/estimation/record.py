"""The Estimate of a fused cycle, built without the dataclass constructor's per-field cost, on
output arrays that are reused once nothing refers to them (:class:`OutputRing`)."""

from __future__ import annotations

from dataclasses import fields
from sys import getrefcount

import numpy as np

from ..core.types import Estimate
from ..core.vehicle import BoolArray, FloatArray

#: Estimate's generated __init__ sets each of its 17 fields through object.__setattr__
#: (frozen), 4-5 µs a cycle; an instance given the same __dict__ is the same record.  Only
#: while Estimate stays a plain frozen dataclass with these fields (checked here, and
#: against the constructor in test_estim_fused); otherwise the constructor is used.
_FIELDS = ("t_s", "speed_mps", "speed_var", "accel_mps2", "accel_var", "yaw_rate_radps",
           "grade_rad", "slip", "slip_var", "normal_load_n", "normal_load_var",
           "rolling_radius_m", "friction_utilisation", "friction_peak", "friction_peak_var",
           "wheel_valid", "warnings")
_DIRECT = (tuple(f.name for f in fields(Estimate)) == _FIELDS
           and not hasattr(Estimate, "__post_init__") and "__slots__" not in vars(Estimate)
           and "__setstate__" not in vars(Estimate))
#: the fields that are an OutputRing set's rows, in their order (fused.O_*)
_ROW_FIELDS = ("slip", "slip_var", "normal_load_n", "normal_load_var", "rolling_radius_m",
               "friction_utilisation", "friction_peak", "friction_peak_var")
_new = object.__new__
_set = object.__setattr__


def estimate(t: float, v: float, p00: float, a: float, p11: float, yaw: float, grade: float,
             out: FloatArray, valid: BoolArray, warnings: tuple[str, ...]) -> Estimate:
    """The Estimate of a fused cycle; its arrays are the rows of ``out`` (fresh each cycle,
    so no estimate shares memory with the filters or with another estimate)."""
    if not _DIRECT:
        return Estimate(t, v, p00, a, p11, yaw, grade, out[0], out[1], out[2], out[3], out[4],
                        out[5], out[6], out[7], valid, warnings)
    est: Estimate = _new(Estimate)
    est.__dict__.update({
        "t_s": t, "speed_mps": v, "speed_var": p00, "accel_mps2": a, "accel_var": p11,
        "yaw_rate_radps": yaw, "grade_rad": grade, "slip": out[0], "slip_var": out[1],
        "normal_load_n": out[2], "normal_load_var": out[3], "rolling_radius_m": out[4],
        "friction_utilisation": out[5], "friction_peak": out[6], "friction_peak_var": out[7],
        "wheel_valid": valid, "warnings": warnings})
    return est


#: a fused cycle's outputs: the (8, n) array the kernel fills, its rows, the validity
Outputs = tuple[FloatArray, tuple[FloatArray, ...], BoolArray]
#: and the fields of an Estimate on them, the scalars None (:func:`estimate_rows`)
OutputSet = tuple[FloatArray, tuple[FloatArray, ...], BoolArray, dict[str, object]]


#: whether an Estimate made here holds the rows of its set as they are (its fields are the
#: arrays given): then the set's array stands for them (OutputRing.made)
ROWS_ARE_FIELDS = _DIRECT


#: the newest (Estimate, its set's array) an estimator made on a set's rows as they are
#: (what it also leaves in its OutputRing.made), for a caller handed the estimate without
#: its estimator (compare_step: the array for the estimate's per-wheel arrays)
NEWEST: list[tuple[Estimate, FloatArray] | None] = [None]


def _refs(s: OutputSet) -> int:
    """The reference counts of a set's arrays added up: each is at least what it is while
    only the ring holds the set, so the sum is that sum exactly when nothing else refers to
    any of them."""
    out, rows, valid, _ = s
    if len(rows) != 8:
        return getrefcount(out) + getrefcount(valid) + sum(map(getrefcount, rows))
    r0, r1, r2, r3, r4, r5, r6, r7 = rows  # (the fused cycle's eight, written out)
    return (getrefcount(out) + getrefcount(valid) + getrefcount(r0) + getrefcount(r1)
            + getrefcount(r2) + getrefcount(r3) + getrefcount(r4) + getrefcount(r5)
            + getrefcount(r6) + getrefcount(r7))


class OutputRing:
    """The output arrays of the fused cycles, reused once nothing else refers to them.

    Two allocations and nine views a cycle cost ~9 µs in the replay (cold caches).  A set
    of arrays is handed out again only when its reference counts are back to those it had
    when it was made (no Estimate, view or buffer of it is left anywhere), so no estimate
    shares memory with another one that is still alive; otherwise a fresh set is made."""

    def __init__(self, n_out: int, n: int, size: int = 4) -> None:
        self._shape = (n_out, n)
        self._sets = [self._new() for _ in range(size)]
        self._free = _refs(self._sets[0])
        self._next = 0
        #: the newest Estimate made on a set's rows as they are, with the set's array
        #: (WheelStateEstimator sets it; the optimal pipeline passes that array for the
        #: estimate's per-wheel arrays), or None; not kept by a copy
        self.made: tuple[Estimate, FloatArray] | None = None

    def __getstate__(self) -> tuple[int, int, int]:
        # A copy (deepcopy, pickle) would unlink the rows from their array: make new sets.
        return (*self._shape, len(self._sets))

    def __setstate__(self, state: tuple[int, int, int]) -> None:
        self.__init__(*state)  # type: ignore[misc]

    def _new(self) -> OutputSet:
        n_out, n = self._shape
        out = np.empty(self._shape)
        rows = tuple([out[i] for i in range(n_out)])
        valid = np.empty(n, dtype=np.bool_)
        # (a 17-entry dict literal costs ~0.8 µs more than a copy with 7 entries set)
        template: dict[str, object] = {}
        if _DIRECT and n_out == len(_ROW_FIELDS):  # (else estimate_rows builds it)
            template = dict.fromkeys(_FIELDS)
            template.update(zip(_ROW_FIELDS, rows, strict=True))
            template["wheel_valid"] = valid
            template["warnings"] = ()
        return out, rows, valid, template

    def take(self) -> Outputs:
        out, rows, valid, _ = self.take_set()
        return out, rows, valid

    def take_set(self) -> OutputSet:
        """:meth:`take`, and the fields of an ordinary cycle's Estimate on the set (the
        scalars None; :func:`estimate_rows`).  Forgets :attr:`made`."""
        self.made = None
        k = self._next
        sets = self._sets
        self._next = k + 1 if k + 1 < len(sets) else 0
        s = sets[k]
        if _refs(s) != self._free:
            s = sets[k] = self._new()
        return s


def estimate_from(template: dict[str, object], t: float, v: float, p00: float, a: float,
                  p11: float, yaw: float, grade: float) -> Estimate:
    """The Estimate of an ordinary cycle from its set's ``template``
    (:meth:`OutputRing.take_set`: the set's fields, the scalars to fill in)."""
    est: Estimate = _new(Estimate)
    d = template.copy()
    d["t_s"] = t
    d["speed_mps"] = v
    d["speed_var"] = p00
    d["accel_mps2"] = a
    d["accel_var"] = p11
    d["yaw_rate_radps"] = yaw
    d["grade_rad"] = grade
    _set(est, "__dict__", d)
    return est


def estimate_rows(t: float, v: float, p00: float, a: float, p11: float, yaw: float,
                  grade: float, rows: tuple[FloatArray, ...], valid: BoolArray,
                  template: dict[str, object] | None = None) -> Estimate:
    """:func:`estimate` of an ordinary cycle (no warnings) on the rows of an
    :class:`OutputRing` set (``template``: its fields, :meth:`OutputRing.take_set`)."""
    if not _DIRECT:
        return Estimate(t, v, p00, a, p11, yaw, grade, rows[0], rows[1], rows[2], rows[3],
                        rows[4], rows[5], rows[6], rows[7], valid, ())
    if template:  # (the same dict, in the same order)
        return estimate_from(template, t, v, p00, a, p11, yaw, grade)
    est: Estimate = _new(Estimate)
    est.__dict__.update({
        "t_s": t, "speed_mps": v, "speed_var": p00, "accel_mps2": a, "accel_var": p11,
        "yaw_rate_radps": yaw, "grade_rad": grade, "slip": rows[0], "slip_var": rows[1],
        "normal_load_n": rows[2], "normal_load_var": rows[3], "rolling_radius_m": rows[4],
        "friction_utilisation": rows[5], "friction_peak": rows[6],
        "friction_peak_var": rows[7], "wheel_valid": valid, "warnings": ()})
    return est
