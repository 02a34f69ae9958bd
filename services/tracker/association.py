"""Detections to tracks: Mahalanobis gate, then the optimal one-to-one assignment (Hungarian)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.tracker.kalman import symmetric_cofactors_3x3

GATE_CHI2_3DOF_99 = 11.345  # 99% of a correct 3D measurement falls inside


def mahalanobis(
    predicted: np.ndarray,
    s: np.ndarray,
    z: np.ndarray,
    velocity: np.ndarray | None = None,
    dt: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(T, D) squared Mahalanobis distances of detections z (D, 3) from predictions (T, 3), S (T, 3, 3)
    symmetric, and the determinants |S| (T,).

    With ``velocity`` (T, 3) and ``dt`` (D,), each detection is compared with each prediction moved on
    to that detection's own time (dt after the predictions' time). The quadratic form is taken term by
    term on (T, D) planes from S's cofactors (half the batched matmul's time, and no inverse)."""
    cof, det = symmetric_cofactors_3x3(s)
    d = [z[None, :, a] - predicted[:, None, a] for a in range(3)]
    if velocity is not None and dt is not None:
        d = [d[a] - velocity[:, None, a] * dt[None, :] for a in range(3)]
    c00, c01, c02, c11, c12, c22 = (c[:, None] for c in cof)
    quadratic = (
        c00 * d[0] * d[0]
        + c11 * d[1] * d[1]
        + c22 * d[2] * d[2]
        + 2.0 * (c01 * d[0] * d[1] + c02 * d[0] * d[2] + c12 * d[1] * d[2])
    )
    return np.asarray(quadratic / det[:, None]), det


def associate(
    predicted: np.ndarray,
    s: np.ndarray,
    z: np.ndarray,
    velocity: np.ndarray | None = None,
    dt: np.ndarray | None = None,
    gate: float = GATE_CHI2_3DOF_99,
    allowed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(matched tracks, their detections, unmatched tracks, unmatched detections) as index arrays;
    ``velocity``, ``dt`` as in ``mahalanobis``; ``allowed`` (T, D) rules pairs out beyond the gate."""
    n_tracks, n_dets = len(predicted), len(z)
    if n_tracks == 0 or n_dets == 0:
        none = np.empty(0, np.int64)
        return none, none, np.arange(n_tracks), np.arange(n_dets)
    d2, det = mahalanobis(predicted, s, z, velocity, dt)
    if allowed is not None:
        d2 = np.where(allowed, d2, np.inf)
    # the likelihood cost: d² + ln|S| prefers the confident track when two compete
    cost = d2 + np.log(det)[:, None]
    cost = np.where(d2 <= gate, cost, 1e9)
    rows, cols = linear_sum_assignment(cost)
    inside = d2[rows, cols] <= gate
    rows, cols = rows[inside], cols[inside]
    return rows, cols, _others(rows, n_tracks), _others(cols, n_dets)


def _others(taken: np.ndarray, n: int) -> np.ndarray:
    free = np.ones(n, bool)
    free[taken] = False
    return np.nonzero(free)[0]
