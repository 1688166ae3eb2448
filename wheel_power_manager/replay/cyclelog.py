"""The replay's per-cycle log: ``cycles.csv``, streamed, and the decimated plot series.

The row is formatted by a compiled kernel (:mod:`.rowfmt`, byte for byte Python's
``%.6f``/``%.6g``) into a byte buffer written once per :attr:`CycleLog.CHUNK` rows; a row
the kernel declines (a number out of its exact range, an unexpected type or shape) is
formatted with Python's ``%`` as before.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import numpy as np

from ..core.vehicle import FloatArray, VehicleParams
from ..pipeline_types import CycleOutputs
from .engine import CycleRecord
from .rowfmt import MAX_FIELD, N_VALS, format_cycle_row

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
        self._buf = np.empty(self.CHUNK * max_row, dtype=np.uint8)
        self._pos = 0
        self._flush_at = len(self._buf) - max_row
        #: the row's numbers for the kernel: rowfmt.V_*, then the engine powers (strategies,
        #: then the recorded torques)
        self._vals = np.empty(N_VALS + len(self.strategies) + 1)
        #: the last status seen and its bytes (the status rarely changes between cycles)
        self._status: object = None
        self._status_bytes = np.empty(0, dtype=np.uint8)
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
        if self._fh is not None:
            self._write_row(rec, engine)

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
        out = rec.primary
        est = out.estimate
        cmd = out.command
        mob = out.mobility
        status = out.allocation.status
        if status is not self._status:
            self._status = status
            self._status_bytes = np.frombuffer(str(status).encode(), dtype=np.uint8)
        if self._pos > self._flush_at:
            self._flush()
        torque, slip, safe = cmd.torque_nm, est.slip, cmd.safe_state
        n = self._n
        pos = -1
        try:
            if ((safe is True or safe is False) and len(torque) == n and len(slip) == n
                    and len(self._status_bytes) <= _MAX_STATUS):
                vals = self._vals
                vals[:] = (rec.t_s, est.speed_mps, self._demand, out.traction.total_force_n,
                           mob.p_x, mob.p_mu, out.consumption_per_km, safe, *engine)
                pos = format_cycle_row(self._buf, self._pos, vals, self._status_bytes, torque,
                                       slip)
        except (TypeError, ValueError):  # not the kernel's types: the Python path formats it
            pos = -1
        if pos >= 0:
            self._pos = pos
            return
        line = self._row_format % (
            rec.t_s, est.speed_mps, self._demand, out.traction.total_force_n, status,
            safe, mob.p_x, mob.p_mu, out.consumption_per_km, *torque.tolist(),
            *slip.tolist(), *engine)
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
                self._flush()
            finally:
                self._fh.close()
                self._fh = None
