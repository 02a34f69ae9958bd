"""The paper's 3D Kalman filter, batched over tracks.

State x = [x, y, z, vx, vy, vz]; constant velocity:

    A = [[I, dt·I], [0, I]],  H = [I 0],  Q = diag(λ², λ², λ², μ², μ², μ²),  R = σ² I

λ and μ are the position and velocity uncertainty per revolution (the paper's step, 0.1 s); with a
real dt that differs (20 Hz sensors, unsynchronised sensors updating one track set) Q is scaled by
dt / 0.1 s so the filter means the same at any update rate.

The covariance update uses the Joseph form, P = (I − KH) P (I − KH)ᵀ + K R Kᵀ: algebraically equal to the
paper's P = (I − KH) P, but it stays symmetric positive definite under rounding (the short form loses
symmetry after thousands of steps, and a non-SPD P makes gating and the gain meaningless).

One addition to the paper here, for road vehicles (``constrain_heading``, per class in the tracker's
settings, cars by default; an empty ``heading_sd_rad`` gives the paper's filter alone): a car moves along
its body axis, which its box shows, so after each position update the velocity across the box's heading
is measured as zero. (The tracker adds one more: μ raised while a track's innovations keep one sign,
``manoeuvre_gain``.) A constant-velocity filter's velocity lags a turn, still pointing where the car was
going (ped_vehicle, 10 seeds: velocity RMSE 0.31 m/s without it, 0.19 with it:
``arcas eval-tracking --scene ped_vehicle --seeds 1-10 --json`` with and without ``--paper-filter``).
"""

from __future__ import annotations

import numpy as np

NOMINAL_STEP_S = 0.1
H = np.hstack([np.eye(3), np.zeros((3, 3))])
I6 = np.eye(6)


def transition(dt: np.ndarray) -> np.ndarray:
    """(N, 6, 6) constant-velocity A for each track's dt."""
    a = np.broadcast_to(I6, (len(dt), 6, 6)).copy()
    a[:, 0, 3] = a[:, 1, 4] = a[:, 2, 5] = dt
    return a


def process_noise(dt: np.ndarray, lam: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """(N, 6, 6) Q = diag(λ², λ², λ², μ², μ², μ²) · dt / 0.1 s."""
    scale = np.maximum(dt, 0.0) / NOMINAL_STEP_S
    q = np.zeros((len(dt), 6, 6))
    idx = np.arange(3)
    q[:, idx, idx] = (lam**2 * scale)[:, None]
    q[:, idx + 3, idx + 3] = (mu**2 * scale)[:, None]
    return q


def predict(
    x: np.ndarray, p: np.ndarray, dt: np.ndarray, lam: np.ndarray, mu: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """x (N, 6), P (N, 6, 6) advanced by dt (N,): x = A x, P = A P Aᵀ + Q."""
    a = transition(dt)
    x = np.einsum("nij,nj->ni", a, x)
    p = a @ p @ a.transpose(0, 2, 1) + process_noise(dt, lam, mu)
    return x, p


def innovation(x: np.ndarray, p: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(N, 3, 3) S = H P Hᵀ + R."""
    return p[:, :3, :3] + (sigma**2)[:, None, None] * np.eye(3)


def symmetric_inverse_3x3(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses (N, 3, 3) and determinants (N,) of symmetric 3×3 matrices, by cofactors: a dozen array
    operations instead of ``np.linalg.inv`` and ``det``'s per-matrix LAPACK calls (tested against both)."""
    cof, det = symmetric_cofactors_3x3(s)
    a, b, c, d, e, f = cof
    return np.stack([a, b, c, b, d, e, c, e, f], axis=1).reshape(-1, 3, 3) / det[:, None, None], det


def symmetric_cofactors_3x3(s: np.ndarray) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """The six distinct cofactors (00, 01, 02, 11, 12, 22) of symmetric 3×3 matrices, and their
    determinants: the inverse is the cofactors over the determinant."""
    a, b, c, _, d, e, _, _, f = s.reshape(-1, 9).T
    cof = (d * f - e * e, c * e - b * f, b * e - c * d, a * f - c * c, b * c - a * e, a * d - b * b)
    return cof, a * cof[0] + b * cof[1] + c * cof[2]


def normalised_square(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) vᵀ S⁻¹ v for symmetric 3×3 S (N, 3, 3) and v (N, 3), from S's cofactors."""
    (c00, c01, c02, c11, c12, c22), det = symmetric_cofactors_3x3(s)
    a, b, c = v[:, 0], v[:, 1], v[:, 2]
    return np.asarray(
        (c00 * a * a + c11 * b * b + c22 * c * c + 2.0 * (c01 * a * b + c02 * a * c + c12 * b * c)) / det
    )


def update(x: np.ndarray, p: np.ndarray, z: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measurement z (N, 3) of each track: K = P Hᵀ S⁻¹, x += K (z − H x), Joseph-form P."""
    r = (sigma**2)[:, None, None] * np.eye(3)
    s = p[:, :3, :3] + r
    k = p[:, :, :3] @ symmetric_inverse_3x3(s)[0]  # P Hᵀ = P[:, :, :3]
    x = x + np.einsum("nij,nj->ni", k, z - x[:, :3])
    i_kh = I6 - k @ H
    p = i_kh @ p @ i_kh.transpose(0, 2, 1) + k @ r @ k.transpose(0, 2, 1)
    return x, p


def constrain_heading(
    x: np.ndarray, p: np.ndarray, heading: np.ndarray, sd_mps: np.ndarray, gate: float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """A road vehicle moves along its body axis: the pseudo-measurement n · v = 0 (n the unit normal to the
    measured heading, sd ``sd_mps``), a linear update h = [0 0 0 nₓ n_y 0] with Joseph-form P. Rows whose
    normalised innovation (χ², one degree of freedom) exceeds ``gate`` are left as they were: a heading
    that disagrees that much with the track is a bad box, not a turn."""
    n = np.column_stack([-np.sin(heading), np.cos(heading)])  # (N, 2)
    h = np.zeros((len(x), 6))
    h[:, 3:5] = n
    ph = np.einsum("nij,nj->ni", p, h)  # P hᵀ
    s = np.einsum("ni,ni->n", h, ph) + sd_mps**2
    nu = -np.einsum("ni,ni->n", h, x)
    k = np.where((nu**2 / s <= gate)[:, None], ph / s[:, None], 0.0)
    x = x + k * nu[:, None]
    i_kh = I6 - k[:, :, None] * h[:, None, :]
    p = i_kh @ p @ i_kh.transpose(0, 2, 1) + (sd_mps**2)[:, None, None] * k[:, :, None] * k[:, None, :]
    return x, p
