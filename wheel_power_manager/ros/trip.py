"""Trip accounting for the power monitor: energies integrated over the run, distance,
consumption per km and the mobility margins (design.md eq. 1/8 and 24–26 over time).

Plain Python on purpose (no ROS), so the composed node feeds it in-process and the
standalone node feeds it from topics with the same arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..core.efficiency import consumption_per_km
from ..core.vehicle import EnergySource
from ..diagnostics import ERROR, OK, WARN, Diagnostic

TRIP_FIELDS = ("duration_s", "distance_m", "engine_energy_wh", "wheel_input_energy_wh",
               "output_energy_wh", "slip_loss_wh", "driveline_loss_wh",
               "consumption_per_km", "running_gear_efficiency", "min_p_x", "min_p_mu")


@dataclass(frozen=True)
class PowerSample:
    t_s: float
    speed_mps: float
    engine_w: float
    wheel_input_w: float
    output_w: float
    slip_loss_w: float
    driveline_loss_w: float
    p_x: float
    p_mu: float


class TripMonitor:
    """Integrates power samples (rectangle rule on the previous sample, gaps longer than
    ``max_gap_s`` not integrated: a pause is not driving)."""

    def __init__(self, energy: EnergySource, *, mobility_warn: float = 0.1,
                 max_gap_s: float = 0.5) -> None:
        self.energy = energy
        self.mobility_warn = mobility_warn
        self.max_gap_s = max_gap_s
        self.reset()

    def reset(self) -> None:
        # The previous sample (the rectangle rule integrates it) and the latest one, as
        # plain floats: the replay feeds every cycle through :meth:`add` without building a
        # PowerSample.
        # The previous sample is the latest one as it was when its time was new: a tuple
        # (t, speed, engine, input, output, slip loss, driveline loss, p_x, p_mu), kept by
        # reference (no per-field stores).
        self._last: tuple[float, ...] | None = None
        self._latest: tuple[float, ...] | None = None
        self.duration_s = 0.0
        self.distance_m = 0.0
        self._e_engine = self._e_input = self._e_output = 0.0
        self._e_slip = self._e_driveline = 0.0
        self.min_p_x = math.inf
        self.min_p_mu = math.inf

    @property
    def latest(self) -> PowerSample | None:
        """The latest finite sample."""
        return None if self._latest is None else PowerSample(*self._latest)

    def update(self, s: PowerSample) -> None:
        self.add(s.t_s, s.speed_mps, s.engine_w, s.wheel_input_w, s.output_w, s.slip_loss_w,
                 s.driveline_loss_w, s.p_x, s.p_mu)

    def add(self, t_s: float, speed_mps: float, engine_w: float, wheel_input_w: float,
            output_w: float, slip_loss_w: float, driveline_loss_w: float, p_x: float,
            p_mu: float) -> None:
        """:meth:`update` with the sample's fields as arguments."""
        isf = math.isfinite
        if not (isf(speed_mps) and isf(engine_w) and isf(wheel_input_w) and isf(output_w)
                and isf(slip_loss_w) and isf(driveline_loss_w)):
            return  # a non-finite sample would poison the whole trip
        last = self._last
        if last is not None:
            dt = t_s - last[0]
            if 0.0 < dt <= self.max_gap_s:
                self.duration_s += dt
                self.distance_m += abs(last[1]) * dt
                self._e_engine += last[2] * dt
                self._e_input += last[3] * dt
                self._e_output += last[4] * dt
                self._e_slip += last[5] * dt
                self._e_driveline += last[6] * dt
        if isf(p_x) and p_x < self.min_p_x:
            self.min_p_x = p_x
        if isf(p_mu) and p_mu < self.min_p_mu:
            self.min_p_mu = p_mu
        latest = self._latest = (t_s, speed_mps, engine_w, wheel_input_w, output_w,
                                 slip_loss_w, driveline_loss_w, p_x, p_mu)
        if last is None or t_s > last[0]:
            self._last = latest

    @property
    def consumption_per_km(self) -> float:
        """Trip fuel g/km or energy Wh/km (NaN before any distance)."""
        if self.distance_m < 1e-3 or self.duration_s <= 0.0:
            return math.nan
        return consumption_per_km(self._e_engine / self.duration_s,
                                  self.distance_m / self.duration_s, self.energy)

    @property
    def running_gear_efficiency(self) -> float:
        """Useful output energy over wheel input energy (NaN before any input)."""
        return self._e_output / self._e_input if self._e_input > 1.0 else math.nan

    def values(self) -> tuple[float, ...]:
        """In TRIP_FIELDS order."""
        wh = 1.0 / 3600.0
        return (self.duration_s, self.distance_m, self._e_engine * wh,
                self._e_input * wh, self._e_output * wh, self._e_slip * wh,
                self._e_driveline * wh, self.consumption_per_km,
                self.running_gear_efficiency,
                self.min_p_x if math.isfinite(self.min_p_x) else math.nan,
                self.min_p_mu if math.isfinite(self.min_p_mu) else math.nan)

    def diagnostics(self) -> list[Diagnostic]:
        unit = "g/km" if self.energy.kind == "fuel" else "Wh/km"
        trip = Diagnostic("trip", OK, f"{self.distance_m:.0f} m, "
                          f"{self.consumption_per_km:.1f} {unit}",
                          tuple((k, f"{v:.6g}") for k, v in zip(TRIP_FIELDS, self.values(),
                                                                  strict=True)))
        s = self.latest
        level, msg = self._mobility()
        if s is None:
            return [trip, Diagnostic("mobility", level, msg)]
        mob = Diagnostic("mobility", level, msg, (("p_x", f"{s.p_x:.4f}"),
                                                  ("p_mu", f"{s.p_mu:.4f}")))
        return [trip, mob]

    def levels(self) -> tuple[tuple[str, int], ...]:
        """The levels :meth:`diagnostics` would report, without formatting them (checked
        every cycle; the report itself is built only when it goes out)."""
        return (("trip", OK), ("mobility", self._mobility()[0]))

    def _mobility(self) -> tuple[int, str]:
        s = self._latest
        if s is None:
            return OK, "no data yet"
        margin = min(s[7], s[8])
        if not math.isfinite(margin) or margin < 0.0:
            return ERROR, "cannot move: demand resistance beyond traction capacity"
        if margin < self.mobility_warn:
            return WARN, "near the limit of mobility"
        return OK, "mobile"
