"""The QP of the optimal allocator: its decision vector, rows and fixed sparsity pattern.

Decision vector (all forces scaled by ``F_ref``, the mean peak force, so every entry is O(1)):
``z = [p_1..p_n, m_1..m_n, e_F, e_M]`` with ``F_i = p_i − m_i`` (driving and braking parts,
see wheel_loss.py), ``e_F`` the unallocated force and ``e_M`` the yaw-moment slack.

Constraint rows (fixed sparsity, set up once; explicit zeros kept):

====================  ==========================================  =========================
row                   expression                                  bounds
====================  ==========================================  =========================
0                     Σ p − Σ m + e_F                             = F_req
1                     Σ y p − Σ y m + e_M (y scaled)              = M_z, or free
2 .. n+1              p_i − m_i                                   [lo_i, hi_i]
n+2 .. 2n+1           p_i                                         [0, max(hi_i, 0)]
2n+2 .. 3n+1          m_i                                         [0, max(−lo_i, 0)]
3n+2                  e_F                                         0, or ≥ 0 / ≤ 0 (mobility)
3n+3                  e_M                                         free (yaw demanded) or 0
====================  ==========================================  =========================

Mobility mode (demand outside [Σlo, Σhi]) frees ``e_F`` on the side of the excess with an
exact (linear) penalty priced above every wheel's marginal loss, so the most traction
possible is delivered; a repair step then closes Σ F onto clip(F_req, Σlo, Σhi) exactly.  The
yaw moment is a heavily weighted soft constraint (it yields before traction does).
cycle_kernels.qp_vectors fills ``P``'s diagonal, ``q`` and the row bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..core.vehicle import FloatArray


@dataclass(frozen=True)
class QpLayout:
    """``P`` (diagonal, upper-triangular CSC), ``A`` and where the yaw row's ``y`` entries
    sit in ``A``'s data."""

    P: sp.csc_matrix
    A: sp.csc_matrix
    a_data: FloatArray
    y_idx_p: np.ndarray
    y_idx_m: np.ndarray

    @property
    def n_vars(self) -> int:
        return int(self.P.shape[0])

    @property
    def n_rows(self) -> int:
        return int(self.A.shape[0])


def qp_layout(n: int) -> QpLayout:
    nv = 2 * n + 2
    m = 3 * n + 4
    P = sp.csc_matrix((np.ones(nv), np.arange(nv), np.arange(nv + 1)), shape=(nv, nv))
    # A: column by column, rows sorted inside each column (see the table above).
    rows: list[int] = []
    data: list[float] = []
    indptr = [0]
    for j in range(n):
        rows += [0, 1, 2 + j, 2 + n + j]
        data += [1.0, 0.0, 1.0, 1.0]
        indptr.append(len(rows))
    for j in range(n):
        rows += [0, 1, 2 + j, 2 + 2 * n + j]
        data += [-1.0, 0.0, -1.0, 1.0]
        indptr.append(len(rows))
    rows += [0, 2 + 3 * n]
    data += [1.0, 1.0]
    indptr.append(len(rows))
    rows += [1, 3 + 3 * n]
    data += [1.0, 1.0]
    indptr.append(len(rows))
    a_data = np.asarray(data, dtype=float)
    A = sp.csc_matrix((a_data.copy(), np.asarray(rows), np.asarray(indptr)), shape=(m, nv))
    return QpLayout(P=P, A=A, a_data=a_data, y_idx_p=4 * np.arange(n) + 1,
                    y_idx_m=4 * n + 4 * np.arange(n) + 1)
