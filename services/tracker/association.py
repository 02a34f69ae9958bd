"""Detections to tracks: Mahalanobis gate, then the optimal one-to-one assignment (Hungarian)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

GATE_CHI2_3DOF_99 = 11.345  # 99% of a correct 3D measurement falls inside


def mahalanobis(
    predicted: np.ndarray,
    s: np.ndarray,
    z: np.ndarray,
    velocity: np.ndarray | None = None,
    dt: np.ndarray | None = None,
) -> np.ndarray:
    """(T, D) squared Mahalanobis distances of detections z (D, 3) from predictions (T, 3), S (T, 3, 3).

    With ``velocity`` (T, 3) and ``dt`` (D,), each detection is compared with each prediction moved on
    to that detection's own time (dt after the predictions' time)."""
    s_inv = np.linalg.inv(s)  # (T, k, k)
    k = predicted.shape[1]
    if k == 3:  # the quadratic form term by term on (T, D) planes: half the batched matmul's time
        d = [z[None, :, a] - predicted[:, None, a] for a in range(3)]
        if velocity is not None and dt is not None:
            d = [d[a] - velocity[:, None, a] * dt[None, :] for a in range(3)]
        i = s_inv.reshape(-1, 9)[:, :, None]
        return np.asarray(
            i[:, 0] * d[0] * d[0]
            + i[:, 4] * d[1] * d[1]
            + i[:, 8] * d[2] * d[2]
            + 2.0 * (i[:, 1] * d[0] * d[1] + i[:, 2] * d[0] * d[2] + i[:, 5] * d[1] * d[2])
        )
    diff = z[None, :, :] - predicted[:, None, :]  # (T, D, k)
    if velocity is not None and dt is not None:
        diff -= velocity[:, None, :] * dt[None, :, None]
    return np.asarray(((diff @ s_inv) * diff).sum(axis=2))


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
    d2 = mahalanobis(predicted, s, z, velocity, dt)
    if allowed is not None:
        d2 = np.where(allowed, d2, np.inf)
    # the likelihood cost: d² + ln|S| prefers the confident track when two compete
    cost = d2 + np.log(np.linalg.det(s))[:, None]
    cost = np.where(d2 <= gate, cost, 1e9)
    rows, cols = linear_sum_assignment(cost)
    inside = d2[rows, cols] <= gate
    rows, cols = rows[inside], cols[inside]
    return rows, cols, _others(rows, n_tracks), _others(cols, n_dets)


def _others(taken: np.ndarray, n: int) -> np.ndarray:
    free = np.ones(n, bool)
    free[taken] = False
    return np.nonzero(free)[0]
