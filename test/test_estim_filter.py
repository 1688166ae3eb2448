"""The hand-written Schmidt update of the speed filter against filterpy's own update."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from wheel_power_manager.estimation.speed import IDX_SCALE, N_STATE, schmidt_update


def _filter(rng: np.random.Generator) -> KalmanFilter:
    kf = KalmanFilter(dim_x=N_STATE, dim_z=1)
    kf.x = rng.normal(size=N_STATE)
    a = rng.normal(size=(N_STATE, N_STATE))
    kf.P = a @ a.T + 0.1 * np.eye(N_STATE)
    return kf


def test_schmidt_update_equals_filterpy_update_with_the_consider_row_zeroed() -> None:
    rng = np.random.default_rng(3)
    for m in (1, 2, 3, 4):
        for _ in range(20):
            ref = _filter(rng)
            mine = KalmanFilter(dim_x=N_STATE, dim_z=1)
            mine.x = ref.x.copy()
            mine.P = ref.P.copy()
            h = rng.normal(size=(m, N_STATE))
            z = rng.normal(size=m)
            r = np.diag(rng.uniform(0.01, 1.0, size=m))
            # The reference: filterpy's update, then the Schmidt correction (Joseph form).
            x0, p0 = ref.x.copy(), ref.P.copy()
            ref.update(z, R=r, H=h)
            k = np.array(ref.K, dtype=float).reshape(N_STATE, m)
            k[IDX_SCALE, :] = 0.0
            x_ref = x0 + k @ np.asarray(ref.y, dtype=float).reshape(m)
            ikh = np.eye(N_STATE) - k @ h
            p_ref = ikh @ p0 @ ikh.T + k @ r @ k.T

            schmidt_update(mine, z, r, h, np.eye(N_STATE))
            np.testing.assert_allclose(mine.x, x_ref, rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(mine.P, p_ref, rtol=0.0, atol=1e-12)
            assert mine.x[IDX_SCALE] == x0[IDX_SCALE]  # a consider state does not move
            np.testing.assert_allclose(mine.y, ref.y, rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(mine.S, ref.S, rtol=0.0, atol=1e-12)

