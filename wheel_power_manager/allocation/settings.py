"""Tuning of the allocators (iterations, tolerances, weights).  Defaults suit 4–32 wheels."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AllocatorSettings:
    """All allocator knobs; units in the names, scaled quantities say so."""

    #: the cost uses max(V_x, this) so the loss model stays well conditioned near standstill
    #: (the true loss → 0 with V_x, which would make every split equally "optimal"), m/s
    speed_floor_mps: float = 0.5
    #: peak force is used as μ R_z (1 − margin): the slope of the tyre is zero at the peak
    peak_margin: float = 0.005
    #: re-linearisations (QP solves) allowed inside one cycle
    max_relinearisations: int = 8
    #: stop re-linearising when the estimated loss gap of the current point, from the
    #: true-vs-model gradient mismatch, is below this fraction of the loss
    relative_gap_tol: float = 2e-5
    #: OSQP limits and tolerances (variables are scaled to O(1), see qp.py)
    osqp_max_iter: int = 400
    osqp_time_limit_s: float = 1e-2
    osqp_eps_abs: float = 1e-6
    osqp_eps_rel: float = 1e-6
    #: take each QP's structured optimum (qp_start.py: one multiplier, or two with a yaw
    #: demand) as the SQP step and warm-start OSQP there; OSQP then solves only the QP whose
    #: point is returned (and every QP after a start it did not confirm).  False: OSQP
    #: solves every QP from its last iterate
    structured_start: bool = True
    #: weight of the yaw-moment slack relative to the (scaled) loss curvature
    yaw_weight: float = 1e3
    #: own residual checks after the solve: |Σ F − target| ≤ abs + rel·|target|, N
    force_residual_abs_n: float = 1e-3
    force_residual_rel: float = 1e-5
    #: how far a QP iterate may sit outside a wheel's bounds (N, plus a fraction of the mean
    #: peak force) before the solve is rejected; inside that it is projected back onto the
    #: bounds and Σ F repaired, and the final result is checked strictly
    bound_tolerance_n: float = 1.0
    iterate_tolerance: float = 0.05
    #: a wheel within this fraction of its bound range counts as saturated
    saturation_fraction: float = 1e-3
