"""The replay's per-cycle log: ``cycles.csv``, streamed, and the decimated plot series.

The row's numbers are packed each cycle, and a compiled kernel (:mod:`.rowfmt`, byte for
byte Python's ``%.6f``/``%.6g``) formats :attr:`CycleLog.BATCH` of them at a time into a
byte buffer written once per :attr:`CycleLog.CHUNK` rows; a row the kernel declines (a
number out of its exact range) is formatted with Python's ``%`` from the same numbers, and
a row of unexpected types or shapes from its record, as before.
"""

from __future__ import annotations

import csv
import math
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import numpy as np

from ..core.vehicle import FloatArray, VehicleParams
from ..pipeline_types import CycleOutputs
from .engine import CycleRecord
from .rowfmt import (
    MAX_FIELD,
    N_VALS,
    V_DEMAND,
    V_FORCE,
    V_P_MU,
    V_P_X,
    V_PER_KM,
    V_SAFE,
    V_SPEED,
    V_T,
    format_cycle_rows,
)

#: a status name longer than this is written by the Python path
_MAX_STATUS = 64


class SeriesBuffer:
    """At most ``capacity`` rows for plotting: when full, every other row is dropped and
    only every 2nd (4th, ...) new row is kept, so memory is bounded for any length."""

    def __init__(self, n_cols: int, capacity: int = 4000) -> None:
        self.data = np.empty((capacity, n_cols))
        self.n = 0
        self.stride = 1
        self._seen = 0

    def add(self, row: FloatArray) -> None:
        slot = self.slot()
        if slot is not None:
            slot[:] = row

    def slot(self) -> FloatArray | None:
        """The row to fill for the next sample, or None when the sample is not kept."""
        self._seen += 1
        if (self._seen - 1) % self.stride:
            return None
        if self.n == len(self.data):
            half = self.data[::2].copy()
            self.n = len(half)
            self.data[: self.n] = half
            self.stride *= 2
        self.n += 1
        row: FloatArray = self.data[self.n - 1]
        return row

    def rows(self) -> FloatArray:
        return self.data[: self.n]


class CycleLog:
    """Per-cycle sink: streams ``cycles.csv`` and keeps the decimated plot series."""

    #: cycles.csv rows buffered before a write (bounded memory, ~200 kB)
    CHUNK = 256
    #: rows packed before one kernel call formats them (rowfmt.format_cycle_rows)
    BATCH = 32

    def __init__(self, vehicle: VehicleParams, strategies: Sequence[str],
                 csv_path: Path | None = None, *, keep_series: bool = True) -> None:
        self.vehicle = vehicle
        self.strategies = list(strategies)
        self.names = list(vehicle.wheel_names)
        n = vehicle.n_wheels
        self._fh: IO[str] | None = None
        self._cum_m = 0.0
        self._cum_j = [0.0] * (len(self.strategies) + 1)
        self._fuel = vehicle.energy.kind == "fuel"
        self._n = n
        n_numbers = 3 + 2 * n + len(self.strategies) + 1
        self._row_format = ",".join(["%.6f", "%.6g", "%.6g", "%.6g", "%s", "%d"]
                                    + ["%.6g"] * n_numbers) + "\r\n"
        #: the formatted rows not written yet (UTF-8), and the end of what is filled
        max_row = MAX_FIELD * (n_numbers + 5) + _MAX_STATUS + 8
        self._max_row = max_row
        self._buf = np.empty(max(self.CHUNK, self.BATCH) * max_row, dtype=np.uint8)
        self._pos = 0
        #: the rows not formatted yet, by rows: rowfmt.V_*, the engine powers (strategies,
        #: then the recorded torques), the torques, the slips (all of one status)
        self._n_vals = N_VALS + len(self.strategies) + 1
        width = self._n_vals + 2 * n
        flat = np.empty(self.BATCH * width)
        self._rows = flat.reshape(self.BATCH, width)
        self._pending = 0
        #: packs a row (struct: one call; into a memoryview, cheaper for it than the array)
        self._pack_row = struct.Struct(f"={width}d").pack_into
        self._rows_mv = flat.data
        self._row_bytes = 8 * width
        #: the last status seen and its bytes (the status rarely changes between cycles)
        self._status: object = None
        self._status_bytes = np.empty(0, dtype=np.uint8)
        #: the status's bytes fit the kernel's row
        self._status_fits = True
        self.t0: float | None = None
        self._demand = math.nan
        # t, speed, demand accel, p_x, p_mu, distance, torque[n], slip[n], energy[k + 1]
        self.series = SeriesBuffer(6 + 2 * n + len(self.strategies) + 1)
        #: False: no plots will be made, so the series (and its sums) are not kept
        self.keep_series = keep_series
        if csv_path is not None:
            csv_path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = csv_path.open("w", newline="")
            csv.writer(self._fh).writerow(
                ["t_s", "speed_mps", "accel_demand_mps2", "required_force_n", "status",
                 "safe_state", "p_x", "p_mu", "consumption_per_km"]
                + [f"torque_nm_{w}" for w in self.names] + [f"slip_{w}" for w in self.names]
                + [f"engine_w_{s}" for s in self.strategies] + ["engine_w_recorded"])

    def __call__(self, rec: CycleRecord) -> None:
        if self.t0 is None:
            self.t0 = rec.t_s
        outputs = rec.outputs
        nan = math.nan
        recorded = rec.recorded
        if type(outputs) is CycleOutputs:  # (without making a lazy entry's records)
            engine = outputs.engine_ws(self.strategies)
        else:
            engine = [o.balance.engine_w if (o := outputs.get(s)) is not None else nan
                      for s in self.strategies]
        engine.append(recorded.engine_w if recorded is not None else nan)
        demand_in = rec.demand
        if demand_in is not None:
            # A demand holds until the next one (demands come at their own rate).
            self._demand = (demand_in.accel_x_mps2 if demand_in.force_n is None else nan)
        if self.keep_series:
            self._add_series(rec, engine)
        if self._fh is None:
            return
        # the row's numbers packed for the kernel, which formats BATCH rows at a time (one
        # call for them: its dispatch and its cold code once), unless not its types
        out = rec.primary
        est = out.estimate
        cmd = out.command
        status = out.allocation.status
        if status is not self._status:
            self._format_pending()  # (the rows of the last status)
            self._status = status
            self._status_bytes = np.frombuffer(str(status).encode(), dtype=np.uint8)
            self._status_fits = len(self._status_bytes) <= _MAX_STATUS
        torque, slip, safe = cmd.torque_nm, est.slip, cmd.safe_state
        n = self._n
        try:
            if ((safe is True or safe is False) and len(torque) == n and len(slip) == n
                    and self._status_fits):
                mob = out.mobility
                k = self._pending
                self._pack_row(self._rows_mv, k * self._row_bytes, rec.t_s, est.speed_mps,
                               self._demand, out.traction.total_force_n, mob.p_x, mob.p_mu,
                               out.consumption_per_km, safe, *engine, *torque.tolist(),
                               *slip.tolist())
                self._pending = k + 1
                if k + 1 == self.BATCH:
                    self._format_pending()
                return
        except (TypeError, ValueError, AttributeError, struct.error):
            pass  # not the kernel's types: the Python path formats it (or raises)
        self._format_pending()
        self._write_row(rec, engine)

    def _format_pending(self) -> None:
        """The rows packed so far into the buffer, by the kernel; a row it declines (a
        number out of its exact range) by Python's ``%`` from the same numbers."""
        count = self._pending
        if not count:
            return
        self._pending = 0
        if self._pos + count * self._max_row > len(self._buf):
            self._flush()
        n_vals, n = self._n_vals, self._n
        j = 0
        while j < count:
            pos, done = format_cycle_rows(self._buf, self._pos, self._rows[j:], count - j,
                                          self._status_bytes, n_vals, n)
            self._pos = pos
            j += done
            if j < count:
                v = self._rows[j].tolist()
                line = self._row_format % (
                    v[V_T], v[V_SPEED], v[V_DEMAND], v[V_FORCE], self._status, v[V_SAFE],
                    v[V_P_X], v[V_P_MU], v[V_PER_KM], *v[n_vals:], *v[N_VALS:n_vals])
                self._flush()
                assert self._fh is not None
                self._fh.write(line)
                j += 1

    def _add_series(self, rec: CycleRecord, engine: list[float]) -> None:
        out = rec.primary
        est = out.estimate
        dt = rec.dt_s
        speed = est.speed_mps
        cum = self._cum_j
        self._cum_m += abs(speed) * dt
        fuel = self._fuel
        isfinite = math.isfinite
        for i, p in enumerate(engine):
            if isfinite(p):
                cum[i] += dt * (max(p, 0.0) if fuel else p)
        row = self.series.slot()
        if row is not None:
            mob = out.mobility
            assert self.t0 is not None
            # one assignment of the whole row (float64 of Python floats: exact)
            row[:] = [rec.t_s - self.t0, speed, self._demand, mob.p_x, mob.p_mu, self._cum_m,
                      *out.command.torque_nm.tolist(), *est.slip.tolist(), *cum]

    def _write_row(self, rec: CycleRecord, engine: list[float]) -> None:
        """A row not of the kernel's types, formatted with Python's ``%`` (which raises
        where it cannot)."""
        out = rec.primary
        est = out.estimate
        cmd = out.command
        mob = out.mobility
        line = self._row_format % (
            rec.t_s, est.speed_mps, self._demand, out.traction.total_force_n,
            out.allocation.status, cmd.safe_state, mob.p_x, mob.p_mu, out.consumption_per_km,
            *cmd.torque_nm.tolist(), *est.slip.tolist(), *engine)
        self._flush()
        assert self._fh is not None
        self._fh.write(line)

    def _flush(self) -> None:
        if self._fh is not None and self._pos:
            self._fh.write(self._buf[:self._pos].tobytes().decode())
        self._pos = 0

    def close(self) -> None:
        if self._fh is not None:
            try:
                self._format_pending()
                self._flush()
            finally:
                self._fh.close()
                self._fh = None
