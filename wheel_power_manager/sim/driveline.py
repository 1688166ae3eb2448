"""Drivelines: what turns a command into torques at the wheels, and what it loses.

Both kinds expose ``torque(omega_radps, dt_s) -> wheel torque`` (asked before each plant
step with the wheel speeds at the start of the step) and ``book(omega_mid_radps, dt_s)``
(after it, with the mid-step speeds), and keep :class:`DrivelineBooks`:
``source_j = wheel_j + branch loss + internal_j`` exactly.  Both are compiled
(``plant_kernel.driveline_torque`` / ``driveline_book``) on the arrays of
:attr:`arrays`, which the plant's kernel steps in the same call as the plant itself; the
classes here set the parameters and commands and read the results.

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
  between each output and the mean of the outputs (k up to 2e6 N·m/rad: 2.5 mrad wind-up at
  5 kN·m, so the speeds are equal to within a transient).  A radius or load difference
  then winds the coupling up until the tyres' slips absorb the kinematic discrepancy —
  the circulating power, with one branch in negative flow.  The coupling torque is taken
  at the start of the step (explicit), which is stable only while the coupling is slow
  against the step on the lightest wheel: :func:`lock_coupling` softens it to a
  critically damped penalty constraint of the step (as ODE's ERP/CFM do) where the wheels
  are too light for 2e6 / 1e4 — a 50 kg robot's 0.04 kg·m² wheels, a car's 1.2 kg·m².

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
from . import plant_kernel as pk
from .plant_types import DrivelineArrays

UnitKind = Literal["open", "locked", "lsd"]
UNIT_KINDS: tuple[str, ...] = ("open", "locked", "lsd")
_UNIT_CODE = {"open": pk.U_OPEN, "locked": pk.U_LOCKED, "lsd": pk.U_LSD}
LOCK_STIFFNESS_NMPRAD = pk.LOCK_STIFFNESS_NMPRAD
LOCK_DAMPING_NMSPRAD = pk.LOCK_DAMPING_NMSPRAD
BIAS_DW_LO_RADPS = pk.BIAS_DW_LO_RADPS
BIAS_DW_HI_RADPS = pk.BIAS_DW_HI_RADPS
LIMIT_EVERY = pk.LIMIT_EVERY
#: lock coupling per step on the effective inertia J of its relative mode: damping c dt / J
#: and stiffness k dt² / J (see :func:`lock_coupling`)
LOCK_DAMPING_PER_STEP = 1.5
LOCK_STIFFNESS_PER_STEP = 1.0
#: engine governor referred to wheel level: full torque up to GOVERNOR_RATIO × the no-slip
#: wheel speed V/r (the engine's 2200 rpm cut-off over a ~1630 rpm operating point in the
#: gear an automatic box picks for V), none at 1.1 × that; never below GOVERNOR_MIN_RADPS
GOVERNOR_RATIO = 1.35
GOVERNOR_MIN_RADPS = 3.0


def lock_coupling(inertia_kgm2: float, dt_s: float) -> tuple[float, float]:
    """(stiffness N·m/rad, damping N·m·s/rad) of a lock coupling whose relative mode has
    the effective inertia ``inertia_kgm2``, stable for the explicit step ``dt_s``.

    Per step the relative speed d and wind-up θ of the mode follow (torque at the start of
    the step, wind-up booked with the mid-step speed; q = c dt / J, p = k dt² / J)
    ``d⁺ = d − p θ / dt − q d``, ``θ⁺ = θ + dt (d + d⁺) / 2``: stable for p / 2 < q < 2,
    both eigenvalues 0 (dead-beat, the discrete critically damped case) at q = 3/2, p = 1.
    That is the coupling here, capped at LOCK_STIFFNESS / LOCK_DAMPING (stiffer changes
    nothing but the transient, and keeps the heavy vehicles' results as they were: an
    8x8's q is 0.33, a HMMWV's 1.47).  The margin against a faster mode than assumed
    (``inertia_kgm2`` is the worst case: the lightest wheel, back-driven, T_w = T_b / η⁻)
    is the factor 4/3 up to q = 2; the tyre's implicit slip stiffness only adds inertia.
    In continuous terms: ω_n = 1 / dt, ζ = 0.75; a robot wheel's wind-up at 30 N·m is
    ~1 mrad.
    """
    k = min(LOCK_STIFFNESS_NMPRAD, LOCK_STIFFNESS_PER_STEP * inertia_kgm2 / (dt_s * dt_s))
    c = min(LOCK_DAMPING_NMSPRAD, LOCK_DAMPING_PER_STEP * inertia_kgm2 / dt_s)
    return k, c


@dataclass(frozen=True)
class DrivelineBooks:
    """Energy lost (or, transiently, stored as wind-up) inside the units, J: LSD friction
    and the locking couplings.  The branch losses follow from the plant's per-wheel positive
    and negative wheel energies: Σ E⁺_i (1/η⁺_i − 1) + Σ |E⁻_i| (1 − η⁻_i), exact because each
    step's flow has one sign per wheel (``Simulation.energy``)."""

    internal_j: float = 0.0


class Driveline(Protocol):
    arrays: DrivelineArrays

    @property
    def books(self) -> DrivelineBooks: ...
    def prepare(self, dt_s: float) -> None: ...
    def torque(self, omega_radps: FloatArray, dt_s: float) -> FloatArray: ...
    def book(self, omega_mid_radps: FloatArray, dt_s: float) -> None: ...


class _Compiled:
    """The compiled torque / book calls on :attr:`arrays` (shared by both kinds)."""

    arrays: DrivelineArrays

    def torque(self, omega_radps: FloatArray, dt_s: float) -> FloatArray:
        """The wheel torques for the start-of-step wheel speeds (N·m, wheel order)."""
        self.prepare(dt_s)
        a = self.arrays
        out = np.zeros(a.dw.shape[1])
        pk.driveline_torque(dt_s, np.asarray(omega_radps, dtype=float), a.dw, a.ds, a.dk,
                            a.axles, a.aw, out)
        return out

    def book(self, omega_mid_radps: FloatArray, dt_s: float) -> None:
        """Book the step's internal loss with the mid-step wheel speeds."""
        a = self.arrays
        pk.driveline_book(dt_s, np.asarray(omega_mid_radps, dtype=float), a.dw, a.ds, a.dk,
                          a.axles, a.aw)

    def prepare(self, dt_s: float) -> None:
        """Set what depends on the plant step ``dt_s`` (before stepping with it)."""

    @property
    def actual_nm(self) -> FloatArray:
        """The torques at the wheels of the last step, N·m (a copy)."""
        return self.arrays.row(pk.R_ACT)

    @property
    def books(self) -> DrivelineBooks:
        return DrivelineBooks(float(self.arrays.ds[pk.G_INTERNAL]))


class MechatronicDriveline(_Compiled):
    """Individually driven wheels: each follows its torque command with a first-order lag
    ``tau_s`` and stays inside its torque and power limits (the power bounds |T ω| ≤ P_max
    are refreshed every LIMIT_EVERY steps and on a new command)."""

    def __init__(self, vehicle: VehicleParams, tau_s: float = 0.02) -> None:
        if not tau_s > 0.0:
            raise InputError(f"MechatronicDriveline: tau_s must be > 0, got {tau_s}")
        self.vehicle = vehicle
        self.tau_s = tau_s
        n = vehicle.n_wheels
        self._max = np.where(vehicle.driven, vehicle.max_torque_nm, 0.0)
        self._min = np.where(vehicle.driven, vehicle.min_torque_nm, 0.0)
        self.arrays = a = DrivelineArrays(pk.DL_MECHATRONIC, n, [])
        a.dw[pk.R_TMAX], a.dw[pk.R_TMIN] = self._max, self._min
        a.dw[pk.R_LO], a.dw[pk.R_HI] = self._min, self._max
        a.dw[pk.R_PMAX] = vehicle.max_power_w
        self._alpha_dt = -1.0

    @property
    def command_nm(self) -> FloatArray:
        """The torque set-points after the torque limits, N·m (a copy)."""
        return self.arrays.row(pk.R_CMD)

    def set_command(self, torque_nm: FloatArray) -> None:
        """New torque set-points (N·m at the wheel); non-finite entries are taken as 0."""
        t = np.asarray(torque_nm, dtype=float)
        if t.shape != self._max.shape:
            raise InputError(f"torque command has shape {t.shape}, expected "
                             f"{self._max.shape}")
        a = self.arrays
        np.clip(np.where(np.isfinite(t), t, 0.0), self._min, self._max, out=a.dw[pk.R_CMD])
        a.dk[pk.D_LIMIT_K] = 0  # new set-point: recompute the power bounds on the next step

    def prepare(self, dt_s: float) -> None:
        if dt_s != self._alpha_dt:
            self.arrays.ds[pk.G_ALPHA] = float(1.0 - np.exp(-dt_s / self.tau_s))
            self._alpha_dt = dt_s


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


class MechanicalDriveline(_Compiled):
    """Engine torque through the transfer case and differentials (see module docstring).

    ``set_input_torque(T, V)`` takes the engine torque referred to wheel level (N·m, the sum
    of the wheel torques an ideal open driveline would deliver), limited so the input power
    stays within the sum of the wheels' power ratings and cut by the engine governor when
    the carrier (engine) speed runs away from the vehicle speed ``V`` — a spinning wheel
    behind an open differential takes the engine to its governed speed, not beyond.  The
    shafts have no inertia of their own (a spinning wheel's spin-up is resisted by its own
    inertia and the governor only).
    """

    def __init__(self, vehicle: VehicleParams, config: MechanicalConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = cfg = config or MechanicalConfig()
        axles = np.flatnonzero([a.driven for a in vehicle.axles])
        self.arrays = a = DrivelineArrays(pk.DL_MECHANICAL, vehicle.n_wheels, axles.tolist())
        a.dk[pk.D_AXLE] = _UNIT_CODE[cfg.interaxle]
        a.dk[pk.D_WHEEL] = _UNIT_CODE[cfg.interwheel]
        a.dw[pk.R_EP] = vehicle.efficiency_positive
        a.dw[pk.R_INV_EN] = 1.0 / vehicle.efficiency_negative
        a.ds[pk.G_PMAX] = float(np.sum(vehicle.max_power_w[vehicle.driven]))
        a.ds[pk.G_MAX_BIAS] = cfg.max_bias
        a.ds[pk.G_GOVERNOR] = GOVERNOR_MIN_RADPS
        self._r_mean = float(np.mean(vehicle.rolling_radius_m[vehicle.driven]))
        # the inter-wheel mode (ω_l − ω_r)/2 moves with one wheel's inertia, the inter-axle
        # mode (an axle's mean speed against the others') with two; the branch factor
        # 1/η⁻ of a back-driven wheel makes the coupling act on η⁻ J
        self._j_wheel = float(np.min(vehicle.wheel_inertia_kgm2[vehicle.driven]
                                     * vehicle.efficiency_negative[vehicle.driven]))
        self._lock_dt = -1.0
        self.prepare(1e-3)  # arrays handed to the kernel directly hold the 1 kHz coupling

    def prepare(self, dt_s: float) -> None:
        if dt_s != self._lock_dt:
            ds = self.arrays.ds
            ds[pk.G_K_WHEEL], ds[pk.G_C_WHEEL] = lock_coupling(self._j_wheel, dt_s)
            ds[pk.G_K_AXLE], ds[pk.G_C_AXLE] = lock_coupling(2.0 * self._j_wheel, dt_s)
            self._lock_dt = dt_s

    @property
    def lock_couplings(self) -> tuple[float, float, float, float]:
        """(k, c) of the inter-axle then the inter-wheel lock couplings for the last step
        size (N·m/rad, N·m·s/rad; used only by ``locked`` units)."""
        ds = self.arrays.ds
        return (float(ds[pk.G_K_AXLE]), float(ds[pk.G_C_AXLE]), float(ds[pk.G_K_WHEEL]),
                float(ds[pk.G_C_WHEEL]))

    def set_input_torque(self, torque_nm: float, vehicle_speed_mps: float = 0.0) -> None:
        ds = self.arrays.ds
        ds[pk.G_INPUT] = ds[pk.G_DEMAND] = float(torque_nm) if np.isfinite(torque_nm) else 0.0
        v = abs(vehicle_speed_mps) if np.isfinite(vehicle_speed_mps) else 0.0
        ds[pk.G_GOVERNOR] = max(GOVERNOR_RATIO * v / self._r_mean, GOVERNOR_MIN_RADPS)

    @property
    def input_nm(self) -> float:
        """The engine torque (referred to wheel level) after the governor and the power
        limit in the last step, N·m."""
        return float(self.arrays.ds[pk.G_INPUT])

    @property
    def branch_nm(self) -> FloatArray:
        """Torques on the driveline side of each wheel's branch, N·m (a copy)."""
        return self.arrays.row(pk.R_BRANCH)
