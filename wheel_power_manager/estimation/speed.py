"""Central vehicle-speed filter: a 5-state linear Kalman filter (filterpy) on
``x = [V_x (m/s), a_x (m/s²), g sin θ (m/s²), b (m/s², IMU bias), ε (common radius error)]``.

Why this structure: every wheel may be driven, so no wheel is a speed reference.  The wheels
give V through their slip model, the IMU gives ``a + g sin θ + b`` (specific force), the known
torques give ``a + g sin θ`` (force balance) and a ground speed gives V.  Grade and bias enter
the IMU the same way; only the force balance (known torques) or priors tell them apart.
ε is the fractional error common to every wheel's radius (true r = r̂ (1 + ε)): a wheel then
measures ``V/(1 + ε) ≈ V − V̂ ε``, a row whose H changes with V̂ (still linear per cycle).  It
is what keeps the filter honest about a speed that rests on the radii: without a ground speed
its variance stays at the prior and so does the speed's; with one, ε is estimated, fed back
into the radii (``take_scale``) and reset, as in an error-state filter.
All measurements of one cycle go into one stacked update, and the wheels are fused into one
row beforehand (identical H rows with independent noise: the information-weighted mean is
exactly the sequential update).

filterpy's ``KalmanFilter`` holds the state; its predict and update are run as compiled
kernels with the same equations (:func:`kf_predict`, :func:`kf_update`) on the object's own
``x`` and ``P``, leaving ``x_prior``, ``P_prior``, ``K``, ``y``, ``S``, ``SI``, ``z``,
``x_post`` and ``P_post`` as filterpy's own predict/update would (test_estim_filter checks
both against filterpy to 1e-12).  filterpy's calls cost 20–60 µs of small numpy calls here.
Those arrays (x and P too) are views of one buffer, :attr:`SpeedFilter.buf` (``y``, ``S``,
``SI``, ``K``, ``z``: one set per row count, rewritten by each update), which the fused
cycle of :mod:`.fused` takes as one argument.

"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from ..core.jit import kernel
from ..core.vehicle import GRAVITY_MPS2, FloatArray
from .settings import EstimatorSettings
from .wheels import Mat

IDX_SPEED = 0
IDX_ACCEL = 1
IDX_GRADE = 2
IDX_BIAS = 3
IDX_SCALE = 4
N_STATE = 5
MAX_ROWS = 4  # IMU, force balance, wheels, ground speed
# SpeedFilter.buf: everything the filter's kernels read and write, as views of one array
# (the fused cycle of .fused takes it as one argument).  buf[m], m = 1..MAX_ROWS: what an
# m-row update leaves (S, SI, K, y, z in the first m columns of rows KO_*); buf[KB_WORK]:
# F, Q, H and R; buf[KB_P]: P, P_prior, P_post; buf[KB_X] rows 0-2: x, x_prior, x_post.
KO_S, KO_SI, KO_K = 0, MAX_ROWS, 2 * MAX_ROWS
KO_Y = KO_K + N_STATE
KO_Z = KO_Y + 1
KO_ROWS = KO_Z + 1
KB_WORK, KB_P, KB_X = 0, MAX_ROWS + 1, MAX_ROWS + 2
KW_F, KW_Q, KW_H, KW_R = 0, N_STATE, 2 * N_STATE, 2 * N_STATE + MAX_ROWS
# buf[KB_TMP:KB_TMP + 3]: the kernels' temporaries (every one written before it is read), so
# that a cycle allocates none of them: eleven small allocations had cost ~2 µs a cycle with
# the replay's cold caches.  Block KB_TMP: Hᵀ, P Hᵀ, K; +1: I − K H, (I − K H) P, the new P;
# +2: S, S⁻¹, F x, F P.
KB_TMP = MAX_ROWS + 3
N_SCRATCH = 3


@kernel("void(float64[:,:], float64[:,:], float64[:,:])")
def _mul(a: Mat, b: Mat, out: Mat) -> None:
    """``out = a @ b`` (explicit loops: numba's matmul wants contiguous arrays)."""
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@kernel("void(float64[:], float64[:,:], float64[:,:], float64[:,:], float64[:], "
        "float64[:,:], float64[:,:,:])")
def kf_predict(x: Mat, p: Mat, f: Mat, q: Mat, x_prior: Mat, p_prior: Mat, tmp3: Mat
               ) -> None:
    """filterpy's ``predict(F=f, Q=q)``: ``x = F x``, ``P = F P Fᵀ + Q``, in place.
    ``tmp3``: scratch of shape ``(N_SCRATCH, KO_ROWS, N_STATE)`` (buf[KB_TMP:])."""
    n = x.shape[0]
    fx = tmp3[2, 2 * MAX_ROWS]
    for i in range(n):
        fx[i] = 0.0
        for k in range(n):
            fx[i] += f[i, k] * x[k]
    fp = tmp3[2, 2 * MAX_ROWS + 1:2 * MAX_ROWS + 1 + n, :n]
    _mul(f, p, fp)
    for i in range(n):
        x[i] = fx[i]
        x_prior[i] = fx[i]
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += fp[i, k] * f[j, k]
            p[i, j] = acc + q[i, j]
    for i in range(n):
        for j in range(n):
            p_prior[i, j] = p[i, j]


@kernel("boolean(float64[:], float64[:,:], float64[:,:], float64[:], float64[:], int64, "
        "float64[:], float64[:,:], float64[:,:], float64[:,:], float64[:], float64[:,:], "
        "float64[:,:,:])")
def kf_update(x: Mat, p: Mat, h: Mat, z: Mat, r: Mat, consider: int, y: Mat, s: Mat,
              si: Mat, k: Mat, x_post: Mat, p_post: Mat, tmp3: Mat) -> bool:
    """filterpy's ``update(z, R=diag(r), H=h)`` with the first ``len(z)`` rows of ``h``
    (Joseph form, as filterpy), then ``P = (P + Pᵀ)/2``; ``consider`` ≥ 0 makes that state a
    Schmidt consider state (its gain row is zero; Joseph form is valid for any gain).
    Writes y, S, SI, K as filterpy leaves them; returns whether x and P are finite.
    ``tmp3``: scratch as for :func:`kf_predict`."""
    n = x.shape[0]
    m = z.shape[0]
    ht = tmp3[0, 0:n, :m]
    for i in range(m):
        acc = 0.0
        for j in range(n):
            ht[j, i] = h[i, j]
            acc += h[i, j] * x[j]
        y[i] = z[i] - acc
    pht = tmp3[0, n:2 * n, :m]
    _mul(p, ht, pht)
    sm = tmp3[2, 0:m, :m]
    _mul(h[:m, :], pht, sm)
    for i in range(m):
        sm[i, i] += r[i]
    inv = tmp3[2, MAX_ROWS:MAX_ROWS + m, :m]
    inv[:, :] = np.linalg.inv(sm)
    kk = tmp3[0, 2 * n:3 * n, :m]
    _mul(pht, inv, kk)
    if consider >= 0:
        kk[consider, :] = 0.0
    ikh = tmp3[1, 0:n, :n]
    _mul(kk, h[:m, :], ikh)
    for i in range(n):
        for j in range(n):
            ikh[i, j] = (1.0 if i == j else 0.0) - ikh[i, j]
    tmp = tmp3[1, n:2 * n, :n]
    _mul(ikh, p, tmp)
    p_new = tmp3[1, 2 * n:3 * n, :n]
    _mul(tmp, ikh.T, p_new)
    finite = True
    for i in range(n):
        acc = 0.0
        for j in range(m):
            acc += kk[i, j] * y[j]
        x[i] = x[i] + acc
        x_post[i] = x[i]
        finite = finite and math.isfinite(x[i])
    for i in range(n):
        for j in range(n):
            krk = 0.0
            for c in range(m):
                krk += kk[i, c] * r[c] * kk[j, c]
            p_new[i, j] += krk
    for i in range(n):
        for j in range(n):
            v = 0.5 * (p_new[i, j] + p_new[j, i])
            p[i, j] = v
            p_post[i, j] = v
            finite = finite and math.isfinite(v)
    s[:, :] = sm
    si[:, :] = inv
    k[:, :] = kk
    return finite


class SpeedFilter:
    """filterpy ``KalmanFilter`` behind a small interface; see module docstring.

    A cycle adds its rows (:meth:`add_row`) and then calls :meth:`update` once."""

    def __init__(self, settings: EstimatorSettings, grade_prior_rad: float) -> None:
        self._s = settings
        self._grade_prior = grade_prior_rad
        self._kf = KalmanFilter(dim_x=N_STATE, dim_z=1)
        self.buf = b = np.zeros((KB_TMP + N_SCRATCH, KO_ROWS, N_STATE))
        self._tmp3 = b[KB_TMP:KB_TMP + N_SCRATCH]
        w = b[KB_WORK]
        self._f = w[KW_F:KW_F + N_STATE]
        self._f[:] = np.eye(N_STATE)
        self._q = w[KW_Q:KW_Q + N_STATE]
        self._h = w[KW_H:KW_H + MAX_ROWS]
        self._r = w[KW_R, :MAX_ROWS]
        self._z = np.zeros(MAX_ROWS)
        self._rows = 0
        #: what filterpy's update leaves behind (y, S, SI, K, z), per row count, reused
        self._out = [(b[m, KO_Y, :m], b[m, KO_S:KO_S + m, :m], b[m, KO_SI:KO_SI + m, :m],
                      b[m, KO_K:KO_K + N_STATE, :m], b[m, KO_Z, :m])
                     for m in range(MAX_ROWS + 1)]
        #: what publish(m) sets on filterpy (one dict update: its attributes are plain)
        self._pub = [{"y": y, "S": s_, "SI": si, "K": k, "z": z, "_log_likelihood": None,
                      "_likelihood": None, "_mahalanobis": None}
                     for y, s_, si, k, z in self._out]
        #: filterpy's x, x_prior, x_post and P, P_prior, P_post, bound by initialise()
        self._xs = (b[KB_X, 0], b[KB_X, 1], b[KB_X, 2])
        self._ps = (b[KB_P, 0:N_STATE], b[KB_P, N_STATE:2 * N_STATE],
                    b[KB_P, 2 * N_STATE:3 * N_STATE])
        self.initialised = False

    def initialise(self, speed_mps: float, speed_var: float) -> None:
        s = self._s
        kf = self._kf
        x, x_prior, x_post = self._xs
        p, p_prior, p_post = self._ps
        x[:] = [speed_mps, 0.0, GRAVITY_MPS2 * np.sin(self._grade_prior), 0.0, 0.0]
        gstd = GRAVITY_MPS2 * s.grade_prior_std_rad
        p[:] = np.diag([speed_var, 1.0, gstd * gstd, s.bias_prior_std_mps2 ** 2,
                        s.radius_prior_rel_std ** 2])
        x_prior[:] = x
        x_post[:] = x
        p_prior[:] = p
        p_post[:] = p
        kf.x, kf.x_prior, kf.x_post = x, x_prior, x_post
        kf.P, kf.P_prior, kf.P_post = p, p_prior, p_post
        self.initialised = True

    def bound(self) -> bool:
        """Whether filterpy's x, P, x_prior, P_prior, x_post, P_post are still the views of
        :attr:`buf` that :meth:`initialise` bound (what the fused cycle writes)."""
        kf = self._kf
        xs = self._xs
        ps = self._ps
        return (kf.x is xs[0] and kf.P is ps[0] and kf.x_prior is xs[1]
                and kf.P_prior is ps[1] and kf.x_post is xs[2] and kf.P_post is ps[2])

    @property
    def kf(self) -> KalmanFilter:
        return self._kf

    @property
    def x(self) -> FloatArray:
        """The state vector itself (not a copy: read, do not write)."""
        return self._kf.x  # type: ignore[no-any-return]

    @property
    def p(self) -> FloatArray:
        """The covariance itself (not a copy: read, do not write)."""
        return self._kf.P  # type: ignore[no-any-return]

    @property
    def speed_mps(self) -> float:
        return float(self._kf.x[IDX_SPEED])

    @property
    def speed_var(self) -> float:
        return float(self._kf.P[IDX_SPEED, IDX_SPEED])

    def predict(self, dt_s: float) -> None:
        """Constant acceleration over dt, white jerk; grade walks with distance, bias slowly."""
        s = self._s
        self._f[IDX_SPEED, IDX_ACCEL] = dt_s
        q = self._q
        qj = s.jerk_psd
        q[0, 0] = qj * dt_s ** 3 / 3.0
        q[0, 1] = q[1, 0] = qj * dt_s ** 2 / 2.0
        q[1, 1] = qj * dt_s
        q[2, 2] = s.grade_psd * max(abs(float(self._kf.x[IDX_SPEED])), 1.0) * dt_s
        q[3, 3] = s.bias_psd * dt_s
        q[4, 4] = s.radius_psd * dt_s
        kf = self._kf
        kf_predict(kf.x, kf.P, self._f, q, kf.x_prior, kf.P_prior, self._tmp3)
        self._rows = 0

    def add_row(self, h: tuple[float, float, float, float, float], z: float,
                var: float) -> None:
        """One row ``z = h·x + v``, ``v ~ N(0, var)`` for this cycle's update."""
        k = self._rows
        self._h[k] = h
        self._z[k] = z
        self._r[k] = var
        self._rows = k + 1

    def update(self, learn_scale: bool) -> bool:
        """One stacked update with the rows added since :meth:`predict`; False if the state
        became non-finite.

        ``learn_scale`` False makes ε a *consider* state (Schmidt–Kalman): its uncertainty
        still widens the others, but the update may not move it.  Only a ground speed with
        lightly loaded wheels can tell a radius error from slip; anywhere else a radius
        "learned" would be slip the tyre model missed.
        """
        m = self._rows
        self._rows = 0
        kf = self._kf
        if m == 0:
            return self.is_finite()
        y, s, si, k, z = self._out[m]
        z[:] = self._z[:m]
        ok = kf_update(kf.x, kf.P, self._h, z, self._r[:m], -1 if learn_scale else IDX_SCALE,
                       y, s, si, k, kf.x_post, kf.P_post, self._tmp3)
        self.publish(m)
        return bool(ok)

    def publish(self, m: int) -> None:
        """Point filterpy's y, S, SI, K, z at the results of the ``m``-row update that was
        just made (as filterpy's update leaves them)."""
        self._kf.__dict__.update(self._pub[m])

    def take_scale(self) -> float:
        """Hand the estimated common radius error over to the radii and reset it to 0."""
        eps = float(self._kf.x[IDX_SCALE])
        self._kf.x[IDX_SCALE] = 0.0
        return eps

    def inflate_speed(self, extra_var: float) -> None:
        """Admit that the speed is lost (long dropout, re-acquisition): widen its variance."""
        self._kf.P[IDX_SPEED, IDX_SPEED] += extra_var

    def is_finite(self) -> bool:
        return math.isfinite(float(self._kf.x.sum()) + float(self._kf.P.sum()))
