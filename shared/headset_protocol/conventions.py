"""Coordinate conventions at the headset boundary, the one place they are converted.

The bus is right-handed, z up, with a headset's body axes x forward, y left, z up (REP-103). Unity is
left-handed, y up, z forward, x right. A Unity point maps by ``M = [[0,0,1], [-1,0,0], [0,1,0]]``
(det -1, a change of handedness); a rotation conjugates, ``R_rh = M R_unity Mᵀ``, which for
quaternions is ``(x, y, z, w)_unity -> (-z, x, -y, w)_rh``.
"""

from __future__ import annotations

import numpy as np

from shared.headset_protocol.protocol import Convention

UNITY_TO_RH = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
RH_TO_UNITY = UNITY_TO_RH.T


def point_to_rh(convention: Convention, p: tuple[float, ...]) -> tuple[float, float, float]:
    if convention == "rh_zup":
        return float(p[0]), float(p[1]), float(p[2])
    return float(p[2]), float(-p[0]), float(p[1])


def quat_to_rh(convention: Convention, q: tuple[float, ...]) -> tuple[float, float, float, float]:
    if convention == "rh_zup":
        return float(q[0]), float(q[1]), float(q[2]), float(q[3])
    x, y, z, w = q
    return float(-z), float(x), float(-y), float(w)


def points_from_rh(convention: Convention, points: np.ndarray) -> np.ndarray:
    """(n, 3) bus-frame points or vectors in the client's convention."""
    if convention == "rh_zup":
        return points
    return points @ UNITY_TO_RH  # row vectors: p_unity = Mᵀ p_rh  <=>  p_unity_row = p_rh_row M


def quat_from_rh(convention: Convention, q: tuple[float, ...]) -> tuple[float, float, float, float]:
    if convention == "rh_zup":
        return float(q[0]), float(q[1]), float(q[2]), float(q[3])
    a, b, c, w = q
    return float(b), float(-c), float(-a), float(w)


def yaw_quats_from_rh(convention: Convention, yaw: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions of rotations by ``yaw`` about the up axis, in the client's convention."""
    s, c = np.sin(yaw / 2.0), np.cos(yaw / 2.0)
    zeros = np.zeros_like(yaw)
    if convention == "rh_zup":
        return np.stack([zeros, zeros, s, c], axis=1)
    # (0, 0, s, c)_rh -> (b, -c, -a) = (0, -s, 0): about Unity's up axis, the other handedness.
    return np.stack([zeros, -s, zeros, c], axis=1)
