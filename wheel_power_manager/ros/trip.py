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
        self._last: PowerSample | None = None
        self.duration_s = 0.0
        self.distance_m = 0.0
        self._e = {"engine": 0.0, "input": 0.0, "output": 0.0, "slip": 0.0, "driveline": 0.0}
        self.min_p_x = math.inf
        self.min_p_mu = math.inf
        self.latest: PowerSample | None = None

    def update(self, s: PowerSample) -> None:
        vals = (s.speed_mps, s.engine_w, s.wheel_input_w, s.output_w, s.slip_loss_w,
                s.driveline_loss_w)
        if not all(math.isfinite(v) for v in vals):
            return  # a non-finite sample would poison the whole trip
        last = self._last
        if last is not None:
            dt = s.t_s - last.t_s
            if 0.0 < dt <= self.max_gap_s:
                self.duration_s += dt
                self.distance_m += abs(last.speed_mps) * dt
                for key, p in (("engine", last.engine_w), ("input", last.wheel_input_w),
                               ("output", last.output_w), ("slip", last.slip_loss_w),
                               ("driveline", last.driveline_loss_w)):
                    self._e[key] += p * dt
        if math.isfinite(s.p_x):
            self.min_p_x = min(self.min_p_x, s.p_x)
        if math.isfinite(s.p_mu):
            self.min_p_mu = min(self.min_p_mu, s.p_mu)
        if last is None or s.t_s > last.t_s:
            self._last = s
        self.latest = s

    @property
    def consumption_per_km(self) -> float:
        """Trip fuel g/km or energy Wh/km (NaN before any distance)."""
        if self.distance_m < 1e-3 or self.duration_s <= 0.0:
            return math.nan
        return consumption_per_km(self._e["engine"] / self.duration_s,
                                  self.distance_m / self.duration_s, self.energy)

    @property
    def running_gear_efficiency(self) -> float:
        """Useful output energy over wheel input energy (NaN before any input)."""
        return self._e["output"] / self._e["input"] if self._e["input"] > 1.0 else math.nan

    def values(self) -> tuple[float, ...]:
        """In TRIP_FIELDS order."""
        wh = 1.0 / 3600.0
        return (self.duration_s, self.distance_m, self._e["engine"] * wh,
                self._e["input"] * wh, self._e["output"] * wh, self._e["slip"] * wh,
                self._e["driveline"] * wh, self.consumption_per_km,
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
        s = self.latest
        if s is None:
            return OK, "no data yet"
        margin = min(s.p_x, s.p_mu)
        if not math.isfinite(margin) or margin < 0.0:
            return ERROR, "cannot move: demand resistance beyond traction capacity"
        if margin < self.mobility_warn:
            return WARN, "near the limit of mobility"
        return OK, "mobile"
