"""Detections to tracks: Mahalanobis gate, then the optimal one-to-one assignment (Hungarian)."""

from __future__ import annotations

import numba
import numpy as np
from scipy.optimize import linear_sum_assignment

from services.tracker.kalman import contiguous_f64, symmetric_inverse_3x3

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
    to that detection's own time (dt after the predictions' time)."""
    d2, _, det = _distances(predicted, s, z, velocity, dt, None, np.inf)
    return d2, det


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
    d2, cost, _ = _distances(predicted, s, z, velocity, dt, allowed, gate)
    rows, cols = linear_sum_assignment(cost)
    inside = d2[rows, cols] <= gate
    rows, cols = rows[inside], cols[inside]
    return rows, cols, _others(rows, n_tracks), _others(cols, n_dets)


def _distances(
    predicted: np.ndarray,
    s: np.ndarray,
    z: np.ndarray,
    velocity: np.ndarray | None,
    dt: np.ndarray | None,
    allowed: np.ndarray | None,
    gate: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """d² (∞ where not allowed), the assignment cost and |S|."""
    if velocity is None or dt is None:
        velocity, dt = np.zeros_like(predicted), np.zeros(len(z))
    if allowed is None:
        allowed = np.ones((len(predicted), len(z)), bool)
    f64 = contiguous_f64
    return _distance_kernel(
        f64(predicted),
        f64(s),
        f64(z),
        f64(velocity),
        f64(dt),
        np.ascontiguousarray(allowed, bool),
        float(gate),
    )


@numba.njit(
    "(f8[:, ::1], f8[:, :, ::1], f8[:, ::1], f8[:, ::1], f8[::1], b1[:, ::1], f8)", cache=True, nogil=True
)
def _distance_kernel(predicted, s, z, velocity, dt, allowed, gate):  # pragma: no cover - compiled
    """One loop over the (track, detection) pairs, S⁻¹ from its cofactors. The cost is the likelihood's,
    d² + ln|S| (it prefers the confident track when two compete), 10⁹ outside the gate."""
    n_tracks, n_dets = predicted.shape[0], z.shape[0]
    d2, cost, det = np.empty((n_tracks, n_dets)), np.empty((n_tracks, n_dets)), np.empty(n_tracks)
    s_inv = np.empty((3, 3))
    for t in range(n_tracks):
        det[t] = symmetric_inverse_3x3(s[t], s_inv)
        log_det = np.log(det[t])
        for d in range(n_dets):
            if not allowed[t, d]:
                d2[t, d], cost[t, d] = np.inf, 1e9
                continue
            e0 = z[d, 0] - predicted[t, 0] - velocity[t, 0] * dt[d]
            e1 = z[d, 1] - predicted[t, 1] - velocity[t, 1] * dt[d]
            e2 = z[d, 2] - predicted[t, 2] - velocity[t, 2] * dt[d]
            q = (
                s_inv[0, 0] * e0 * e0
                + s_inv[1, 1] * e1 * e1
                + s_inv[2, 2] * e2 * e2
                + 2.0 * (s_inv[0, 1] * e0 * e1 + s_inv[0, 2] * e0 * e2 + s_inv[1, 2] * e1 * e2)
            )
            d2[t, d] = q
            cost[t, d] = q + log_det if q <= gate else 1e9
    return d2, cost, det


def _others(taken: np.ndarray, n: int) -> np.ndarray:
    free = np.ones(n, bool)
    free[taken] = False
    return np.nonzero(free)[0]
