"""Planar 2m×2n vehicle plant: chassis (x, y, yaw), wheel spin, suspension normal loads.

State: chassis velocities at the CG in the body frame (``vx``, ``vy``, yaw rate ``r``), path
distance, elevation, heading; wheel angular speeds ω_i (so slip is a state, not an input);
chassis heave/pitch/roll on one spring + damper per wheel, driven by the load transfer and
the road micro-profile, giving the normal loads R_z,i.  The loop over time is the caller's
(1 kHz or faster).  The step is a scalar loop over the wheels in Python floats and ``math``
(per-wheel states are kept as lists; the array properties are copies): with 8 wheels that
is ~3× cheaper than the same arithmetic as ~90 numpy calls on 8-element arrays, whose
per-call overhead (~1 µs) dominates.  The terrain (numpy) is looked up every 10 steps.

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

from ..core.loads import normal_loads_n
from ..core.vehicle import GRAVITY_MPS2, FloatArray, VehicleParams
from ..errors import InputError
from .plant_types import EnergyBooks, PlantOptions, WheelForces
from .terrain import PathTerrain, TerrainSample

__all__ = ["EnergyBooks", "Plant", "PlantOptions", "WheelForces"]

V_EPS_MPS = 0.3
V_LAT_FLOOR_MPS = 3.0
#: rolling resistance fades in over this speed (tanh), so a parked vehicle is not pushed
V_ROLL_MPS = 0.05
#: the terrain is looked up every this many steps; the road input to the
#: suspension is interpolated linearly in between, μ, f and the tyre shape are held (10 ms:
#: 5 cm of road at 5 m/s, the grid spacing; at 20 m/s wavelengths below ~0.4 m are
#: smoothed, which the tyre's contact patch does anyway)
TERRAIN_EVERY = 10
_INV_V_ROLL = 1.0 / V_ROLL_MPS


class Plant:
    """The vehicle on its terrain.  ``step(torque, dt)`` advances by one plant step."""

    def __init__(self, vehicle: VehicleParams, terrain: PathTerrain,
                 options: PlantOptions | None = None) -> None:
        opt = options or PlantOptions()
        n = vehicle.n_wheels
        if terrain.n_wheels != n:
            raise InputError(f"Plant: terrain has {terrain.n_wheels} wheels, vehicle {n}")
        self.vehicle = vehicle
        self.terrain = terrain
        self.options = opt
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
        self._mean_static_n = float(np.mean(static))
        self.delta0 = static / self.k * pre
        self.steer_rad = np.zeros(n)
        # chassis
        self.t_s = 0.0
        #: plant steps taken so far
        self.steps = 0
        self.s_m = 0.0
        self.elev_m = 0.0
        self.psi = 0.0
        self.y_m = 0.0
        self.vx = float(opt.initial_speed_mps)
        self.vy = 0.0
        self.r = 0.0
        self.ax = 0.0
        self.ay = 0.0
        #: the hot path keeps the per-wheel states as Python lists: on 8 wheels a scalar
        #: loop with ``math`` costs a fraction of ~90 numpy calls of ~1 µs each
        self._om: list[float] = (np.full(n, self.vx) / self.r0).tolist()
        # suspension: heave z (up), pitch p (nose up), roll q (left up), and rates
        self._qq = [0.0] * 6  # [q, q̇]
        self._weight = self.m * GRAVITY_MPS2
        self._kdelta0 = self.k * self.delta0
        self._sens = float(opt.radius_load_sensitivity_mpn)
        self.n = n
        self._inv_inertia = (1.0 / self.m, 1.0 / self.ip, 1.0 / self.ir)
        self._dt = -1.0
        self._slow_k = TERRAIN_EVERY
        self._susp = list(zip(self.k.tolist(), (self.k * self.a).tolist(),
                              (self.k * self.b).tolist(), self.c.tolist(),
                              (self.c * self.a).tolist(), (self.c * self.b).tolist(),
                              self.a.tolist(), self.b.tolist(), strict=True))
        self._max_abs_b = float(np.max(np.abs(self.b)))
        self._r0_list: list[float] = self.r0.tolist()
        self._j_list: list[float] = self.j.tolist()
        self._k_list: list[float] = self.k.tolist()
        self._c_list: list[float] = self.c.tolist()
        self._kd0_list: list[float] = self._kdelta0.tolist()
        self._update_geometry()
        self._settle_suspension()
        self.books = EnergyBooks()
        #: per-wheel ∫max(Tω, 0)dt and ∫Tω dt, J: the driveline's branch losses
        #: follow from these exactly (η⁺ on positive flow, η⁻ on negative)
        self._wheel_pos = [0.0] * n
        self._wheel_all = [0.0] * n
        self._torque: list[float] | FloatArray = [0.0] * n
        self._om_mid: list[float] = list(self._om)
        self._st: list[tuple[float, ...]] = []
        self._st2: list[tuple[float, ...]] = []
        self._forces: WheelForces | None = self._forces_now()

    # ------------------------------------------------------------------ set-up helpers
    def _geometry(self) -> FloatArray:
        return np.vstack([np.ones_like(self.a), self.a, self.b])  # 3 × n

    def _settle_suspension(self) -> None:
        """Static equilibrium on the initial grade: K q = the load change from level."""
        g = self._geometry()
        th = self.terrain.grade_rad(0.0)
        road = self.terrain.sample(self.s_m + self.a).road_z_m
        w = self.m * GRAVITY_MPS2
        kmat = (g * self.k) @ g.T
        # At rest on a grade the tyres hold W sin θ at ground level: a nose-up moment h W sin θ.
        rhs = (g * self.k) @ (self.delta0 + road) - np.array(
            [w * math.cos(th), -self.h * w * math.sin(th), 0.0])
        self._qq[:3] = np.linalg.solve(kmat, rhs).tolist()

    def _forces_now(self) -> WheelForces:
        ts = self.terrain.sample(self.s_m + self.a)
        rz = self._normal_loads(ts)
        n = self.vehicle.n_wheels
        return WheelForces(np.zeros(n), np.zeros(n), np.zeros(n), rz,
                           ts.rolling_resistance * rz, self._radius(rz), ts.friction)

    def _normal_loads(self, ts: TerrainSample) -> FloatArray:
        q, qd = self.q, self.qd
        comp = self.delta0 + ts.road_z_m - (q[0] + q[1] * self.a + q[2] * self.b)
        rate = ts.road_slope * self.vx - (qd[0] + qd[1] * self.a + qd[2] * self.b)
        return np.asarray(np.maximum(self.k * comp + self.c * rate, 0.0), dtype=float)

    def _radius(self, rz: FloatArray) -> FloatArray:
        sens = self.options.radius_load_sensitivity_mpn
        if sens == 0.0:
            return self.r0
        # relative to the mean static load: the configured radius is the mean loaded radius,
        # so a heavily loaded front wheel rolls on a smaller radius than a light rear one
        return np.asarray(self.r0 - sens * (rz - self._mean_static_n), dtype=float)

    # ------------------------------------------------------------------ public
    def set_steer(self, steer_rad: FloatArray) -> None:
        """Road-wheel steer angles (left +), rad; held until changed."""
        steer = np.asarray(steer_rad, dtype=float)
        if steer.shape == self.steer_rad.shape and np.array_equal(steer, self.steer_rad):
            return
        self.steer_rad = steer.copy()
        self._update_geometry()

    def _update_geometry(self) -> None:
        """Per wheel, as tuples of Python floats: the suspension and wheel constants with
        the rows of the wheel matrix ([vx, vy, r] → u, w: the contact-point velocity
        vx − b r, vy + a r rotated into the wheel frame), and the rows of the force matrix
        ([F_l − R, −F_s] in the wheel frame → ΣF_x, ΣF_y, M_z at the CG)."""
        wheel_c: list[tuple[float, ...]] = []
        force_c: list[tuple[float, ...]] = []
        for susp, st, j, r0 in zip(self._susp, self.steer_rad.tolist(), self._j_list,
                                   self._r0_list, strict=True):
            a, b = susp[6], susp[7]
            cs, sn = math.cos(st), math.sin(st)
            wheel_c.append((*susp, cs, sn, -b * cs + a * sn, -sn, cs, b * sn + a * cs, j, r0))
            force_c.append((cs, sn, sn, -cs, a * sn - b * cs, -a * cs - b * sn))
        self._wheel_c = wheel_c
        self._uw_c = [x[8:14] for x in wheel_c]
        self._force_c = force_c

    def _sample_slow(self, dt: float) -> None:
        """Sample the terrain now and where the wheels will be ``TERRAIN_EVERY`` steps on;
        between the two the road input is interpolated linearly, μ, f, B, C, E are held."""
        horizon = TERRAIN_EVERY * dt * self.vx
        pos = self.s_m + self.a
        rows, shape, ahead = self.terrain.fields_pair(pos, pos + horizon)
        vx = self.vx
        road0 = [kd + k * z + c * sl * vx for kd, k, c, (_mu, _f, z, sl)
                 in zip(self._kd0_list, self._k_list, self._c_list, rows.tolist(), strict=True)]
        road1 = [kd + k * z + c * sl * vx for kd, k, c, (_mu, _f, z, sl)
                 in zip(self._kd0_list, self._k_list, self._c_list, ahead.tolist(), strict=True)]
        inv = 1.0 / TERRAIN_EVERY
        self._droad = [(r1 - r0) * inv for r0, r1 in zip(road0, road1, strict=True)]
        # the first step of the period adds droad back
        self._road = [r0 - d for r0, d in zip(road0, self._droad, strict=True)]
        self._mu = rows[:, 0].copy()
        self._froll = rows[:, 1].copy()
        self._surf_w = [(mu, fr, b_, c_, e_, b_ * c_, drd) for (mu, fr, _z, _s), (b_, c_, e_), drd
                        in zip(rows.tolist(), shape.tolist(), self._droad, strict=True)]
        self._grade = self.terrain.grade_rad(self.s_m)
        self._sin_g = math.sin(self._grade)
        self._weight_cos = self._weight * math.cos(self._grade)
        # tanh(u / 0.05) is 1 to 1e-4 above 0.25 m/s: skip it while every wheel is faster
        self._forward = self.vx - abs(self.r) * self._max_abs_b > 4.0 * V_EPS_MPS
        self._roll_full = self.vx > 0.5 and abs(self.r) * self._max_abs_b < 0.1
        self._slow_k = 0

    def step(self, wheel_torque_nm: FloatArray, dt: float) -> None:
        """Advance by ``dt`` seconds with the given torques at the wheels (N·m)."""
        self.step_list(np.asarray(wheel_torque_nm, dtype=float).tolist(), dt)

    def step_list(self, torque: list[float], dt: float) -> None:
        """:meth:`step` with the torques as a list of floats (the simulation's hot path).

        A scalar loop over the wheels with ``math``: on 8 wheels this is several times
        faster than the same arithmetic as numpy calls on 8-element arrays."""
        if self._slow_k >= TERRAIN_EVERY or dt != self._dt:
            if dt != self._dt:
                self._set_dt(dt)
            self._sample_slow(dt)
        self._slow_k += 1
        vx, vy, r = self.vx, self.vy, self.r
        q0, q1, q2, qd0, qd1, qd2 = self._qq
        sens, mean_static = self._sens, self._mean_static_n
        forward, roll_full = self._forward, self._roll_full
        atan, sin, cos, tanh, sqrt = math.atan, math.sin, math.cos, math.tanh, math.sqrt
        sum_fw = sum_kj = 0.0
        g0 = g1 = g2 = 0.0
        road: list[float] = []
        # per wheel: rz, roll, rad, f0, kw, g, a_w, d, u, w, bc, slip
        st: list[tuple[float, ...]] = []
        for ((k, ka, kb, c, ca, cb, wa, wb, uvx, uvy, ur, wvx, wvy, wr, j, r0),
             (mu, froll, bb, cc, ee, bc, drd), rd, om, t) in zip(
                self._wheel_c, self._surf_w, self._road, self._om, torque, strict=True):
            rd += drd
            road.append(rd)
            rz = rd - (q0 * k + q1 * ka + q2 * kb + qd0 * c + qd1 * ca + qd2 * cb)
            if rz < 0.0:
                rz = 0.0
            g0 += rz
            g1 += rz * wa
            g2 += rz * wb
            rad = r0 if sens == 0.0 else r0 - sens * (rz - mean_static)
            dt_rad = rad * dt
            u = vx * uvx + vy * uvy + r * ur
            w = vx * wvx + vy * wvy + r * wr
            vt = om * rad
            if forward:
                # every contact point moves forward faster than v_eps and no wheel can turn
                # backwards that fast within one terrain period: max(|ωr|, |u|) = max(ωr, u)
                inv_den = 1.0 / (vt if vt > u else u)
            else:
                inv_den = 1.0 / max(abs(vt), abs(u), V_EPS_MPS)
            slip = (vt - u) * inv_den
            # Magic Formula (the core.tire formula, inlined so F and its slope share work)
            d = mu * rz
            x = bb * slip
            phi = x - ee * (x - atan(x))
            cat = cc * atan(phi)
            f0 = d * sin(cat)
            # dF/dω for the implicit step, without the factor (1 − E + E/(1 + x²)) ≤ 1: a
            # slightly stiffer Jacobian, i.e. it errs on the stable (over-damped) side.
            dc = d * cos(cat)
            kw = (dc if dc > 0.0 else 0.0) * (bc / (phi * phi + 1.0)) * (rad * inv_den)
            g = 1.0 / (j + dt_rad * kw)
            a_w = t * dt - dt_rad * f0
            kwg = kw * g
            roll = froll * rz if roll_full else (froll * rz) * tanh(u * _INV_V_ROLL)
            sum_fw += (f0 + kwg * a_w) - roll
            sum_kj += kwg * (j / rad)
            st.append((rz, roll, rad, f0, kw, g, a_w, d, u, w, bc, slip))
        self._road = road
        # Wheels and chassis implicitly together (linearised): F_i = f0 + kw (Δω_i − Δu/r_i),
        # J Δω_i = dt (T_i − r_i F_i), m Δu = dt (Σ F_i − rest).  Eliminating Δω_i gives
        # F_i = F_i^w − kw J Δu / (r D_i), D_i = J + dt r kw, and a scalar equation for Δu.
        # Without the chassis term the tyre would see the new ω against the old speed: a
        # one-step lag that biases the slip by ~10 % while accelerating.
        m = self.m
        sin_g = self._sin_g
        drag = self.drag_k * vx * abs(vx)
        rest = drag + self._weight * sin_g - m * vy * r
        du = dt * (sum_fw - rest) / (m + dt * sum_kj)
        dudt = dt * du
        fx = fy = mz = 0.0
        st2: list[tuple[float, ...]] = []
        for (_rz, roll, rad, f0, kw, g, a_w, d, u, w, bc, _slip), (
                fxl, fxs, fyl, fys, mzl, mzs) in zip(st, self._force_c, strict=True):
            d_om = (a_w + dudt * kw) * g
            fl = f0 + kw * (d_om - du / rad)
            # side force inside the friction ellipse, cornering stiffness B C F_y,max
            e2 = (d - fl) * (d + fl)
            au = abs(u)
            # fs is minus the side force (it opposes w); the force rows account for the sign
            fs = (sqrt(e2) if e2 > 0.0 else 0.0) * tanh(
                bc * w / (au if au > V_LAT_FLOOR_MPS else V_LAT_FLOOR_MPS))
            fl_ch = fl - roll
            fx += fxl * fl_ch + fxs * fs
            fy += fyl * fl_ch + fys * fs
            mz += mzl * fl_ch + mzs * fs
            st2.append((d_om, fl, fs, roll, rad))
        ax_body = (fx - drag - self._weight * sin_g) / m
        vx_new = vx + dt * (ax_body + vy * r)
        vy_new = vy + dt * (fy / m - vx * r)
        r_new = r + dt * mz / self.iz
        vx_m, vy_m, r_m = 0.5 * (vx + vx_new), 0.5 * (vy + vy_new), 0.5 * (r + r_new)
        # slip: F (ω r − u); lateral: −F_y w (fs is −F_y); rolling: R u
        e_slip = e_lat = e_roll = 0.0
        om_new: list[float] = []
        om_mid: list[float] = []
        wpos: list[float] = []
        wall: list[float] = []
        for (d_om, fl, fs, roll, rad), (uvx, uvy, ur, wvx, wvy, wr), om, t, wp, wa in zip(
                st2, self._uw_c, self._om, torque, self._wheel_pos, self._wheel_all,
                strict=True):
            om_m = om + 0.5 * d_om
            om_new.append(om + d_om)
            om_mid.append(om_m)
            u_m = vx_m * uvx + vy_m * uvy + r_m * ur
            e_slip += fl * (rad * om_m - u_m)
            e_lat += fs * (vx_m * wvx + vy_m * wvy + r_m * wr)
            e_roll += roll * u_m
            p_dt = t * om_m * dt
            wpos.append(wp + p_dt if p_dt > 0.0 else wp)
            wall.append(wa + p_dt)
        self._wheel_pos, self._wheel_all = wpos, wall
        bk = self.books
        bk.slip_j += e_slip * dt
        bk.lat_slip_j += e_lat * dt
        bk.rolling_j += e_roll * dt
        bk.drag_j += drag * vx_m * dt
        # suspension: semi-implicit Euler on heave, pitch, roll (G @ R_z = Σ R, Σ R a, Σ R b)
        ii = self._inv_inertia_dt
        qd0 += (g0 - self._weight_cos) * ii[0]
        qd1 += (g1 + self.h * fx) * ii[1]
        qd2 += (g2 + self.h * fy) * ii[2]
        self._qq = [q0 + qd0 * dt, q1 + qd1 * dt, q2 + qd2 * dt, qd0, qd1, qd2]
        # chassis pose along the path
        self.s_m += vx_m * dt
        self.elev_m += sin_g * vx_m * dt
        self.psi += r_m * dt
        self.y_m += vy_m * dt
        self.vx, self.vy, self.r = vx_new, vy_new, r_new
        self.ax, self.ay = ax_body, fy / m
        self._om = om_new
        self._om_mid = om_mid
        self.t_s += dt
        self.steps += 1
        self._torque = torque
        self._st, self._st2 = st, st2
        self._forces = None

    def _set_dt(self, dt: float) -> None:
        self._dt = dt
        self._inv_inertia_dt = tuple(x * dt for x in self._inv_inertia)

    @property
    def omega(self) -> FloatArray:
        """Wheel angular speeds, rad/s (a copy)."""
        return np.array(self._om)

    @omega.setter
    def omega(self, value: FloatArray) -> None:
        self._om = np.asarray(value, dtype=float).tolist()

    @property
    def omega_list(self) -> list[float]:
        """The wheel speeds as the plant's own list (rad/s; read only, replaced each step)."""
        return self._om

    @property
    def omega_mid_list(self) -> list[float]:
        """The mid-step wheel speeds of the last step as a list (rad/s; read only)."""
        return self._om_mid

    @property
    def omega_mid(self) -> FloatArray:
        """Mid-step wheel speeds of the last step, rad/s (a copy)."""
        return np.array(self._om_mid)

    @property
    def wheel_torque_nm(self) -> FloatArray:
        """Wheel torques of the last step, N·m (a copy)."""
        return np.array(self._torque, dtype=float)

    @property
    def q(self) -> FloatArray:
        """Heave (m, up), pitch (rad, nose up), roll (rad, left up) of the chassis."""
        return np.array(self._qq[:3])

    @property
    def qd(self) -> FloatArray:
        return np.array(self._qq[3:])

    def suspension_state(self) -> tuple[float, float, float, float, float, float]:
        """``q`` then ``qd`` as Python floats."""
        q0, q1, q2, qd0, qd1, qd2 = self._qq
        return q0, q1, q2, qd0, qd1, qd2

    @property
    def wheel_pos_j(self) -> FloatArray:
        """Per wheel ∫max(T ω, 0) dt, J (power flowing into the wheel)."""
        return np.array(self._wheel_pos)

    @property
    def wheel_neg_j(self) -> FloatArray:
        """Per wheel ∫min(T ω, 0) dt, J (power flowing back from the wheel, ≤ 0)."""
        return np.asarray(np.array(self._wheel_all) - np.array(self._wheel_pos), dtype=float)

    @property
    def forces(self) -> WheelForces:
        """Per-wheel tyre quantities of the last step (arrays, built once per step)."""
        if self._forces is None:
            st, st2 = self._st, self._st2
            rad = np.array([x[2] for x in st]) if self._sens != 0.0 else self.r0
            self._forces = WheelForces(
                np.array([x[11] for x in st]), np.array([x[1] for x in st2]),
                -np.array([x[2] for x in st2]), np.array([x[0] for x in st]),
                np.array([x[1] for x in st]), rad, self._mu)
        return self._forces

    # ------------------------------------------------------------------ energy
    def wheel_input_j(self) -> float:
        """Σ∫T_i ω_i dt since the start, J (eq. 6 integrated)."""
        return float(np.sum(self.wheel_pos_j) + np.sum(self.wheel_neg_j))

    def kinetic_j(self) -> float:
        """Planar kinetic energy: chassis translation + yaw + wheel spin, J."""
        return float(0.5 * self.m * (self.vx ** 2 + self.vy ** 2) + 0.5 * self.iz * self.r ** 2
                     + 0.5 * float(self.j @ (self.omega ** 2)))

    def potential_j(self) -> float:
        """m g h relative to the start, J."""
        return float(self.m * GRAVITY_MPS2 * self.elev_m)

    def speed_of_wheels_mps(self) -> FloatArray:
        """Theoretical wheel velocities ω r, m/s."""
        return np.asarray(self.omega * self.forces.radius_m, dtype=float)
