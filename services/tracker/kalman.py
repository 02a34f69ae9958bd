"""The paper's 3D Kalman filter, batched over tracks.

State x = [x, y, z, vx, vy, vz]; constant velocity:

    A = [[I, dt·I], [0, I]],  H = [I 0],  Q = diag(λ², λ², λ², μ², μ², μ²),  R = σ² I

λ and μ are the position and velocity uncertainty per revolution (the paper's step, 0.1 s); with a
real dt that differs (20 Hz sensors, unsynchronised sensors updating one track set) Q is scaled by
dt / 0.1 s so the filter means the same at any update rate.

The covariance update uses the Joseph form, P = (I − KH) P (I − KH)ᵀ + K R Kᵀ: algebraically equal to the
paper's P = (I − KH) P, but it stays symmetric positive definite under rounding (the short form loses
symmetry after thousands of steps, and a non-SPD P makes gating and the gain meaningless).

Each function takes every track at once and runs one compiled loop over them (numba): with 50 tracks a
step is a few microseconds, where numpy's batched matrix products spend most of their time per call,
not per track (``arcas bench tracker``: ``filter_p50_ms`` against ``filter_numpy_p50_ms``, the same
step as batched numpy matrix products, and ``filter_per_track_p50_ms``). The products are written out by
block: A P Aᵀ from P's four 3×3 blocks, S⁻¹ from its cofactors. ``tests/test_tracker.py`` checks each
against the textbook matrix equations.

One addition to the paper here, for road vehicles (``constrain_heading``, per class in the tracker's
settings, cars by default; an empty ``heading_sd_rad`` gives the paper's filter alone): a car moves along
its body axis, which its box shows, so after each position update the velocity across the box's heading
is measured as zero. (The tracker adds one more: μ raised while a track's innovations keep one sign,
``manoeuvre_gain``.) A constant-velocity filter's velocity lags a turn, still pointing where the car was
going (ped_vehicle, 10 seeds: velocity RMSE 0.31 m/s without it, 0.19 with it:
``arcas eval-tracking --scene ped_vehicle --seeds 1-10 --json`` with and without ``--paper-filter``).
"""

from __future__ import annotations

import numba
import numpy as np

NOMINAL_STEP_S = 0.1
H = np.hstack([np.eye(3), np.zeros((3, 3))])
I6 = np.eye(6)
_I3 = np.eye(3)


def transition(dt: np.ndarray) -> np.ndarray:
    """(N, 6, 6) constant-velocity A for each track's dt."""
    a = np.broadcast_to(I6, (len(dt), 6, 6)).copy()
    a[:, 0, 3] = a[:, 1, 4] = a[:, 2, 5] = dt
    return a


def contiguous_f64(a: np.ndarray) -> np.ndarray:
    # one compiled specialisation: C-contiguous float64 (a slice or an int array would compile another)
    return np.ascontiguousarray(a, np.float64)


def predict(
    x: np.ndarray, p: np.ndarray, dt: np.ndarray, lam: np.ndarray, mu: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """x (N, 6), P (N, 6, 6) advanced by dt (N,): x = A x, P = A P Aᵀ + Q."""
    return _predict(
        contiguous_f64(x), contiguous_f64(p), contiguous_f64(dt), contiguous_f64(lam), contiguous_f64(mu)
    )


def innovation(x: np.ndarray, p: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(N, 3, 3) S = H P Hᵀ + R."""
    return p[:, :3, :3] + (sigma**2)[:, None, None] * _I3


def update(x: np.ndarray, p: np.ndarray, z: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measurement z (N, 3) of each track: K = P Hᵀ S⁻¹, x += K (z − H x), Joseph-form P."""
    return _update(contiguous_f64(x), contiguous_f64(p), contiguous_f64(z), contiguous_f64(sigma))


def normalised_square(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) vᵀ S⁻¹ v for symmetric 3×3 S (N, 3, 3) and v (N, 3)."""
    return _normalised_square(contiguous_f64(s), contiguous_f64(v))


def constrain_heading(
    x: np.ndarray, p: np.ndarray, heading: np.ndarray, sd_mps: np.ndarray, gate: float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """A road vehicle moves along its body axis: the pseudo-measurement n · v = 0 (n the unit normal to the
    measured heading, sd ``sd_mps``), a linear update h = [0 0 0 nₓ n_y 0] with Joseph-form P. Rows whose
    normalised innovation (χ², one degree of freedom) exceeds ``gate`` are left as they were: a heading
    that disagrees that much with the track is a bad box, not a turn."""
    return _constrain_heading(
        contiguous_f64(x), contiguous_f64(p), contiguous_f64(heading), contiguous_f64(sd_mps), float(gate)
    )


@numba.njit("(f8[:, ::1], f8[:, :, ::1], f8[::1], f8[::1], f8[::1])", cache=True, nogil=True)
def _predict(x, p, dt, lam, mu):  # pragma: no cover - compiled
    xo, po = np.empty_like(x), np.empty_like(p)
    for n in range(x.shape[0]):
        d = dt[n]
        q = max(d, 0.0) / NOMINAL_STEP_S
        for i in range(3):
            xo[n, i] = x[n, i] + d * x[n, i + 3]
            xo[n, i + 3] = x[n, i + 3]
            # A P Aᵀ by blocks: [[P11 + d (P12 + P21) + d² P22, P12 + d P22], [P21 + d P22, P22]]
            for j in range(3):
                p12, p21, p22 = p[n, i, j + 3], p[n, i + 3, j], p[n, i + 3, j + 3]
                po[n, i, j] = p[n, i, j] + d * (p12 + p21) + d * d * p22
                po[n, i, j + 3] = p12 + d * p22
                po[n, i + 3, j] = p21 + d * p22
                po[n, i + 3, j + 3] = p22
            po[n, i, i] += lam[n] ** 2 * q
            po[n, i + 3, i + 3] += mu[n] ** 2 * q
    return xo, po


@numba.njit("(f8[:, ::1], f8[:, ::1])", cache=True, nogil=True, inline="always")
def symmetric_inverse_3x3(s, out):  # pragma: no cover - compiled
    """``out`` (3, 3) = S⁻¹ for a symmetric 3×3 S (its upper triangle is read), by cofactors; |S|."""
    a, b, c, d, e, f = s[0, 0], s[0, 1], s[0, 2], s[1, 1], s[1, 2], s[2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    out[0, 0], out[0, 1], out[0, 2] = c00 / det, c01 / det, c02 / det
    out[1, 0], out[1, 1], out[1, 2] = c01 / det, c11 / det, c12 / det
    out[2, 0], out[2, 1], out[2, 2] = c02 / det, c12 / det, c22 / det
    return det


@numba.njit("(f8[:, ::1], f8[:, :, ::1], f8[:, ::1], f8[::1])", cache=True, nogil=True)
def _update(x, p, z, sigma):  # pragma: no cover - compiled
    xo, po = np.empty_like(x), np.empty_like(p)
    s, s_inv = np.empty((3, 3)), np.empty((3, 3))
    k, m, mp = np.empty((6, 3)), np.empty((6, 6)), np.empty((6, 6))
    for n in range(x.shape[0]):
        r = sigma[n] ** 2
        for i in range(3):
            for j in range(3):
                s[i, j] = p[n, i, j] + (r if i == j else 0.0)
        symmetric_inverse_3x3(s, s_inv)
        for i in range(6):  # K = P Hᵀ S⁻¹, P Hᵀ being P's first three columns
            for j in range(3):
                k[i, j] = p[n, i, 0] * s_inv[0, j] + p[n, i, 1] * s_inv[1, j] + p[n, i, 2] * s_inv[2, j]
        nu0, nu1, nu2 = z[n, 0] - x[n, 0], z[n, 1] - x[n, 1], z[n, 2] - x[n, 2]
        for i in range(6):
            xo[n, i] = x[n, i] + k[i, 0] * nu0 + k[i, 1] * nu1 + k[i, 2] * nu2
            for j in range(6):  # I − K H
                m[i, j] = (1.0 if i == j else 0.0) - (k[i, j] if j < 3 else 0.0)
        for i in range(6):
            for j in range(6):
                acc = 0.0
                for a in range(6):
                    acc += m[i, a] * p[n, a, j]
                mp[i, j] = acc
        for i in range(6):  # (I − KH) P (I − KH)ᵀ + K R Kᵀ
            for j in range(6):
                acc = r * (k[i, 0] * k[j, 0] + k[i, 1] * k[j, 1] + k[i, 2] * k[j, 2])
                for a in range(6):
                    acc += mp[i, a] * m[j, a]
                po[n, i, j] = acc
    return xo, po


@numba.njit("(f8[:, :, ::1], f8[:, ::1])", cache=True, nogil=True)
def _normalised_square(s, v):  # pragma: no cover - compiled
    out = np.empty(s.shape[0])
    s_inv = np.empty((3, 3))
    for n in range(s.shape[0]):
        symmetric_inverse_3x3(s[n], s_inv)
        acc = 0.0
        for i in range(3):
            for j in range(3):
                acc += v[n, i] * s_inv[i, j] * v[n, j]
        out[n] = acc
    return out


@numba.njit("(f8[:, ::1], f8[:, :, ::1], f8[::1], f8[::1], f8)", cache=True, nogil=True)
def _constrain_heading(x, p, heading, sd, gate):  # pragma: no cover - compiled
    xo, po = x.copy(), p.copy()
    ph, k = np.empty(6), np.empty(6)
    mp = np.empty((6, 6))
    for n in range(x.shape[0]):
        nx, ny = -np.sin(heading[n]), np.cos(heading[n])  # h = [0 0 0 nₓ n_y 0]
        for i in range(6):
            ph[i] = p[n, i, 3] * nx + p[n, i, 4] * ny  # P hᵀ
        r = sd[n] ** 2
        s = nx * ph[3] + ny * ph[4] + r
        nu = -(nx * x[n, 3] + ny * x[n, 4])
        if not nu * nu / s <= gate:
            continue
        for i in range(6):
            k[i] = ph[i] / s
            xo[n, i] = x[n, i] + k[i] * nu
        # (I − k h) P (I − k h)ᵀ + k r kᵀ; (I − k h) differs from I in columns 3 and 4 only
        for i in range(6):
            for j in range(6):
                mp[i, j] = p[n, i, j] - k[i] * (nx * p[n, 3, j] + ny * p[n, 4, j])
        for i in range(6):
            for j in range(6):
                po[n, i, j] = mp[i, j] - (mp[i, 3] * nx + mp[i, 4] * ny) * k[j] + r * k[i] * k[j]
    return xo, po
