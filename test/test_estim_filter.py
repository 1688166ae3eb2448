"""The speed filter's compiled predict/update against filterpy's own, on filterpy objects."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from wheel_power_manager.estimation import EstimatorSettings
from wheel_power_manager.estimation.speed import (
    IDX_SCALE,
    KO_ROWS,
    N_SCRATCH,
    N_STATE,
    SpeedFilter,
    kf_predict,
    kf_update,
)


def _filter(rng: np.random.Generator) -> KalmanFilter:
    kf = KalmanFilter(dim_x=N_STATE, dim_z=1)
    kf.x = rng.normal(size=N_STATE)
    a = rng.normal(size=(N_STATE, N_STATE))
    kf.P = a @ a.T + 0.1 * np.eye(N_STATE)
    return kf


def _scratch() -> np.ndarray:
    """The kernels' temporaries, full of NaN: a temporary read before it is written would
    make the result NaN."""
    return np.full((N_SCRATCH, KO_ROWS, N_STATE), np.nan)


def _close(a: object, b: object) -> None:
    np.testing.assert_allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float),
                               rtol=0.0, atol=1e-12)


def test_predict_equals_filterpy_predict() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        ref = _filter(rng)
        x, p = ref.x.copy(), ref.P.copy()
        f = np.eye(N_STATE)
        f[0, 1] = rng.uniform(0.001, 0.3)
        b = rng.normal(size=(N_STATE, N_STATE))
        q = 0.01 * (b @ b.T)
        ref.predict(F=f, Q=q)
        x_prior, p_prior = np.zeros(N_STATE), np.zeros((N_STATE, N_STATE))
        kf_predict(x, p, f, q, x_prior, p_prior, _scratch())
        _close(x, ref.x)
        _close(p, ref.P)
        _close(x_prior, ref.x_prior)
        _close(p_prior, ref.P_prior)


def _update_pair(rng: np.random.Generator, m: int, consider: int) -> None:
    ref = _filter(rng)
    x, p = ref.x.copy(), ref.P.copy()
    h = rng.normal(size=(m, N_STATE))
    z = rng.normal(size=m)
    r = rng.uniform(0.01, 1.0, size=m)
    x0, p0 = ref.x.copy(), ref.P.copy()
    ref.update(z, R=np.diag(r), H=h)
    k_ref = np.array(ref.K, dtype=float).reshape(N_STATE, m)
    if consider >= 0:
        # The reference Schmidt update: filterpy's gain with the consider row zeroed,
        # Joseph form (valid for any gain).
        k_ref[consider, :] = 0.0
        x_ref = x0 + k_ref @ np.asarray(ref.y, dtype=float).reshape(m)
        ikh = np.eye(N_STATE) - k_ref @ h
        p_ref = ikh @ p0 @ ikh.T + k_ref @ np.diag(r) @ k_ref.T
    else:
        x_ref, p_ref = ref.x, ref.P
    p_ref = 0.5 * (p_ref + p_ref.T)  # the estimator symmetrises after every update
    hbuf = np.zeros((4, N_STATE))
    hbuf[:m] = h
    y, s, si, k = np.zeros(m), np.zeros((m, m)), np.zeros((m, m)), np.zeros((N_STATE, m))
    x_post, p_post = np.zeros(N_STATE), np.zeros((N_STATE, N_STATE))
    assert kf_update(x, p, hbuf, z, r, consider, y, s, si, k, x_post, p_post, _scratch())
    _close(x, x_ref)
    _close(p, p_ref)
    _close(x_post, x)
    _close(p_post, p)
    _close(y, ref.y)
    _close(s, ref.S)
    _close(si, ref.SI)
    _close(k, k_ref)
    if consider >= 0:
        assert x[consider] == x0[consider]  # a consider state does not move


def test_update_equals_filterpy_update() -> None:
    rng = np.random.default_rng(3)
    for m in (1, 2, 3, 4):
        for _ in range(20):
            _update_pair(rng, m, -1)


def test_schmidt_update_equals_filterpy_update_with_the_consider_row_zeroed() -> None:
    rng = np.random.default_rng(4)
    for m in (1, 2, 3, 4):
        for _ in range(20):
            _update_pair(rng, m, IDX_SCALE)


def test_speed_filter_leaves_the_filterpy_object_as_filterpy_would() -> None:
    sf = SpeedFilter(EstimatorSettings(), 0.0)
    sf.initialise(10.0, 0.04)
    kf = sf.kf
    ref = KalmanFilter(dim_x=N_STATE, dim_z=1)
    ref.x, ref.P = kf.x.copy(), kf.P.copy()
    sf.predict(0.01)
    q = sf._q  # the process noise the predict used
    ref.predict(F=sf._f, Q=q)
    _close(kf.x, ref.x)
    _close(kf.P, ref.P)
    _close(kf.x_prior, ref.x_prior)
    sf.add_row((0.0, 1.0, 1.0, 1.0, 0.0), 0.3, 0.0025)
    sf.add_row((1.0, 0.0, 0.0, 0.0, -10.0), 10.05, 0.01)
    assert sf.update(learn_scale=True)
    ref.update(np.array([0.3, 10.05]), R=np.diag([0.0025, 0.01]),
               H=np.array([[0.0, 1.0, 1.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0, -10.0]]))
    _close(kf.x, ref.x)
    _close(kf.P, 0.5 * (ref.P + ref.P.T))
    _close(kf.K, ref.K)
    _close(kf.z, ref.z)
    _close(kf.x_post, ref.x_post)
    assert kf.y.shape == (2,) and kf.S.shape == (2, 2) and kf.K.shape == (N_STATE, 2)
    assert kf.log_likelihood is not None  # recomputed from S and y on demand, as filterpy
