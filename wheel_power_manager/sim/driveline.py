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
        self._max_l: list[float] = self._max.tolist()
        self._min_l: list[float] = self._min.tolist()
        self._pmax_l: list[float] = np.asarray(self._pmax, dtype=float).tolist()
        self.command_nm = np.zeros(n)
        self._cmd: list[float] = [0.0] * n
        self._act: list[float] = [0.0] * n
        self.books = DrivelineBooks()
        self._alpha_dt = -1.0
        self._alpha = 0.0
        self._limit_k = 0
        self._lo = self._min_l
        self._hi = self._max_l

    @property
    def actual_nm(self) -> FloatArray:
        """The torques at the wheels after the lag and the limits, N·m (a copy)."""
        return np.array(self._act)

    def set_command(self, torque_nm: FloatArray) -> None:
        """New torque set-points (N·m at the wheel); non-finite entries are taken as 0."""
        t = np.asarray(torque_nm, dtype=float)
        if t.shape != self.command_nm.shape:
            raise InputError(f"torque command has shape {t.shape}, expected "
                             f"{self.command_nm.shape}")
        self.command_nm = np.clip(np.where(np.isfinite(t), t, 0.0), self._min, self._max)
        self._cmd = self.command_nm.tolist()
        self._limit_k = 0  # new set-point: recompute the power bounds on the next step

    def torque(self, omega_radps: FloatArray, dt_s: float) -> FloatArray:
        return np.array(self.torque_list(np.asarray(omega_radps, dtype=float).tolist(), dt_s))

    def torque_list(self, omega_radps: list[float], dt_s: float) -> list[float]:
        """:meth:`torque` on lists of floats (the simulation's hot path)."""
        if dt_s != self._alpha_dt:
            self._alpha = float(1.0 - np.exp(-dt_s / self.tau_s))
            self._alpha_dt = dt_s
        # The power limit |T ω| ≤ P_max moves with ω, which changes little in a few ms:
        # refresh the bounds every LIMIT_EVERY steps instead of every step.
        if self._limit_k <= 0:
            lo, hi = [], []
            for w, pmax, tmin, tmax in zip(omega_radps, self._pmax_l, self._min_l,
                                           self._max_l, strict=True):
                aw = abs(w)
                lim = pmax / (aw if aw > 1e-3 else 1e-3)
                lo.append(tmin if tmin > -lim else -lim)
                hi.append(tmax if tmax < lim else lim)
            self._lo, self._hi = lo, hi
            self._limit_k = LIMIT_EVERY
        self._limit_k -= 1
        alpha = self._alpha
        act = []
        for a, c, lo_i, hi_i in zip(self._act, self._cmd, self._lo, self._hi, strict=True):
            t = a + alpha * (c - a)
            if t < lo_i:
                t = lo_i
            act.append(t if t < hi_i else hi_i)
        self._act = act
        return act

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


def _bias(dw_abs: float, max_bias: float) -> float:
    ramp = (dw_abs - BIAS_DW_LO_RADPS) * (1.0 / (BIAS_DW_HI_RADPS - BIAS_DW_LO_RADPS))
    ramp = 0.0 if ramp < 0.0 else (1.0 if ramp > 1.0 else ramp)
    return 1.0 + (max_bias - 1.0) * ramp


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class MechanicalDriveline:
    """Engine torque through the transfer case and differentials (see module docstring).

    ``set_input_torque(T, V)`` takes the engine torque referred to wheel level (N·m, the sum
    of the wheel torques an ideal open driveline would deliver), limited so the input power
    stays within the sum of the wheels' power ratings and cut by the engine governor when
    the carrier (engine) speed runs away from the vehicle speed ``V`` — a spinning wheel
    behind an open differential takes the engine to its governed speed, not beyond.  The
    shafts have no inertia of their own (a spinning wheel's spin-up is resisted by its own
    inertia and the governor only).  The hot path is written out per
    unit kind in Python floats over the driven axles (left wheels, right wheels): on 4
    axles that is cheaper than numpy calls on 4-element arrays.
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
        self._il_l: list[int] = self._il.tolist()
        self._ir_l: list[int] = self._ir.tolist()
        self._ep_l: list[float] = np.asarray(self._ep, dtype=float).tolist()
        self._inv_en_l: list[float] = np.asarray(self._inv_en, dtype=float).tolist()
        self._axle_windup = [0.0] * na   # per axle, rad relative to the axles' mean
        self._wheel_windup = [0.0] * na  # per axle, left relative to the pair's mean
        self._all_driven = na == vehicle.n_axles
        self._r_mean = float(np.mean(vehicle.rolling_radius_m[vehicle.driven]))
        self._governor_radps = GOVERNOR_MIN_RADPS
        self._demand_nm = 0.0
        self.input_nm = 0.0
        self._branch = [0.0] * vehicle.n_wheels
        self._act = [0.0] * vehicle.n_wheels
        self.books = DrivelineBooks()

    def set_input_torque(self, torque_nm: float, vehicle_speed_mps: float = 0.0) -> None:
        self.input_nm = float(torque_nm) if np.isfinite(torque_nm) else 0.0
        self._demand_nm = self.input_nm
        v = abs(vehicle_speed_mps) if np.isfinite(vehicle_speed_mps) else 0.0
        self._governor_radps = max(GOVERNOR_RATIO * v / self._r_mean, GOVERNOR_MIN_RADPS)

    @property
    def branch_nm(self) -> FloatArray:
        """Torques on the driveline side of each wheel's branch, N·m (a copy)."""
        return np.array(self._branch)

    @property
    def actual_nm(self) -> FloatArray:
        """Torques at the wheels, N·m (a copy)."""
        return np.array(self._act)

    def _axle_split(self, t_in: float, axle_w: list[float]) -> list[float]:
        kind, na = self.config.interaxle, self._na
        if kind == "open":
            return [t_in / na] * na
        mean = sum(axle_w) / na
        dev = [w - mean for w in axle_w]
        if kind == "lsd" and max(abs(d) for d in dev) <= 0.5 * BIAS_DW_LO_RADPS:
            return [t_in / na] * na
        if kind == "locked":
            return [(t_in / na) - (LOCK_STIFFNESS_NMPRAD * wu + LOCK_DAMPING_NMSPRAD * d)
                    for wu, d in zip(self._axle_windup, dev, strict=True)]
        mb = self.config.max_bias
        w = [_bias(2.0 * abs(d), mb) ** (-0.5 * _sign(d * t_in)) for d in dev]
        tot = sum(w)
        return [t_in * x / tot for x in w]

    def _wheel_split(self, axle_t: list[float], left: list[float], right: list[float]
                     ) -> tuple[list[float], list[float]]:
        kind = self.config.interwheel
        if kind == "open":
            half = [t * 0.5 for t in axle_t]
            return half, half
        dev = [(lw - rw) * 0.5 for lw, rw in zip(left, right, strict=True)]
        if kind == "lsd" and max(abs(d) for d in dev) <= 0.5 * BIAS_DW_LO_RADPS:
            half = [t * 0.5 for t in axle_t]  # every axle inside the bias-1 band: even split
            return half, half
        if kind == "locked":
            tl, tr = [], []
            for t, wu, d in zip(axle_t, self._wheel_windup, dev, strict=True):
                tau = LOCK_STIFFNESS_NMPRAD * wu + LOCK_DAMPING_NMSPRAD * d
                tl.append(t * 0.5 - tau)
                tr.append(t * 0.5 + tau)
            return tl, tr
        mb = self.config.max_bias
        tl, tr = [], []
        for t, d in zip(axle_t, dev, strict=True):
            bias = _bias(2.0 * abs(d), mb)
            # the slower wheel (under drive) gets bias / (1 + bias)
            share = (bias if d * t < 0.0 else 1.0) / (1.0 + bias)
            left_t = t * share
            tl.append(left_t)
            tr.append(t - left_t)
        return tl, tr

    def torque(self, omega_radps: FloatArray, dt_s: float) -> FloatArray:
        return np.array(self.torque_list(np.asarray(omega_radps, dtype=float).tolist(), dt_s))

    def torque_list(self, omega_radps: list[float], dt_s: float) -> list[float]:
        """:meth:`torque` on lists of floats (the simulation's hot path)."""
        left = [omega_radps[i] for i in self._il_l]
        right = [omega_radps[i] for i in self._ir_l]
        axle_w = [(lw + rw) * 0.5 for lw, rw in zip(left, right, strict=True)]
        mean_w = sum(axle_w) / self._na
        t_in = self._demand_nm
        over = (abs(mean_w) - self._governor_radps) / (0.1 * self._governor_radps)
        if over > 0.0 and t_in * mean_w > 0.0:
            t_in *= max(1.0 - over, 0.0)
        if abs(t_in * mean_w) > self._pmax:
            t_in = _sign(t_in) * self._pmax / abs(mean_w)
        self.input_nm = t_in
        tl, tr = self._wheel_split(self._axle_split(t_in, axle_w), left, right)
        tb = [0.0] * self.vehicle.n_wheels
        for il, ir, t_l, t_r in zip(self._il_l, self._ir_l, tl, tr, strict=True):
            tb[il] = t_l
            tb[ir] = t_r
        self._branch = tb
        # at the wheel T_w = η⁺ T_b on positive flow, T_b / η⁻ on negative
        self._act = [t * (ep if t * w >= 0.0 else ie) for t, w, ep, ie in zip(
            tb, omega_radps, self._ep_l, self._inv_en_l, strict=True)]
        return self._act

    def book(self, omega_mid_radps: FloatArray, dt_s: float) -> None:
        self.book_list(np.asarray(omega_mid_radps, dtype=float).tolist(), dt_s)

    def book_list(self, omega_mid_radps: list[float], dt_s: float) -> None:
        """:meth:`book` on a list of floats."""
        left = [omega_mid_radps[i] for i in self._il_l]
        right = [omega_mid_radps[i] for i in self._ir_l]
        axle_w = [(lw + rw) * 0.5 for lw, rw in zip(left, right, strict=True)]
        mean_w = sum(axle_w) / self._na
        src = self.input_nm * sum(axle_w) / self._na
        wheel = 0.0
        for t, w in zip(self._branch, omega_mid_radps, strict=True):
            wheel += t * w
        self.books.internal_j += (src - wheel) * dt_s
        if self.config.interaxle == "locked":
            self._axle_windup = [wu + (w - mean_w) * dt_s
                                 for wu, w in zip(self._axle_windup, axle_w, strict=True)]
        if self.config.interwheel == "locked":
            self._wheel_windup = [wu + (lw - rw) * (0.5 * dt_s) for wu, lw, rw in zip(
                self._wheel_windup, left, right, strict=True)]
