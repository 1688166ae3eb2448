"""The allocation status (``AllocationEncoder.status_msg``, diagnostic_msgs/DiagnosticStatus)
as the replay records it: serialized by hand (:meth:`AllocationStatusCdr.encode`), or as the
parts the compiled writer formats itself (:meth:`AllocationStatusCdr.parts`,
:mod:`.cdr_kernels`).  The recorder checks both against the reference path."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from ..core.types import AllocationResult, AllocationStatus
from .bag_templates import DiagnosticStatusEncoder

#: the numbers of the allocation status, as AllocationEncoder.status_msg formats them
_STATUS_NUMBERS = "\x00".join(("%.1f", "%.1f", "%.1f", "%.1f", "%s", "%.1f", "%.1f", "%.4f",
                                "%.4f"))
#: the allocation status's values in the encoder's order, joined by NULs
_STATUS_VALUES = "\x00".join(("%s", "%s", "%.1f", "%.1f", "%.1f", "%.1f", "%s", "%s", "%s",
                               "%.1f", "%.1f", "%.4f", "%.4f"))
#: what the compiled writer needs of a status: its CDR up to the values, the status's and
#: the saturated wheels' texts, the iterations and the solve time as written
StatusParts = tuple[bytes, bytes, bytes, int, float]


class AllocationStatusCdr:
    """The allocation status of ``strategy`` (solve time zeroed when ``deterministic``);
    ``level_of`` gives the DiagnosticStatus level of a status not seen before."""

    def __init__(self, wheel_names: Sequence[str], strategy: str, deterministic: bool,
                 level_of: Callable[[AllocationResult], int]) -> None:
        self._names = tuple(wheel_names)
        self._strategy = strategy
        self._deterministic = deterministic
        self._level_of = level_of
        self._cdr = DiagnosticStatusEncoder("wheel_power: allocation", "", (
            "strategy", "status", "total_force_n", "unallocated_force_n", "yaw_moment_nm",
            "unallocated_yaw_moment_nm", "saturated_wheels", "solve_time_us", "iterations",
            "slip_loss_w", "driveline_loss_w", "p_x", "p_mu"))
        #: allocation status string → DiagnosticStatus level, as the encoder gives it
        self._levels: dict[str, int] = {}
        #: the prefix and the status's text by (level, message)
        self._fixed: dict[tuple[int, str], tuple[bytes, bytes]] = {}
        #: the same by the types and values of r.status and r.message as given (a status of
        #: AllocationStatus or str, a str message: str() and the f-string are then fixed by
        #: the value), so :meth:`parts` finds them without formatting anything (the level
        #: of a status, once known, never changes)
        self._by_status: dict[tuple[type, object, type, object], tuple[bytes, bytes]] = {}

    @property
    def key_blocks(self) -> tuple[bytes, ...]:
        return self._cdr.key_blocks

    def _level(self, r: AllocationResult, status: str) -> int:
        level = self._levels.get(status)
        if level is None:
            level = self._levels[status] = self._level_of(r)
        return level

    def _saturated(self, r: AllocationResult) -> str:
        flags = r.saturated.tolist()
        return (",".join(n for n, f in zip(self._names, flags, strict=True) if f)
                if True in flags else "")

    def parts(self, r: AllocationResult) -> StatusParts | None:
        """What the compiled writer needs to write :meth:`encode`'s bytes, or None when it
        cannot (a NUL in a text, iterations not an int: :meth:`encode` can)."""
        status, message = r.status, r.message
        try:
            fixed = self._by_status.get((type(status), status, type(message), message))
        except TypeError:  # (unhashable: not a key of it)
            fixed = None
        if fixed is not None:
            # (the usual case: _saturated inline)
            flags = r.saturated.tolist()
            if True in flags:
                sat = ",".join(n for n, f in zip(self._names, flags, strict=True) if f)
                if "\x00" in sat:
                    return None
                sat_b = sat.encode()
            else:
                sat_b = b""
            iterations = r.iterations
            if type(iterations) is not int:
                return None
            return (*fixed, sat_b, iterations,
                    0.0 if self._deterministic else r.solve_time_us)
        return self._parts(r)

    def _parts(self, r: AllocationResult) -> StatusParts | None:
        """:meth:`parts` of a status and message not seen before."""
        status = str(r.status)
        level = self._level(r, status)
        message = status + (f": {r.message}" if r.message else "")
        fixed = self._fixed.get((level, message))
        if fixed is None:
            if "\x00" in message or len(self._fixed) >= 4096:
                return None
            fixed = self._fixed[(level, message)] = (self._cdr.prefix(level, message),
                                                     status.encode())
        if ((type(r.status) is AllocationStatus or type(r.status) is str)
                and type(r.message) is str and len(self._by_status) < 4096):
            self._by_status[(type(r.status), r.status, str, r.message)] = fixed
        sat = self._saturated(r)
        iterations = r.iterations
        if type(iterations) is not int or "\x00" in sat:
            return None
        return (*fixed, sat.encode(), iterations,
                0.0 if self._deterministic else r.solve_time_us)

    def encode(self, r: AllocationResult) -> bytes:
        """``AllocationEncoder.status_msg`` serialized."""
        status = str(r.status)
        level = self._level(r, status)
        sat_s = self._saturated(r)
        solve = "0.0" if self._deterministic else f"{r.solve_time_us:.1f}"
        message = status + (f": {r.message}" if r.message else "")
        # one %-format for all the values, joined (the encoder's f-strings, same digits)
        out = self._cdr.encode_joined(level, message, _STATUS_VALUES % (
            self._strategy, status, r.total_force_n, r.unallocated_force_n, r.yaw_moment_nm,
            r.unallocated_yaw_moment_nm, sat_s, solve, r.iterations, r.slip_loss_w,
            r.driveline_loss_w, r.p_x, r.p_mu))
        if out is not None:
            return out
        # a value holding a NUL (the strategy's name): value by value
        total, unalloc, yaw, unalloc_yaw, its, slip_loss, drl_loss, p_x, p_mu = (
            _STATUS_NUMBERS % (r.total_force_n, r.unallocated_force_n, r.yaw_moment_nm,
                               r.unallocated_yaw_moment_nm, r.iterations, r.slip_loss_w,
                               r.driveline_loss_w, r.p_x, r.p_mu)).split("\x00")
        values = (self._strategy, status, total, unalloc, yaw, unalloc_yaw, sat_s, solve, its,
                  slip_loss, drl_loss, p_x, p_mu)
        return self._cdr.encode(level, message, values)
