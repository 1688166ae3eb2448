"""Drivelines: what turns a command into torques at the wheels, and what it loses.

Both kinds expose ``torque(omega_radps, dt_s) -> wheel torque`` (called before each plant
step with the wheel speeds at the start of the step) and ``book(omega_mid_radps, dt_s)``
(called after it with the mid-step speeds), and keep :class:`DrivelineBooks`:
``source_j = wheel_j + branch_loss_j + internal_j`` exactly.

Branch efficiencies (design.md eq. 9, 14): a branch delivering power to its wheel
(P > 0) passes η⁺ of it; a branch driven back by its wheel (P < 0, circulating power or
regeneration) returns η⁻ of it.  So at the wheel ``T_w = η⁺ T_b`` when ``T_b ω ≥ 0`` and
``T_w = T_b / η⁻`` otherwise (T_b = torque on the driveline side of the branch).

Mechanical driveline ("standard production", referred to wheel level — no gear ratios):
engine torque → transfer case with an inter-axle unit among the driven axles → an
inter-wheel unit per axle.  Each unit is

- ``open``: equal torque split, speeds free;
- ``lsd``: Chrono's SimpleDrivelineXWD Torsen-like bias: the bias ratio is 1 for
  Δω ≤ 0.25 rad/s, rises linearly to ``max_bias`` at 0.5 rad/s; the slower side gets
  bias/(1+bias).  For N outputs each output j with speed deviation d_j from the mean gets
  weight ``bias(2|d_j|)^(∓1/2)`` (slower +), which is exactly the 2-way rule for N = 2;
- ``locked``: a kinematic constraint, realised as a stiff torsional coupling with damping
  between each output and the mean of the outputs (k = 2e6 N·m/rad: 2.5 mrad wind-up at
  5 kN·m, so the speeds are equal to within a transient).  A radius or load difference
  then winds the coupling up until the tyres' slips absorb the kinematic discrepancy —
  the circulating power, with one branch in negative flow.

The carrier speed of a symmetric unit is the mean of its outputs, so the input power is
``T_in · mean(ω_driven)``; what does not reach the branches (LSD friction, coupling
damping and wind-up energy) is ``internal_j``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from ..core.vehicle import FloatArray, VehicleParams
from ..errors import InputError

UnitKind = Literal["open", "locked", "lsd"]
UNIT_KINDS: tuple[str, ...] = ("open", "locked", "lsd")
LOCK_STIFFNESS_NMPRAD = 2.0e6
LOCK_DAMPING_NMSPRAD = 1.0e4
BIAS_DW_LO_RADPS = 0.25
BIAS_DW_HI_RADPS = 0.5
#: plant steps between refreshes of the mechatronic power-limit bounds
LIMIT_EVERY = 5
#: engine governor referred to wheel level: full torque up to GOVERNOR_RATIO × the no-slip
#: wheel speed V/r (the engine's 2200 rpm cut-off over a ~1630 rpm operating point in the
#: gear an automatic box picks for V), none at 1.1 × that; never below GOVERNOR_MIN_RADPS
GOVERNOR_RATIO = 1.35
GOVERNOR_MIN_RADPS = 3.0


class DrivelineBooks:
    """Energy lost (or, transiently, stored as wind-up) inside the units, J: LSD friction
    and the locking couplings.  The branch losses are :func:`branch_loss_j` of the plant's
    per-wheel positive and negative wheel energies."""

    __slots__ = ("internal_j",)

    def __init__(self) -> None:
        self.internal_j = 0.0


def branch_loss_j(vehicle: VehicleParams, wheel_pos_j: FloatArray,
                  wheel_neg_j: FloatArray) -> float:
    """Σ E⁺_i (1/η⁺_i − 1) + Σ |E⁻_i| (1 − η⁻_i), J: exact when each step's flow has one
    sign per wheel, which the per-step split of the plant's books guarantees."""
    return float(np.sum(wheel_pos_j * (1.0 / vehicle.efficiency_positive - 1.0))
                 + np.sum(-wheel_neg_j * (1.0 - vehicle.efficiency_negative)))


class Driveline(Protocol):
    books: DrivelineBooks

    def torque(self, omega_radps: FloatArray, dt_s: float) -> FloatArray: ...
    def book(self, omega_mid_radps: FloatArray, dt_s: float) -> None: ...


def _wheel_from_branch(tb: FloatArray, omega: FloatArray, eta_pos: FloatArray,
                       inv_eta_neg: FloatArray) -> FloatArray:
    return np.asarray(tb * np.where(tb * omega >= 0.0, eta_pos, inv_eta_neg), dtype=float)


class MechatronicDriveline:
    """Individually driven wheels: each follows its torque command with a first-order lag
    ``tau_s`` and stays inside its torque and power limits."""

    def __init__(self, vehicle: VehicleParams, tau_s: float = 0.02) -> None:
        if not tau_s > 0.0:
            raise InputError(f"MechatronicDriveline: tau_s must be > 0, got {tau_s}")
        self.vehicle = vehicle
        self.tau_s = tau_s
        n = vehicle.n_wheels
        self._max = np.where(vehicle.driven, vehicle.max_torque_nm, 0.0)
        self._min = np.where(vehicle.driven, vehicle.min_torque_nm, 0.0)
        self._pmax = vehicle.max_power_w
        self._ep = vehicle.efficiency_positive
        self._en = vehicle.efficiency_negative
        self.command_nm = np.zeros(n)
        self.actual_nm = np.zeros(n)
        self.books = DrivelineBooks()
        self._alpha_dt = -1.0
        self._alpha = 0.0
        self._limit_k = 0
        self._lo = self._min
        self._hi = self._max

    def set_command(self, torque_nm: FloatArray) -> None:
        """New torque set-points (N·m at the wheel); non-finite entries are taken as 0."""
        t = np.asarray(torque_nm, dtype=float)
        if t.shape != self.command_nm.shape:
            raise InputError(f"torque command has shape {t.shape}, expected "
                             f"{self.command_nm.shape}")
        self.command_nm = np.clip(np.where(np.isfinite(t), t, 0.0), self._min, self._max)
        self._limit_k = 0  # new set-point: recompute the power bounds on the next step

    def torque(self, omega_radps: FloatArray, dt_s: float) -> FloatArray:
        if dt_s != self._alpha_dt:
            self._alpha = float(1.0 - np.exp(-dt_s / self.tau_s))
            self._alpha_dt = dt_s
        # The power limit |T ω| ≤ P_max moves with ω, which changes little in a few ms:
        # refresh the bounds every LIMIT_EVERY steps instead of every step.
        if self._limit_k <= 0:
            lim = self._pmax / np.maximum(np.abs(omega_radps), 1e-3)
            self._lo = np.maximum(self._min, -lim)
            self._hi = np.minimum(self._max, lim)
            self._limit_k = LIMIT_EVERY
        self._limit_k -= 1
        t = self.actual_nm + self._alpha * (self.command_nm - self.actual_nm)
        self.actual_nm = np.minimum(np.maximum(t, self._lo), self._hi)
        return self.actual_nm

    def book(self, omega_mid_radps: FloatArray, dt_s: float) -> None:
        """Nothing inside: the branch losses follow from the plant's per-wheel energies."""


@dataclass(frozen=True)
class MechanicalConfig:
    """Which unit sits where.  ``max_bias`` is the LSD bias ratio (Chrono XWD: 2.0)."""

    interaxle: UnitKind = "open"
    interwheel: UnitKind = "lsd"
    max_bias: float = 2.0

    def __post_init__(self) -> None:
        for name in ("interaxle", "interwheel"):
            if getattr(self, name) not in UNIT_KINDS:
                raise InputError(f"MechanicalConfig.{name} must be one of {UNIT_KINDS}, got "
                                 f"{getattr(self, name)!r}")
        if not self.max_bias >= 1.0:
            raise InputError(f"MechanicalConfig.max_bias must be >= 1, got {self.max_bias}")

    @property
    def label(self) -> str:
        return f"{self.interaxle}-axle/{self.interwheel}-wheel"


def _bias(dw_abs: FloatArray, max_bias: float) -> FloatArray:
    ramp = np.minimum(np.maximum((dw_abs - BIAS_DW_LO_RADPS)
                                 * (1.0 / (BIAS_DW_HI_RADPS - BIAS_DW_LO_RADPS)), 0.0), 1.0)
    return np.asarray(1.0 + (max_bias - 1.0) * ramp, dtype=float)


class MechanicalDriveline:
    """Engine torque through the transfer case and differentials (see module docstring).

    ``set_input_torque(T, V)`` takes the engine torque referred to wheel level (N·m, the sum
    of the wheel torques an ideal open driveline would deliver), limited so the input power
    stays within the sum of the wheels' power ratings and cut by the engine governor when
    the carrier (engine) speed runs away from the vehicle speed ``V`` — a spinning wheel
    behind an open differential takes the engine to its governed speed, not beyond.  The
    shafts have no inertia of their own (a spinning wheel's spin-up is resisted by its own
    inertia and the governor only).  The hot path is written out per
    unit kind over the arrays of driven axles (left wheels, right wheels).
    """

    def __init__(self, vehicle: VehicleParams, config: MechanicalConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = config or MechanicalConfig()
        axles = np.flatnonzero([a.driven for a in vehicle.axles])
        self._na = na = int(axles.shape[0])
        self._il = 2 * axles
        self._ir = 2 * axles + 1
        self._ep = vehicle.efficiency_positive
        self._inv_en = 1.0 / vehicle.efficiency_negative
        self._pmax = float(np.sum(vehicle.max_power_w[vehicle.driven]))
        self._axle_windup = np.zeros(na)   # per axle, rad relative to the axles' mean
        self._wheel_windup = np.zeros(na)  # per axle, left relative to the pair's mean
        self._all_driven = na == vehicle.n_axles
        self._r_mean = float(np.mean(vehicle.rolling_radius_m[vehicle.driven]))
        self._governor_radps = GOVERNOR_MIN_RADPS
        self._demand_nm = 0.0
        self.input_nm = 0.0
        self.branch_nm = np.zeros(vehicle.n_wheels)
        self.actual_nm = np.zeros(vehicle.n_wheels)
        self.books = DrivelineBooks()

    def set_input_torque(self, torque_nm: float, vehicle_speed_mps: float = 0.0) -> None:
        self.input_nm = float(torque_nm) if np.isfinite(torque_nm) else 0.0
        self._demand_nm = self.input_nm
        v = abs(vehicle_speed_mps) if np.isfinite(vehicle_speed_mps) else 0.0
        self._governor_radps = max(GOVERNOR_RATIO * v / self._r_mean, GOVERNOR_MIN_RADPS)

    def _axle_split(self, t_in: float, axle_w: FloatArray) -> FloatArray:
        kind, na = self.config.interaxle, self._na
        if kind == "open":
            return np.full(na, t_in / na)
        dev = axle_w - float(axle_w.sum()) / na
        if kind == "lsd" and float(np.max(np.abs(dev))) <= 0.5 * BIAS_DW_LO_RADPS:
            return np.full(na, t_in / na)
        if kind == "locked":
            return (t_in / na) - (LOCK_STIFFNESS_NMPRAD * self._axle_windup
                                  + LOCK_DAMPING_NMSPRAD * dev)
        w = _bias(2.0 * np.abs(dev), self.config.max_bias) ** (-0.5 * np.sign(dev * t_in))
        return np.asarray(t_in * w / float(w.sum()), dtype=float)

    def _wheel_split(self, axle_t: FloatArray, left: FloatArray, right: FloatArray
                     ) -> tuple[FloatArray, FloatArray]:
        kind = self.config.interwheel
        if kind == "open":
            half = axle_t * 0.5
            return half, half
        dev = (left - right) * 0.5
        if kind == "lsd" and float(np.max(np.abs(dev))) <= 0.5 * BIAS_DW_LO_RADPS:
            half = axle_t * 0.5  # every axle inside the bias-1 band: an even split
            return half, half
        if kind == "locked":
            tau = LOCK_STIFFNESS_NMPRAD * self._wheel_windup + LOCK_DAMPING_NMSPRAD * dev
            half = axle_t * 0.5
            return half - tau, half + tau
        bias = _bias(2.0 * np.abs(dev), self.config.max_bias)
        # the slower wheel (under drive) gets bias / (1 + bias)
        left_share = np.where(dev * axle_t < 0.0, bias, 1.0) / (1.0 + bias)
        tl = axle_t * left_share
        return tl, axle_t - tl

    def _pairs(self, omega: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self._all_driven:
            w2 = omega.reshape(-1, 2)
            return w2[:, 0], w2[:, 1]
        return omega[self._il], omega[self._ir]

    def torque(self, omega_radps: FloatArray, dt_s: float) -> FloatArray:
        left, right = self._pairs(omega_radps)
        axle_w = (left + right) * 0.5
        mean_w = float(axle_w.sum()) / self._na
        t_in = self._demand_nm
        over = (abs(mean_w) - self._governor_radps) / (0.1 * self._governor_radps)
        if over > 0.0 and t_in * mean_w > 0.0:
            t_in *= max(1.0 - over, 0.0)
        if abs(t_in * mean_w) > self._pmax:
            t_in = float(np.sign(t_in)) * self._pmax / abs(mean_w)
        self.input_nm = t_in
        tl, tr = self._wheel_split(self._axle_split(t_in, axle_w), left, right)
        tb = np.zeros(self.vehicle.n_wheels)
        tb[self._il] = tl
        tb[self._ir] = tr
        self.branch_nm = tb
        self.actual_nm = _wheel_from_branch(tb, omega_radps, self._ep, self._inv_en)
        return self.actual_nm

    def book(self, omega_mid_radps: FloatArray, dt_s: float) -> None:
        left, right = self._pairs(omega_mid_radps)
        axle_w = (left + right) * 0.5
        src = self.input_nm * float(axle_w.sum()) / self._na
        self.books.internal_j += (src - float(self.branch_nm @ omega_mid_radps)) * dt_s
        if self.config.interaxle == "locked":
            self._axle_windup += (axle_w - float(axle_w.sum()) / self._na) * dt_s
        if self.config.interwheel == "locked":
            self._wheel_windup += (left - right) * (0.5 * dt_s)
