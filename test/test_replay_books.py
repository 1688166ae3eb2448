"""The replay's compiled bookkeeping against the Python forms it replaces: the cycles.csv
number formatting (rowfmt) against Python's ``%``, the meter kernels against the Python
meter, the engine's one-call cycle sums against the separate kernels, and the record
builders against the records' own ``__init__``."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from replay_helpers import MCAP

from wheel_power_manager.config import load_vehicle
from wheel_power_manager.core.efficiency import PowerBalance
from wheel_power_manager.core.types import AllocationStatus
from wheel_power_manager.core.vehicle import EnergySource
from wheel_power_manager.replay import kernels, rowfmt
from wheel_power_manager.replay.engine import balance_record
from wheel_power_manager.replay.metrics import (
    MAX_EVENTS,
    EnergyMeter,
    EnergyTotals,
    MobilityEvent,
    MobilityTracker,
    PackedEnergyMeter,
    SlipTracker,
)

VEHICLE = load_vehicle("man_10t_8x8")


def _g6(x: float) -> str | None:
    buf = np.zeros(64, dtype=np.uint8)
    end = rowfmt.put_g6(buf, 0, x)
    return None if end < 0 else buf[:end].tobytes().decode()


def _f6(x: float) -> str | None:
    buf = np.zeros(64, dtype=np.uint8)
    end = rowfmt.put_f6(buf, 0, x)
    return None if end < 0 else buf[:end].tobytes().decode()


def _g6_cases(rng: np.random.Generator) -> list[float]:
    xs = list(rng.standard_normal(20000) * 10.0 ** rng.integers(-18, 7, 20000))
    xs += [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e5, 1e6, 999999.5,
           999999.4999, 9.999995, 9.9999949, 1e-4, 9.999995e-5, 1e-5, 0.5, 1.5, 2.5,
           123456.5, 123457.5, 1e-17, 5e-324, 1.7e308, 3.0, 100.0]
    for _ in range(4000):
        # values on and around the ties between two six-digit numbers
        d, e = int(rng.integers(100000, 1000000)), int(rng.integers(-12, 6))
        v = (d + 0.5) * 10.0 ** (e - 5)
        xs += [v, float(np.nextafter(v, 0.0)), float(np.nextafter(v, 10.0 * v)), -v,
               d * 10.0 ** (e - 5)]
    xs += [float(x) for x in rng.integers(1, 10**7, 4000)]  # integer ties at 7 digits
    return xs


def test_g6_is_pythons_format_or_declines() -> None:
    xs = _g6_cases(np.random.default_rng(11))
    declined = 0
    for x in xs:
        got = _g6(x)
        if got is None:
            declined += 1
            # only out of the exact range
            assert not (1e-17 <= abs(x) < 1e6), x
        else:
            assert got == "%.6g" % x, x  # noqa: UP031 (the form the log used)
    assert declined < len(xs) // 5


def test_f6_is_pythons_format_or_declines() -> None:
    rng = np.random.default_rng(12)
    xs = list(rng.uniform(-2e9, 2e9, 20000)) + list(1.7e9 + rng.uniform(0.0, 1e3, 20000))
    xs += list(rng.uniform(0.0, 30.0, 20000)) + [(k + 0.5) / 1e6 for k in
                                                 rng.integers(0, 10**12, 5000)]
    xs += [k / 64 + 1.6e9 for k in range(5000)]
    xs += [0.0, -0.0, 1e-7, 5e-7, 1.5e-6, 2.5e-6, -5e-7, math.nan, math.inf, -math.inf]
    for x in xs:
        got = _f6(float(x))
        if got is None:
            assert abs(x) >= 4.5e9, x
        else:
            assert got == "%.6f" % x, x  # noqa: UP031 (the form the log used)
    assert _f6(5e9) is None  # beyond the exact range: the caller formats it


def test_row_kernel_is_the_row_format() -> None:
    rng = np.random.default_rng(13)
    n, k = 8, 3
    fmt = ",".join(["%.6f", "%.6g", "%.6g", "%.6g", "%s", "%d"]
                   + ["%.6g"] * (3 + 2 * n + k)) + "\r\n"
    buf = np.zeros(4096, dtype=np.uint8)
    for i in range(300):
        torque = rng.normal(0.0, 800.0, n)
        slip = rng.normal(0.0, 0.05, n)
        slip[i % n] = math.nan if i % 3 == 0 else 0.0
        engine = rng.normal(0.0, 5e4, k)
        t = 1.7e9 + 0.01 * i
        speed, demand, force = rng.normal(5.0, 3.0), rng.normal(), rng.normal(0.0, 1e4)
        p_x, p_mu, per_km = rng.uniform(), math.inf if i % 7 == 0 else rng.uniform(), 400.0
        safe = bool(i % 2)
        status = ("optimal", "saturated", "fallback", "baseline")[i % 4]
        vals = np.array([t, speed, demand, force, p_x, p_mu, per_km, safe, *engine])
        start = 7 * i
        end = rowfmt.format_cycle_row(buf, start, vals,
                                      np.frombuffer(status.encode(), dtype=np.uint8),
                                      torque, slip)
        want = fmt % (t, speed, demand, force, status, safe, p_x, p_mu, per_km,
                      *torque.tolist(), *slip.tolist(), *engine.tolist())
        assert buf[start:end].tobytes().decode() == want
    vals[0] = 1e12  # out of the exact range: declined
    assert rowfmt.format_cycle_row(buf, 0, vals, np.zeros(1, dtype=np.uint8), torque,
                                   slip) == -1



def test_a_batch_of_rows_is_the_rows_one_by_one() -> None:
    """format_cycle_rows: each row as format_cycle_row writes it, one after another; it
    stops at a row declined (the rows before it written, the position after them)."""
    rng = np.random.default_rng(17)
    n, k = 8, 3
    n_vals = rowfmt.N_VALS + k
    rows = np.empty((40, n_vals + 2 * n))
    for i, row in enumerate(rows):
        row[:rowfmt.N_VALS] = (1.7e9 + 0.01 * i, rng.normal(5.0, 3.0), rng.normal(),
                               rng.normal(0.0, 1e4), rng.uniform(), rng.uniform(), 400.0,
                               float(i % 2))
        row[rowfmt.N_VALS:] = rng.normal(0.0, 800.0, k + 2 * n)
    status = np.frombuffer(b"saturated", dtype=np.uint8)
    want = np.zeros(1 << 16, dtype=np.uint8)
    ends = [5]
    for row in rows:
        ends.append(rowfmt.format_cycle_row(want, ends[-1], row[:n_vals], status,
                                            row[n_vals:n_vals + n], row[n_vals + n:]))
    buf = np.zeros(1 << 16, dtype=np.uint8)
    assert rowfmt.format_cycle_rows(buf, 5, rows, len(rows), status, n_vals, n) == (
        ends[-1], len(rows))
    assert buf[5:ends[-1]].tobytes() == want[5:ends[-1]].tobytes()
    rows[23, rowfmt.V_FORCE] = 1e12  # out of the exact range: declined
    buf[:] = 0
    assert rowfmt.format_cycle_rows(buf, 5, rows, len(rows), status, n_vals, n) == (
        ends[23], 23)
    assert buf[5:ends[23]].tobytes() == want[5:ends[23]].tobytes()
    assert rowfmt.format_cycle_rows(buf, 5, rows[24:], 3, status, n_vals, n)[1] == 3

def _balances(rng: np.random.Generator, count: int) -> list[PowerBalance]:
    out = []
    for i in range(count):
        v = rng.normal(0.0, 2e4, 9)
        if i % 5 == 0:
            v[0] = -abs(v[0])  # braking: no traction-phase sums
        if i % 11 == 0:
            v[6] = -0.0
        if i % 13 == 0:
            v[6] = math.nan
        out.append(PowerBalance(*v.tolist()))
    return out


def _python_meter(energy: EnergySource, rows: list[tuple[float, float, PowerBalance,
                                                     AllocationStatus | None, bool, float]]
                  ) -> EnergyTotals:
    """EnergyMeter.add as it was written in Python (the oracle)."""
    electric = energy.kind == "electric"
    a = [0.0] * 9
    c = [0, 0, 0, 0]
    for dt, speed, b, status, safe, unmet in rows:
        source = b.engine_w if electric else max(b.engine_w, 0.0)
        a[0] += dt
        a[1] += dt * abs(speed)
        a[2] += dt * source
        if b.wheel_input_w > 0.0:
            a[3] += dt * b.wheel_input_w
            a[4] += dt * b.output_w
            a[5] += dt * b.slip_loss_w
            a[6] += dt * b.driveline_loss_w
        a[7] += dt * b.rolling_loss_w
        if math.isfinite(unmet):
            a[8] += dt * abs(unmet * speed)
        c[0] += 1
        if status is not None and status is not AllocationStatus.OPTIMAL:
            if status == AllocationStatus.SATURATED:
                c[1] += 1
            elif status == AllocationStatus.FALLBACK:
                c[2] += 1
        if safe:
            c[3] += 1
    return EnergyTotals(*a, *c)


def _same(a: EnergyTotals, b: EnergyTotals) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y))
               for x, y in zip(dataclasses.astuple(a), dataclasses.astuple(b), strict=True))


@pytest.mark.parametrize("kind", ["fuel", "electric"])
def test_meters_equal_the_python_meter(kind: str) -> None:
    rng = np.random.default_rng(14)
    energy = dataclasses.replace(VEHICLE.energy, kind=kind)
    statuses = [AllocationStatus.OPTIMAL, AllocationStatus.SATURATED,
                AllocationStatus.FALLBACK, AllocationStatus.BASELINE, None]
    rows = [(0.01, float(rng.normal(3.0, 5.0)), b, statuses[i % 5], i % 7 == 0,
             math.nan if i % 17 == 0 else float(rng.normal(0.0, 500.0)))
            for i, b in enumerate(_balances(rng, 1000))]  # several CHUNKs and a part
    want = _python_meter(energy, rows)
    for meter in (EnergyMeter(energy), PackedEnergyMeter(energy)):
        for dt, speed, b, status, safe, unmet in rows:
            meter.add(dt, speed, b, status, safe, unmet)
        assert _same(meter.result(), want), type(meter)
        assert _same(meter.result(), want)  # reading twice adds nothing
    assert want.cycles == 1000 and want.saturated_cycles == 200 and want.safe_state_cycles


def test_cycle_books_equals_the_separate_kernels() -> None:
    rng = np.random.default_rng(15)
    v = VEHICLE
    n = v.n_wheels
    rolling = np.full(n, 0.012)
    eta = v.energy.transmission_efficiency
    k = 2  # strategies
    ws = np.zeros((kernels.N_WORKSPACE + k, max(n, kernels.N_METER, kernels.N_PARAMS,
                                                 kernels.N_METER_ROW * k)))
    for row, values in ((kernels.W_RADIUS, v.rolling_radius_m), (kernels.W_ROLLING, rolling),
                        (kernels.W_EFF_POS, v.efficiency_positive),
                        (kernels.W_EFF_NEG, v.efficiency_negative)):
        ws[row, :n] = values
    ws[kernels.W_PARAMS, :kernels.N_PARAMS] = (0.01, eta, 0.0, 0.2, n, k)
    slips = SlipTracker(v.wheel_names)
    meter = PackedEnergyMeter(v.energy)
    strategy_meters = [PackedEnergyMeter(v.energy) for _ in range(k)]
    filled = 0
    for cycle, b in enumerate(_balances(rng, 400)):
        # the strategies' slots: both, one (the other slot empty), in either order
        order = [[0, 1], [1, 0], [1]][cycle % 3]
        x: list[float] = []
        for i in order:
            speed_i, unmet = float(rng.normal(4.0, 3.0)), float(rng.normal(0.0, 300.0))
            x += (float(i), speed_i, b.engine_w, b.wheel_input_w, b.output_w, b.slip_loss_w,
                  b.driveline_loss_w, b.rolling_loss_w, unmet)
            strategy_meters[i].add(0.01, speed_i, b, None, False, unmet)
        x += [-1.0] + [0.0] * (kernels.N_METER_ROW - 1) if len(order) < k else []
        ws[kernels.W_INPUT, :kernels.N_METER_ROW * k] = x
        held = rng.normal(0.0, 900.0, n)
        if cycle % 6 == 0:
            held[cycle % n] = math.nan
        radius = v.rolling_radius_m * (1.0 + rng.normal(0.0, 0.01, n))
        slip = rng.normal(0.0, 0.2, n)
        slip[(3 * cycle) % n] = math.nan
        loads = rng.uniform(1e4, 2e4, n)
        valid = rng.uniform(size=n) > 0.1
        speed = float(rng.normal(5.0, 2.0))
        fresh = cycle % 9 != 0
        ws[kernels.W_HELD, :n] = held
        got = kernels.cycle_books(ws, v.driven, fresh, radius, slip, loads, speed, slip, valid)
        want_b = np.empty(kernels.N_BALANCE)
        want = fresh and kernels.recorded_balance(
            held, v.driven, radius, v.rolling_radius_m, slip, loads, rolling, speed,
            v.efficiency_positive, v.efficiency_negative, eta, kernels.EPS_W, want_b)
        assert got == want
        if want:
            filled += 1
            assert np.array_equal(ws[kernels.W_BALANCE, :kernels.N_BALANCE], want_b)
            meter.add(0.01, speed, balance_record(want_b.tolist()))
        slips.add(0.01, slip, valid)
    assert 0 < filled < 400
    assert np.array_equal(ws[kernels.W_METER, :kernels.N_METER], meter.sums)
    for i in range(k):
        row = ws[kernels.W_STRATEGY + i, :kernels.N_METER]
        assert np.array_equal(row, strategy_meters[i].sums, equal_nan=True)
    # strategy 0 is in two cycles of three, strategy 1 in every one
    assert ws[kernels.W_STRATEGY, 9] == 267 and ws[kernels.W_STRATEGY + 1, 9] == 400
    assert np.array_equal(ws[kernels.W_SLIP:kernels.W_SLIP + kernels.N_SLIP_STATE, :n],
                          slips.state)


def test_balance_record_is_the_record_powerbalance_makes() -> None:
    assert "__post_init__" not in vars(PowerBalance)  # new_record would skip one
    values = [float(i) + 0.5 for i in range(9)]
    got = balance_record(values)
    assert type(got) is PowerBalance
    assert list(vars(got)) == [f.name for f in dataclasses.fields(PowerBalance)]
    assert got == PowerBalance(*values)


def test_cycles_csv_rows_the_kernel_declines_are_formatted_by_python(tmp_path: Path) -> None:
    from wheel_power_manager.io.bag_replay import ReplayOptions, run_replay
    from wheel_power_manager.replay import cyclelog

    opts = ReplayOptions(bags=(str(MCAP),), start_s=6.0, duration_s=1.0, plots=False,
                         baselines=(), record_inputs=False, record_outputs=False)
    fast = tmp_path / "fast"
    run_replay(dataclasses.replace(opts, out_dir=str(fast)))

    calls = []

    def decline(buf: np.ndarray, pos: int, rows: np.ndarray, count: int, status: np.ndarray,
                n_vals: int, n: int) -> tuple[int, int]:
        """Every other call declines its first row; the others write one row and decline
        the next (so rows of every kind go both ways)."""
        calls.append(1)
        if len(calls) % 2:
            return pos, 0
        return rowfmt.format_cycle_rows(buf, pos, rows, 1, status, n_vals, n)

    mp = pytest.MonkeyPatch()
    mp.setattr(cyclelog, "format_cycle_rows", decline)
    try:
        slow = tmp_path / "slow"
        run_replay(dataclasses.replace(opts, out_dir=str(slow)))
    finally:
        mp.undo()
    assert len(calls) > 50
    a = (fast / "report" / "cycles.csv").read_bytes()
    assert a == (slow / "report" / "cycles.csv").read_bytes() and a.count(b"\r\n") > 50


class _OldTrip:
    """TripMonitor.add's integration as it was written with one attribute per field."""

    def __init__(self, max_gap_s: float) -> None:
        self.max_gap_s = max_gap_s
        self.has_last = False
        self.last = (0.0,) * 7
        self.sums = [0.0] * 7  # duration, distance, engine, input, output, slip, driveline
        self.min_p_x = self.min_p_mu = math.inf
        self.latest: tuple[float, ...] | None = None

    def add(self, *s: float) -> None:
        if not all(math.isfinite(x) for x in s[1:7]):
            return
        if self.has_last:
            dt = s[0] - self.last[0]
            if 0.0 < dt <= self.max_gap_s:
                self.sums[0] += dt
                self.sums[1] += abs(self.last[1]) * dt
                for i in range(2, 7):
                    self.sums[i] += self.last[i] * dt
        if math.isfinite(s[7]) and s[7] < self.min_p_x:
            self.min_p_x = s[7]
        if math.isfinite(s[8]) and s[8] < self.min_p_mu:
            self.min_p_mu = s[8]
        if not self.has_last or s[0] > self.last[0]:
            self.has_last = True
            self.last = s[:7]
        self.latest = s


@pytest.mark.parametrize("kind", ["fuel", "electric"])
def test_trip_monitor_integrates_as_before(kind: str) -> None:
    """The trip against the integration as written with one attribute per field, bit for
    bit: the sums, the minima, the latest sample and the values (consumption per km by
    core.efficiency, the running gear's efficiency)."""
    from wheel_power_manager.core.efficiency import consumption_per_km
    from wheel_power_manager.ros.trip import PowerSample, TripMonitor

    energy = dataclasses.replace(VEHICLE.energy, kind=kind)
    rng = np.random.default_rng(16)
    trip, old = TripMonitor(energy), _OldTrip(0.5)
    assert trip.latest is None and math.isnan(trip.values()[7])
    t = 100.0
    for i in range(3000):
        # forward steps, repeats, steps back, gaps longer than max_gap_s
        t += [0.01, 0.0, -0.02, 0.7, 0.013][i % 5] if i % 3 else 0.01
        s = [t, *rng.normal(0.0, 1e4, 6).tolist(), float(rng.uniform(-0.1, 1.0)),
             float(rng.uniform(-0.1, 1.0))]
        if i % 29 == 0:
            s[1 + i % 6] = math.nan
        if i % 31 == 0:
            s[7] = math.inf
        trip.add(*s)
        old.add(*s)
    wh = 1.0 / 3600.0
    assert (trip.duration_s, trip.distance_m) == (old.sums[0], old.sums[1])
    values = trip.values()
    assert values[2:7] == tuple(x * wh for x in old.sums[2:7])
    assert (trip.min_p_x, trip.min_p_mu) == (old.min_p_x, old.min_p_mu)
    assert old.latest is not None and trip.latest == PowerSample(*old.latest)
    assert trip.duration_s > 1.0
    dur, dist = old.sums[0], old.sums[1]
    per_km = consumption_per_km(old.sums[2] / dur, dist / dur, energy)
    eff = old.sums[4] / old.sums[3] if old.sums[3] > 1.0 else math.nan
    assert values[7] == per_km or (math.isnan(values[7]) and math.isnan(per_km))
    assert values[8] == eff or (math.isnan(values[8]) and math.isnan(eff))
    assert values[9:] == (old.min_p_x, old.min_p_mu)
    assert all(type(v) is float for v in values)
    # a positive mean engine power and a distance: a finite consumption to compare
    trip.reset()
    old = _OldTrip(0.5)
    for i in range(200):
        s = [0.01 * i, 5.0 + 0.01 * i, 2e4 - 3.0 * i, 1.5e4, 1.2e4, 1e3, 5e2, 0.5, 0.6]
        trip.add(*s)
        old.add(*s)
    per_km = consumption_per_km(old.sums[2] / old.sums[0], old.sums[1] / old.sums[0], energy)
    assert trip.values()[7] == per_km > 0.0
    assert trip.values()[8] == old.sums[4] / old.sums[3]


def test_mobility_events_open_track_and_close() -> None:
    """An event opens below the margin or on saturation, keeps its extremes while open
    (non-finite indices count as recovered, a non-finite shortfall as none), and is
    recorded when every index recovers; the number kept is capped, the count is not."""
    t = MobilityTracker(margin=0.1)
    t.add(0.0, 0.5, 0.5, False, 100.0)
    t.add(0.01, 0.05, 0.5, False, 10.0)
    t.add(0.02, 0.08, 0.02, False, math.nan)
    t.add(0.03, math.nan, 0.5, True, -30.0)
    t.add(0.04, 0.5, 0.5, False, 0.0)
    assert t.events == [MobilityEvent(0.01, 0.03, 0.05, 0.02, 30.0)]
    assert t.count == 1
    t.add(0.05, 0.01, 0.5, False, 1.0)
    t.finish()  # (an event open at the end is closed by finish)
    assert t.events[-1] == MobilityEvent(0.05, 0.05, 0.01, 0.5, 1.0)
    for k in range(2 * MAX_EVENTS):
        t.add(1.0 + k, 0.0 if k % 2 == 0 else 1.0, 1.0, False, 0.0)
    assert len(t.events) == MAX_EVENTS
    assert t.count == 2 + MAX_EVENTS
