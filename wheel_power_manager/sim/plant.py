"""Planar 2m×2n vehicle plant: chassis (x, y, yaw), wheel spin, suspension normal loads.

State: chassis velocities at the CG in the body frame (``vx``, ``vy``, yaw rate ``r``), path
distance, elevation, heading; wheel angular speeds ω_i (so slip is a state, not an input);
chassis heave/pitch/roll on one spring + damper per wheel, driven by the load transfer and
the road micro-profile, giving the normal loads R_z,i.  The step itself is the compiled
kernel in ``sim.plant_kernel`` (with the driveline inside, so a control period of 10 steps
is one call); this class sets up its arrays and reads the results out of them.

Integration (fixed step ``dt``):
- wheel spin is *linearly implicit*: ``ω⁺ = ω + dt (T − r F(ω)) / (J + dt r ∂F/∂ω)``.  The
  tyre's slip stiffness makes the spin mode ~1 ms at 5 m/s and far faster near standstill,
  so explicit Euler would blow up; the implicit step is unconditionally stable for the
  stable branch (∂F/∂ω is floored at 0 beyond the force peak, where spin-up is physical).
  The force the chassis receives is the same linearised ``F(ω) + ∂F/∂ω (ω⁺ − ω)``, so the
  energy books close exactly.
- chassis and suspension are semi-implicit Euler (velocities first, positions with the new
  velocities); work is booked with mid-step velocities, which makes ½mv² change equal the
  booked work to rounding.
- low-speed slip: ``s = (ω r − u) / max(|ω r|, |u|, v_eps)``.  For driving (ω r > u) this is
  the paper's ``1 − V/(ω r)``; braking is bounded to [−1, 0]; near standstill the floor
  ``v_eps`` (0.3 m/s) keeps it finite — a wheel turning at standstill sees a large but
  finite slip and the implicit step handles the stiffness this causes.
- lateral slip angle ``w / max(|u|, v_lat_floor)`` (floor 3 m/s): below the floor the side
  force acts as a strong damper, which keeps the explicit yaw step stable at 1 kHz.

Tyre: the core's Magic Formula (``core.tire``) for F_x; side force with the same cornering
stiffness B C μ R_z and a friction ellipse, ``F_y,max = sqrt((μ R_z)² − F_x²)``.  Rolling
resistance f R_z acts on the chassis against the wheel's travel (the paper's R_x), not on the
wheel, so the wheel input power is ``T ω = F_x ω r`` (eq. 6).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.jit import kernel
from ..core.loads import normal_loads_n
from ..core.vehicle import GRAVITY_MPS2, FloatArray, VehicleParams
from ..errors import InputError
from . import plant_kernel as pk
from .plant_types import DrivelineArrays, EnergyBooks, PlantOptions, WheelForces
from .terrain import PathTerrain

__all__ = ["EnergyBooks", "Plant", "PlantOptions", "WheelForces"]

V_EPS_MPS = pk.V_EPS_MPS
V_LAT_FLOOR_MPS = pk.V_LAT_FLOOR_MPS
TERRAIN_EVERY = pk.TERRAIN_EVERY


@kernel("UniTuple(float64, 3)(float64[:], float64[:], float64[:], float64[:], float64[:], "
        "float64[:])")
def _energy_sums(pos: FloatArray, total: FloatArray, loss_pos: FloatArray,
                 loss_neg: FloatArray, inertia: FloatArray, omega: FloatArray
                 ) -> tuple[float, float, float]:
    """Σ∫Tω dt, the branch losses Σ E⁺ l⁺ + Σ E⁻ l⁻ (E⁻ = total − E⁺ ≤ 0) and Σ J ω²."""
    wheel = branch = spin = 0.0
    for i in range(pos.shape[0]):
        neg = total[i] - pos[i]
        wheel += pos[i] + neg
        branch += pos[i] * loss_pos[i] + neg * loss_neg[i]
        spin += inertia[i] * omega[i] * omega[i]
    return wheel, branch, spin


class Plant:
    """The vehicle on its terrain.  ``step(torque, dt)`` advances by one plant step with
    the given wheel torques; ``advance(n, dt, driveline)`` by ``n`` steps with a driveline's
    torques (``sim.driveline``)."""

    def __init__(self, vehicle: VehicleParams, terrain: PathTerrain,
                 options: PlantOptions | None = None) -> None:
        opt = options or PlantOptions()
        n = vehicle.n_wheels
        if terrain.n_wheels != n:
            raise InputError(f"Plant: terrain has {terrain.n_wheels} wheels, vehicle {n}")
        self.vehicle = vehicle
        self.terrain = terrain
        self.options = opt
        self.n = n
        self.m = vehicle.mass_kg
        self.iz = vehicle.yaw_inertia_kgm2
        self.ip = vehicle.yaw_inertia_kgm2
        half_track = float(np.mean([a.track_m for a in vehicle.axles])) / 2.0
        self.ir = opt.roll_inertia_factor * self.m * half_track ** 2
        self.h = vehicle.cg_height_m
        self.a = vehicle.wheel_x_m - vehicle.cg_x_m
        self.b = vehicle.wheel_y_m - vehicle.cg_y_m
        self.k = vehicle.suspension_stiffness_npm.copy()
        self.c = vehicle.suspension_damping_nspm.copy()
        self.j = vehicle.wheel_inertia_kgm2.copy()
        scale = np.ones(n) if opt.radius_scale is None else np.asarray(opt.radius_scale, float)
        self.r0 = vehicle.rolling_radius_m * scale
        self.drag_k = 0.5 * vehicle.air_density_kgpm3 * vehicle.drag_area_m2
        static = normal_loads_n(vehicle)
        pre = np.ones(n) if opt.preload_scale is None else np.asarray(opt.preload_scale, float)
        self.static_load_n = static
        self.delta0 = static / self.k * pre
        self.steer_rad = np.zeros(n)
        self._tables = terrain.kernel_tables()
        pp = np.zeros(pk.N_PARAMS)
        pp[[pk.P_M, pk.P_IZ, pk.P_H, pk.P_DRAG_K]] = self.m, self.iz, self.h, self.drag_k
        pp[[pk.P_INV_M, pk.P_INV_IP, pk.P_INV_IR]] = 1.0 / self.m, 1.0 / self.ip, 1.0 / self.ir
        pp[pk.P_WEIGHT] = self.m * GRAVITY_MPS2
        pp[pk.P_SENS] = opt.radius_load_sensitivity_mpn
        # the configured radius is the mean loaded radius, so a heavily loaded front wheel
        # rolls on a smaller radius than a light rear one
        pp[pk.P_MEAN_STATIC] = float(np.mean(static))
        pp[pk.P_MAX_ABS_B] = float(np.max(np.abs(self.b)))
        pp[pk.P_LENGTH], pp[pk.P_INV_GRID] = terrain.length_m, 1.0 / terrain.grid_m
        pp[pk.P_GRADE_CONST] = terrain.grade_rad(0.0)
        self._pp = pp
        pw = np.zeros((pk.N_WHEEL_CONST, n))
        pw[pk.W_K], pw[pk.W_C], pw[pk.W_A], pw[pk.W_B] = self.k, self.c, self.a, self.b
        pw[pk.W_KA], pw[pk.W_KB] = self.k * self.a, self.k * self.b
        pw[pk.W_CA], pw[pk.W_CB] = self.c * self.a, self.c * self.b
        pw[pk.W_J], pw[pk.W_R0], pw[pk.W_KD0] = self.j, self.r0, self.k * self.delta0
        self._pw = pw
        self._cs = np.zeros(pk.N_CHASSIS)
        self._cs[pk.C_VX] = float(opt.initial_speed_mps)
        self._cs[pk.C_DT] = -1.0
        self._cnt = np.zeros(2, dtype=np.int64)
        self._ws = np.zeros((pk.N_WHEEL_STATE, n))
        self._ws[pk.S_OM] = np.full(n, self._cs[pk.C_VX]) / self.r0
        self._ws[pk.S_OM_MID] = self._ws[pk.S_OM]
        self._hold = DrivelineArrays.hold(n)
        self._update_geometry()
        self._settle_suspension()
        self._forces: WheelForces | None = self._forces_now()
        self._forces_step = 0

    # ------------------------------------------------------------------ set-up helpers
    def _settle_suspension(self) -> None:
        """Static equilibrium on the initial grade: K q = the load change from level."""
        g = np.vstack([np.ones_like(self.a), self.a, self.b])  # 3 × n
        th = self.terrain.grade_rad(0.0)
        road = self.terrain.sample(self.s_m + self.a).road_z_m
        w = self.m * GRAVITY_MPS2
        kmat = (g * self.k) @ g.T
        # At rest on a grade the tyres hold W sin θ at ground level: a nose-up moment h W sin θ.
        rhs = (g * self.k) @ (self.delta0 + road) - np.array(
            [w * math.cos(th), -self.h * w * math.sin(th), 0.0])
        self._cs[pk.C_Q0:pk.C_Q2 + 1] = np.linalg.solve(kmat, rhs)

    def _forces_now(self) -> WheelForces:
        """The tyre quantities before the first step (at rest on the springs, no force)."""
        ts = self.terrain.sample(self.s_m + self.a)
        q, qd = self.q, self.qd
        comp = self.delta0 + ts.road_z_m - (q[0] + q[1] * self.a + q[2] * self.b)
        rate = ts.road_slope * self.vx - (qd[0] + qd[1] * self.a + qd[2] * self.b)
        rz = np.asarray(np.maximum(self.k * comp + self.c * rate, 0.0), dtype=float)
        sens = self.options.radius_load_sensitivity_mpn
        rad = self.r0 if sens == 0.0 else self.r0 - sens * (rz - self._pp[pk.P_MEAN_STATIC])
        n = self.n
        return WheelForces(np.zeros(n), np.zeros(n), np.zeros(n), rz,
                           ts.rolling_resistance * rz, np.asarray(rad, dtype=float),
                           ts.friction)

    def _update_geometry(self) -> None:
        """The steering rows: the contact-point velocity (vx − b r, vy + a r) rotated into the
        wheel frame gives u, w; the force rows take [F_l − R, −F_s] in the wheel frame back
        to ΣF_x, ΣF_y, M_z at the CG."""
        pw, a, b = self._pw, self.a, self.b
        cs = np.array([math.cos(x) for x in self.steer_rad.tolist()])
        sn = np.array([math.sin(x) for x in self.steer_rad.tolist()])
        pw[pk.W_COS], pw[pk.W_SIN] = cs, sn
        pw[pk.W_UR], pw[pk.W_WR] = -b * cs + a * sn, b * sn + a * cs
        pw[pk.W_MZL], pw[pk.W_MZS] = a * sn - b * cs, -a * cs - b * sn

    # ------------------------------------------------------------------ stepping
    def set_steer(self, steer_rad: FloatArray) -> None:
        """Road-wheel steer angles (left +), rad; held until changed."""
        steer = np.asarray(steer_rad, dtype=float)
        if steer.shape == self.steer_rad.shape and np.array_equal(steer, self.steer_rad):
            return
        self.steer_rad = steer.copy()
        self._update_geometry()

    def advance(self, n_steps: int, dt: float, driveline: DrivelineArrays) -> None:
        """``n_steps`` steps of ``dt`` s with the wheel torques of ``driveline`` (asked each
        step at the start-of-step wheel speeds, booked with the mid-step speeds)."""
        t = self._tables
        d = driveline
        pk.advance(n_steps, dt, self._cs, self._cnt, self._pp, self._pw, self._ws, t.flat,
                   t.track, t.starts, t.surf, t.grade_d, t.grade_v, d.dw, d.ds, d.dk, d.axles,
                   d.aw)

    def step(self, wheel_torque_nm: FloatArray, dt: float) -> None:
        """Advance by ``dt`` seconds with the given torques at the wheels (N·m)."""
        self._ws[pk.S_TQ] = np.asarray(wheel_torque_nm, dtype=float)
        self.advance(1, dt, self._hold)

    # ------------------------------------------------------------------ state
    @property
    def t_s(self) -> float:
        """Simulated time, s."""
        return float(self._cs[pk.C_T])

    @property
    def s_m(self) -> float:
        """Path distance, m."""
        return float(self._cs[pk.C_S])

    @property
    def elev_m(self) -> float:
        """Elevation above the start, m."""
        return float(self._cs[pk.C_ELEV])

    @property
    def psi(self) -> float:
        """Heading, rad."""
        return float(self._cs[pk.C_PSI])

    @property
    def y_m(self) -> float:
        """Lateral offset from the path, m."""
        return float(self._cs[pk.C_Y])

    @property
    def vx(self) -> float:
        """Speed at the CG along body x, m/s."""
        return float(self._cs[pk.C_VX])

    @property
    def vy(self) -> float:
        """Lateral speed at the CG (body y), m/s."""
        return float(self._cs[pk.C_VY])

    @property
    def r(self) -> float:
        """Yaw rate, rad/s."""
        return float(self._cs[pk.C_R])

    @property
    def ax(self) -> float:
        """Body-x acceleration of the last step, m/s²."""
        return float(self._cs[pk.C_AX])

    @property
    def ay(self) -> float:
        """Body-y acceleration of the last step, m/s²."""
        return float(self._cs[pk.C_AY])

    def _row(self, index: int) -> FloatArray:
        out: FloatArray = self._ws[index].copy()
        return out

    @property
    def steps(self) -> int:
        """Plant steps taken so far."""
        return int(self._cnt[pk.K_STEPS])

    @property
    def omega(self) -> FloatArray:
        """Wheel angular speeds, rad/s (a copy)."""
        return self._row(pk.S_OM)

    @property
    def omega_mid(self) -> FloatArray:
        """Mid-step wheel speeds of the last step, rad/s (a copy)."""
        return self._row(pk.S_OM_MID)

    @property
    def wheel_torque_nm(self) -> FloatArray:
        """Wheel torques of the last step, N·m (a copy)."""
        return self._row(pk.S_TQ)

    @property
    def q(self) -> FloatArray:
        """Heave (m, up), pitch (rad, nose up), roll (rad, left up) of the chassis."""
        return np.array(self._cs[pk.C_Q0:pk.C_Q2 + 1])

    @property
    def qd(self) -> FloatArray:
        return np.array(self._cs[pk.C_QD0:pk.C_QD2 + 1])

    def suspension_state(self) -> tuple[float, float, float, float, float, float]:
        """``q`` then ``qd`` as Python floats."""
        q0, q1, q2, qd0, qd1, qd2 = self._cs[pk.C_Q0:pk.C_QD2 + 1].tolist()
        return q0, q1, q2, qd0, qd1, qd2

    @property
    def wheel_pos_j(self) -> FloatArray:
        """Per wheel ∫max(T ω, 0) dt, J (power flowing into the wheel)."""
        return self._row(pk.S_WPOS)

    @property
    def wheel_neg_j(self) -> FloatArray:
        """Per wheel ∫min(T ω, 0) dt, J (power flowing back from the wheel, ≤ 0)."""
        return np.asarray(self._ws[pk.S_WALL] - self._ws[pk.S_WPOS], dtype=float)

    @property
    def forces(self) -> WheelForces:
        """Per-wheel tyre quantities of the last step (arrays, built once per step)."""
        steps = self.steps
        if self._forces is None or self._forces_step != steps:
            ws = self._ws
            rad = ws[pk.S_RAD].copy() if self._pp[pk.P_SENS] != 0.0 else self.r0
            self._forces = WheelForces(
                ws[pk.S_SLIP].copy(), ws[pk.S_FL].copy(), -ws[pk.S_FS], ws[pk.S_RZ].copy(),
                ws[pk.S_ROLL].copy(), rad, ws[pk.S_MU].copy())
            self._forces_step = steps
        return self._forces

    @property
    def books(self) -> EnergyBooks:
        """Where the wheel input energy went since the start, J."""
        cs = self._cs
        return EnergyBooks(float(cs[pk.C_E_SLIP]), float(cs[pk.C_E_LAT]),
                           float(cs[pk.C_E_ROLL]), float(cs[pk.C_E_DRAG]))

    # ------------------------------------------------------------------ energy
    def wheel_input_j(self) -> float:
        """Σ∫T_i ω_i dt since the start, J (eq. 6 integrated)."""
        return float(np.sum(self._ws[pk.S_WALL]))

    def kinetic_j(self) -> float:
        """Planar kinetic energy: chassis translation + yaw + wheel spin, J."""
        spin = float(self.j @ (self._ws[pk.S_OM] ** 2))
        return 0.5 * self.m * (self.vx ** 2 + self.vy ** 2) + 0.5 * self.iz * self.r ** 2 \
            + 0.5 * spin

    def energy_sums(self, loss_pos: FloatArray, loss_neg: FloatArray
                    ) -> tuple[float, float, float]:
        """(wheel input J, branch losses J, kinetic energy J) in one compiled pass: the
        branch loss is Σ E⁺_i loss_pos_i + Σ E⁻_i loss_neg_i over the wheels' positive and
        negative energies (what the driveline's branch efficiencies make of them)."""
        ws = self._ws
        wheel, branch, spin = _energy_sums(ws[pk.S_WPOS], ws[pk.S_WALL], loss_pos, loss_neg,
                                           self.j, ws[pk.S_OM])
        kinetic = 0.5 * self.m * (self.vx ** 2 + self.vy ** 2) + 0.5 * self.iz * self.r ** 2 \
            + 0.5 * spin
        return wheel, branch, kinetic

    def potential_j(self) -> float:
        """m g h relative to the start, J."""
        return float(self.m * GRAVITY_MPS2 * self.elev_m)

    def speed_of_wheels_mps(self) -> FloatArray:
        """Theoretical wheel velocities ω r, m/s."""
        return np.asarray(self.omega * self.forces.radius_m, dtype=float)
