"""Rigid alignment of two point streams: the math behind LiDAR-to-headset and headset-to-headset calibration.

``fit`` solves the paper's Procrustes problem ``min Σ w‖dst − (R src + t)‖²`` in closed form (Kabsch /
Umeyama: centre, SVD of the cross-covariance, ``R = U·diag(1, 1, det(UVᵀ))·Vᵀ`` so R is always a proper
rotation). ``mode="4dof"`` solves yaw and translation only, for frames that share "up" (a headset's
gravity-aligned SLAM frame and the site frame): a walk on flat ground leaves tilt poorly observed, and a
6-DoF solve would spend the noise on a wrong tilt.

``robust_fit`` adds RANSAC over minimal sets and an inlier refit; ``align_streams`` pairs two timed
streams by interpolation and searches a residual clock offset. Geometry that cannot determine a
transform raises ``AlignmentRefused`` with a stable reason instead of returning a wrong one.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from shared.errors import ArcasError

Mode = Literal["6dof", "4dof"]
ModeChoice = Literal["auto", "6dof", "4dof"]

# Stable refusal reasons (status, protocol and tests use these strings).
TOO_FEW_SAMPLES = "too_few_samples"
STATIONARY = "stationary"
PATH_TOO_SHORT = "path_too_short"
STRAIGHT_LINE = "straight_line"
NO_CONSENSUS = "no_consensus"
NO_OVERLAP = "no_overlap"


class AlignmentRefused(ArcasError):
    """The samples cannot determine a transform; ``reason`` is one of the constants above."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class RigidTransform:
    """``p_target = R p_source + t``."""

    rotation: np.ndarray
    translation: np.ndarray

    @staticmethod
    def identity() -> RigidTransform:
        return RigidTransform(np.eye(3), np.zeros(3))

    @staticmethod
    def from_quaternion(xyzw: tuple[float, ...] | np.ndarray, translation: object) -> RigidTransform:
        rotation = Rotation.from_quat(np.asarray(xyzw, dtype=np.float64)).as_matrix()
        return RigidTransform(rotation, np.asarray(translation, dtype=np.float64).reshape(3))

    @staticmethod
    def from_yaw(yaw_rad: float, translation: object) -> RigidTransform:
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return RigidTransform(rotation, np.asarray(translation, dtype=np.float64).reshape(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def rotate(self, vectors: np.ndarray) -> np.ndarray:
        return np.asarray(vectors, dtype=np.float64) @ self.rotation.T

    def inverse(self) -> RigidTransform:
        rt = self.rotation.T
        return RigidTransform(rt, -rt @ self.translation)

    def compose(self, inner: RigidTransform) -> RigidTransform:
        """``self ∘ inner``: apply ``inner`` first."""
        return RigidTransform(
            self.rotation @ inner.rotation, self.rotation @ inner.translation + self.translation
        )

    def quaternion_xyzw(self) -> tuple[float, float, float, float]:
        x, y, z, w = Rotation.from_matrix(self.rotation).as_quat()
        if w < 0:  # one canonical sign, so equal rotations compare equal on the wire
            x, y, z, w = -x, -y, -z, -w
        return float(x), float(y), float(z), float(w)

    def translation_tuple(self) -> tuple[float, float, float]:
        return float(self.translation[0]), float(self.translation[1]), float(self.translation[2])


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation that takes ``b`` to ``a``, degrees."""
    cos = (np.trace(a @ b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


@dataclass(frozen=True)
class AlignmentLimits:
    """What a calibration walk must look like before a transform is trusted."""

    min_samples: int = 20
    min_path_m: float = 4.0
    min_extent_m: float = 0.5  # all samples within this of their centre: "all at one spot"
    straight_line_ratio: float = 0.08  # second/first principal spread below this: a straight line
    height_spread_m: float = 0.5  # auto mode picks 6-DoF only when heights spread more than this
    inlier_threshold_m: float = 0.15
    ransac_iterations: int = 128
    max_time_offset_s: float = 0.5
    max_pair_gap_s: float = 0.25  # a pair is made only where the interpolated stream has no gap longer


@dataclass(frozen=True)
class Alignment:
    transform: RigidTransform
    mode: Mode
    rmse_m: float  # over the inliers
    singular_values: tuple[float, float, float]
    samples: int  # pairs offered
    inliers: int
    path_length_m: float
    time_offset_s: float = 0.0
    inlier_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool), repr=False)
    src: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)  # the paired samples
    dst: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    # the src stream's stamps of the pairs, oldest first (empty when the pairs came without times)
    times: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @property
    def pairs(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The inlier pairs (src, dst) the transform was fitted on."""
        return list(zip(self.src[self.inlier_mask], self.dst[self.inlier_mask], strict=True))


def _batched_fit(
    src: np.ndarray, dst: np.ndarray, w: np.ndarray, mode: Mode
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted fits of B point sets at once: src, dst (B, n, 3), w (B, n) -> R (B,3,3), t (B,3), sv (B,3)."""
    wsum = w.sum(axis=1, keepdims=True)
    wn = w / wsum
    src_c = np.einsum("bn,bnk->bk", wn, src)
    dst_c = np.einsum("bn,bnk->bk", wn, dst)
    a = src - src_c[:, None, :]
    b = dst - dst_c[:, None, :]
    # H = Σ w (dst - c_d)(src - c_s)ᵀ: R = argmax tr(Rᵀ H).
    h = np.einsum("bn,bni,bnj->bij", wn, b, a)
    sv = np.linalg.svd(h, compute_uv=False)
    if mode == "6dof":
        u, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(u @ vt))
        d[d == 0] = 1.0
        fix = np.ones((len(h), 3))
        fix[:, 2] = d
        rot = u @ (fix[:, :, None] * vt)
    else:
        # Yaw only: maximise tr(Rz(θ)ᵀ H) over θ, closed form from the horizontal block.
        theta = np.arctan2(h[:, 1, 0] - h[:, 0, 1], h[:, 0, 0] + h[:, 1, 1])
        c, s = np.cos(theta), np.sin(theta)
        rot = np.zeros((len(h), 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    t = dst_c - np.einsum("bij,bj->bi", rot, src_c)
    return rot, t, sv


def fit(
    src: np.ndarray, dst: np.ndarray, mode: Mode = "6dof", weights: np.ndarray | None = None
) -> tuple[RigidTransform, tuple[float, float, float]]:
    """Closed-form least-squares ``dst ≈ R src + t``; returns the transform and the cross-covariance's
    singular values (their spread says how well the rotation is determined)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"fit needs two (n, 3) arrays of one shape, got {src.shape} and {dst.shape}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    rot, t, sv = _batched_fit(src[None], dst[None], w[None], mode)
    return RigidTransform(rot[0], t[0]), (float(sv[0, 0]), float(sv[0, 1]), float(sv[0, 2]))


def path_length(points: np.ndarray, step_m: float = 0.25) -> float:
    """Length of a noisy path: only moves of at least ``step_m`` count, so noise does not add up."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return 0.0
    # a greedy walk from each kept point, so a loop; over Python floats it is ~10x faster than numpy's
    # per-element arithmetic (calibration measures every walk and candidate track each second)
    rows = points.tolist()
    total = 0.0
    last = rows[0]
    for row in rows[1:]:
        d = math.dist(row, last)
        if d >= step_m:
            total += d
            last = row
    return total


def choose_mode(points: np.ndarray, limits: AlignmentLimits, requested: ModeChoice = "auto") -> Mode:
    if requested != "auto":
        return requested
    return "6dof" if float(np.std(np.asarray(points)[:, 2])) > limits.height_spread_m else "4dof"


def check_geometry(points: np.ndarray, mode: Mode, limits: AlignmentLimits) -> float:
    """Refuse sample sets that cannot determine a transform; returns the path length."""
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < limits.min_samples:
        raise AlignmentRefused(TOO_FEW_SAMPLES, f"{n} samples, need {limits.min_samples}")
    centred = points - points.mean(axis=0)
    extent = float(np.sqrt((centred**2).sum(axis=1).max()))
    if extent < limits.min_extent_m:
        raise AlignmentRefused(STATIONARY, f"every sample within {extent:.2f} m of one spot")
    length = path_length(points)
    if length < limits.min_path_m:
        raise AlignmentRefused(PATH_TOO_SHORT, f"walked {length:.1f} m, need {limits.min_path_m:.1f} m")
    if mode == "6dof":
        spread = np.linalg.svd(centred, compute_uv=False)
        if spread[1] < limits.straight_line_ratio * spread[0]:
            raise AlignmentRefused(
                STRAIGHT_LINE,
                f"the path is a straight line (spread ratio {spread[1] / spread[0]:.3f}): "
                "rotation about it is unobservable in 6-DoF; walk an L or a curve",
            )
    return length


def is_straight(points: np.ndarray, limits: AlignmentLimits) -> bool:
    """Whether the horizontal path is (near) one straight line."""
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    if len(xy) < 3:
        return True
    spread = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
    return bool(spread[1] < limits.straight_line_ratio * spread[0])


def _draw_minimal_sets(rng: np.random.Generator, n: int, k: int, iterations: int) -> np.ndarray:
    return np.array([rng.choice(n, size=k, replace=False) for _ in range(iterations)])


@functools.lru_cache(maxsize=2048)
def _minimal_sets(n: int, k: int, iterations: int, seed: int) -> np.ndarray:
    """The minimal sets a generator seeded ``seed`` draws for ``n`` samples, drawn once: calibration
    fits the same sizes with the same seed many times a second (each clock offset tried, each track)."""
    picks = _draw_minimal_sets(np.random.default_rng(seed), n, k, iterations)
    picks.flags.writeable = False
    return picks


def robust_fit(
    src: np.ndarray,
    dst: np.ndarray,
    mode: ModeChoice = "auto",
    limits: AlignmentLimits | None = None,
    rng: np.random.Generator | int | None = None,
) -> Alignment:
    """RANSAC over minimal sets, then least squares on the inliers until they stop changing. ``rng``: a
    generator, or the seed of one (None: 0); with a seed the minimal sets are drawn once per size."""
    limits = limits or AlignmentLimits()
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    chosen = choose_mode(dst, limits, mode)
    length = check_geometry(dst, chosen, limits)
    check_geometry(src, chosen, limits)
    n = len(src)
    thr2 = limits.inlier_threshold_m**2
    k = 3 if chosen == "6dof" else 2
    rng = 0 if rng is None else rng
    if isinstance(rng, int):
        picks = _minimal_sets(n, k, limits.ransac_iterations, rng)
    else:
        picks = _draw_minimal_sets(rng, n, k, limits.ransac_iterations)
    rot, t, _ = _batched_fit(src[picks], dst[picks], np.ones(picks.shape), chosen)
    pred = np.einsum("bij,nj->bni", rot, src) + t[:, None, :]
    r2 = ((pred - dst[None]) ** 2).sum(axis=2)
    # MSAC score: inliers count by their residual, outliers by the threshold.
    scores = np.minimum(r2, thr2).sum(axis=1)
    mask = r2[int(np.argmin(scores))] < thr2
    transform, sv = RigidTransform.identity(), (0.0, 0.0, 0.0)
    for _ in range(10):
        if mask.sum() < max(k, limits.min_samples // 2):
            raise AlignmentRefused(
                NO_CONSENSUS, f"only {int(mask.sum())} of {n} samples agree on one transform"
            )
        transform, sv = fit(src[mask], dst[mask], chosen)
        res2 = ((transform.apply(src) - dst) ** 2).sum(axis=1)
        new_mask = res2 < thr2
        if np.array_equal(new_mask, mask):
            break
        mask = new_mask
    res2 = ((transform.apply(src) - dst) ** 2).sum(axis=1)
    rmse = float(np.sqrt(res2[mask].mean())) if mask.any() else float("inf")
    return Alignment(transform, chosen, rmse, sv, n, int(mask.sum()), length, 0.0, mask, src, dst)


def msac_cost(alignment: Alignment, limits: AlignmentLimits) -> float:
    """Mean truncated squared residual: comparable between fits with different inlier counts."""
    thr2 = limits.inlier_threshold_m**2
    outliers = alignment.samples - alignment.inliers
    return (alignment.rmse_m**2 * alignment.inliers + thr2 * outliers) / max(alignment.samples, 1)


def interpolate(
    times: np.ndarray, points: np.ndarray, at: np.ndarray, max_gap_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of a timed stream at ``at``; returns the values and which of ``at`` were valid
    (inside the stream and not across a gap longer than ``max_gap_s``)."""
    times = np.asarray(times, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    at = np.asarray(at, dtype=np.float64)
    hi = np.searchsorted(times, at)
    valid = (hi > 0) & (hi < len(times))
    hi = np.clip(hi, 1, max(len(times) - 1, 1))
    lo = hi - 1
    if len(times) < 2:
        return np.zeros((len(at), 3)), np.zeros(len(at), dtype=bool)
    gap = times[hi] - times[lo]
    valid &= gap <= max_gap_s
    frac = np.where(gap > 0, (at - times[lo]) / np.where(gap > 0, gap, 1.0), 0.0)
    values = points[lo] + (points[hi] - points[lo]) * frac[:, None]
    return values, valid


def align_streams(
    src_times: np.ndarray,
    src_points: np.ndarray,
    dst_times: np.ndarray,
    dst_points: np.ndarray,
    mode: ModeChoice = "auto",
    limits: AlignmentLimits | None = None,
    search_offset: bool = True,
    rng_seed: int = 0,
) -> Alignment:
    """Align stream ``src`` (e.g. a LiDAR track) to stream ``dst`` (e.g. headset poses).

    Pairs are made at the ``src`` times, interpolating ``dst`` (the denser, smoother stream) at
    ``t + offset``; the offset is searched over ±``max_time_offset_s`` (coarse grid, fine grid, then a
    parabola through the best three), minimising the MSAC cost.
    """
    limits = limits or AlignmentLimits()
    src_times = np.asarray(src_times, dtype=np.float64)
    src_points = np.asarray(src_points, dtype=np.float64)

    def at_offset(offset: float) -> Alignment:
        values, valid = interpolate(dst_times, dst_points, src_times + offset, limits.max_pair_gap_s)
        if valid.sum() < limits.min_samples:
            raise AlignmentRefused(NO_OVERLAP, f"{int(valid.sum())} paired samples at offset {offset:+.3f} s")
        result = robust_fit(src_points[valid], values[valid], mode, limits, rng_seed)
        return dataclasses.replace(result, time_offset_s=offset, times=src_times[valid])

    if not search_offset or limits.max_time_offset_s <= 0 or is_straight(src_points, limits):
        # Along a straight walk a clock offset is indistinguishable from a shift along the line.
        return at_offset(0.0)

    def search(
        offsets: np.ndarray,
    ) -> tuple[list[tuple[float, float]], Alignment | None, AlignmentRefused | None]:
        costs: list[tuple[float, float]] = []
        best: Alignment | None = None
        refusal: AlignmentRefused | None = None
        for offset in offsets:
            try:
                result = at_offset(float(offset))
            except AlignmentRefused as exc:
                refusal = refusal or exc
                continue
            cost = msac_cost(result, limits)
            costs.append((float(offset), cost))
            if best is None or cost < msac_cost(best, limits):
                best = result
        return costs, best, refusal

    span = limits.max_time_offset_s
    _, coarse, refusal = search(np.linspace(-span, span, 21))
    if coarse is None:
        assert refusal is not None
        raise refusal
    step = 2 * span / 20
    low, high = max(coarse.time_offset_s - step, -span), min(coarse.time_offset_s + step, span)
    costs, best, _ = search(np.linspace(low, high, 11))
    assert best is not None
    costs.sort()
    i = [o for o, _ in costs].index(best.time_offset_s)
    if 0 < i < len(costs) - 1:
        (x0, y0), (x1, y1), (x2, y2) = costs[i - 1], costs[i], costs[i + 1]
        denom = (x0 - x1) * (x0 - x2) * (x1 - x2)
        a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / denom if denom else 0.0
        if a > 0:
            b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / denom
            vertex = -b / (2 * a)
            if x0 < vertex < x2:
                try:
                    refined = at_offset(vertex)
                    if msac_cost(refined, limits) <= msac_cost(best, limits):
                        best = refined
                except AlignmentRefused:
                    pass
    return best
