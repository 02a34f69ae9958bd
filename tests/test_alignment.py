"""The shared alignment math: closed forms, properties, refusals, robustness."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from shared.alignment import (
    PATH_TOO_SHORT,
    STATIONARY,
    STRAIGHT_LINE,
    TOO_FEW_SAMPLES,
    AlignmentLimits,
    AlignmentRefused,
    RigidTransform,
    align_streams,
    fit,
    robust_fit,
    rotation_angle_deg,
)


def l_walk(n: int = 150) -> np.ndarray:
    t = np.linspace(0.0, 15.0, n)
    x = np.where(t < 7, 1.4 * t, 9.8)
    y = np.where(t < 7, 0.0, 1.4 * (t - 7))
    return np.c_[x, y, np.full(n, 1.5)]


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_random_rigid_transforms_are_recovered_exactly(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rotation = Rotation.random(random_state=seed).as_matrix()
    truth = RigidTransform(rotation, rng.uniform(-50, 50, 3))
    src = rng.normal(size=(40, 3)) * rng.uniform(0.5, 10)
    got, _ = fit(src, truth.apply(src), "6dof")
    assert np.abs(got.rotation - truth.rotation).max() < 1e-9
    assert np.abs(got.translation - truth.translation).max() < 1e-9 * max(
        1.0, np.abs(truth.translation).max()
    )


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_yaw_only_fit_recovers_gravity_aligned_transforms(seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = RigidTransform.from_yaw(rng.uniform(-np.pi, np.pi), rng.uniform(-20, 20, 3))
    src = rng.normal(size=(30, 3)) * 5
    got, _ = fit(src, truth.apply(src), "4dof")
    assert np.abs(got.rotation - truth.rotation).max() < 1e-9
    assert np.abs(got.translation - truth.translation).max() < 1e-9


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_a_reflection_is_never_returned(seed: int) -> None:
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(20, 3))
    mirrored = src * np.array([1.0, 1.0, -1.0])  # the best orthogonal map is a reflection
    got, _ = fit(src, mirrored + rng.normal(size=(20, 3)) * 0.01, "6dof")
    assert np.linalg.det(got.rotation) == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(got.rotation.T @ got.rotation, np.eye(3), atol=1e-9)


def test_quaternion_round_trip_and_inverse() -> None:
    t = RigidTransform.from_quaternion(
        Rotation.from_euler("xyz", [10, -20, 130], degrees=True).as_quat(), [1, 2, 3]
    )
    back = RigidTransform.from_quaternion(t.quaternion_xyzw(), t.translation)
    assert np.allclose(back.rotation, t.rotation) and np.allclose(t.compose(t.inverse()).rotation, np.eye(3))
    p = np.array([[4.0, -1.0, 2.0]])
    assert np.allclose(t.inverse().apply(t.apply(p)), p)


@pytest.mark.parametrize(
    ("points", "mode", "reason"),
    [
        (l_walk(10), "4dof", TOO_FEW_SAMPLES),
        (np.full((100, 3), 2.0) + np.random.default_rng(1).normal(size=(100, 3)) * 0.05, "4dof", STATIONARY),
        (np.c_[np.linspace(0, 2, 100), np.linspace(0, 1, 100), np.ones(100)], "4dof", PATH_TOO_SHORT),
        (np.c_[np.linspace(0, 12, 100), np.zeros(100), np.ones(100)], "6dof", STRAIGHT_LINE),
    ],
)
def test_degenerate_walks_are_refused_with_their_reason(points: np.ndarray, mode: str, reason: str) -> None:
    truth = RigidTransform.from_yaw(0.4, [1.0, 2.0, 0.0])
    with pytest.raises(AlignmentRefused) as info:
        robust_fit(points, truth.apply(points), mode)  # type: ignore[arg-type]
    assert info.value.reason == reason


def test_a_straight_walk_is_fine_in_4dof() -> None:
    points = np.c_[np.linspace(0, 12, 100), np.linspace(0, 3, 100), np.ones(100)]
    truth = RigidTransform.from_yaw(-2.0, [5.0, -3.0, 0.2])
    got = robust_fit(points, truth.apply(points), "4dof")
    assert rotation_angle_deg(got.transform.rotation, truth.rotation) < 1e-6


def test_auto_mode_picks_4dof_on_flat_ground_and_6dof_on_stairs() -> None:
    rng = np.random.default_rng(3)
    flat = l_walk()
    truth = RigidTransform.from_yaw(1.0, [0.0, 0.0, 0.0])
    assert robust_fit(flat, truth.apply(flat)).mode == "4dof"
    stairs = flat.copy()
    stairs[:, 2] = np.linspace(0.0, 3.0, len(flat)) + rng.normal(size=len(flat)) * 0.01
    assert robust_fit(stairs, truth.apply(stairs)).mode == "6dof"


def test_ransac_ignores_ten_percent_gross_outliers() -> None:
    rng = np.random.default_rng(7)
    src = l_walk() + rng.normal(size=(150, 3)) * 0.03
    truth = RigidTransform.from_yaw(2.5, [3.0, -7.0, 0.1])
    dst = truth.apply(l_walk())
    bad = rng.random(150) < 0.1
    src[bad] += rng.uniform(0.8, 2.0, (bad.sum(), 3)) * rng.choice([-1, 1], (bad.sum(), 3))
    plain, _ = fit(src, dst, "4dof")
    robust = robust_fit(src, dst, "4dof")
    assert rotation_angle_deg(robust.transform.rotation, truth.rotation) < 0.2
    assert robust.inliers <= 150 - bad.sum() + 2
    assert np.linalg.norm(robust.transform.translation - truth.translation) < np.linalg.norm(
        plain.translation - truth.translation
    )


def test_a_clock_offset_between_the_streams_is_found() -> None:
    rng = np.random.default_rng(11)
    track_t = np.arange(0.0, 15.0, 0.1)
    pose_t = np.arange(0.0, 15.0, 1 / 72)

    def walk(t: np.ndarray) -> np.ndarray:
        speed = 1.4 * (1 + 0.1 * np.sin(t))
        x = np.where(t < 7, speed * t, 9.8)
        y = np.where(t < 7, 0.0, 1.4 * (t - 7))
        return np.c_[x, y, np.full(len(t), 1.6)]

    truth = RigidTransform.from_yaw(0.9, [2.0, 1.0, 0.0])
    headset = truth.apply(walk(pose_t)) + rng.normal(size=(len(pose_t), 3)) * 0.01
    track = walk(track_t) + rng.normal(size=(len(track_t), 3)) * 0.03
    late = align_streams(track_t, track, pose_t + 0.2, headset, "4dof")  # headset stamps 200 ms late
    assert late.time_offset_s == pytest.approx(0.2, abs=0.03)
    assert rotation_angle_deg(late.transform.rotation, truth.rotation) < 0.3
    assert np.linalg.norm(late.transform.translation - truth.translation) < 0.05


def test_limits_are_configurable() -> None:
    points = l_walk(30)
    truth = RigidTransform.from_yaw(0.1, [0, 0, 0])
    with pytest.raises(AlignmentRefused):
        robust_fit(points, truth.apply(points), "4dof", AlignmentLimits(min_samples=50))


def test_path_length_counts_only_moves_of_a_step_from_the_last_kept_point() -> None:
    from shared.alignment import path_length

    # closed cases: a straight 10 m walk sampled every 0.1 m counts 0.3 m moves (0.25 m step: every third
    # sample kept, the last 0.1 m left over); a walker jittering in place counts nothing
    line = np.c_[np.linspace(0.0, 10.0, 101), np.zeros(101), np.zeros(101)]
    assert path_length(line) == pytest.approx(9.9)
    jitter = np.random.default_rng(2).normal(0.0, 0.03, (200, 3))
    assert path_length(jitter) == 0.0
    # and on random walks, the greedy rule as written out step by step
    rng = np.random.default_rng(7)
    for _ in range(20):
        walk = np.cumsum(rng.normal(0.0, 0.15, (rng.integers(2, 300), 3)), axis=0)
        total, last = 0.0, walk[0]
        for p in walk[1:]:
            if (d := float(np.linalg.norm(p - last))) >= 0.25:
                total, last = total + d, p
        assert path_length(walk) == pytest.approx(total, rel=1e-12)
    assert path_length(np.zeros((0, 3))) == 0.0


def test_a_seeded_fit_draws_the_same_minimal_sets_as_a_generator_of_that_seed() -> None:
    """Seeded fits reuse their minimal sets (drawn once per size): the same fit as a fresh generator's."""
    from shared.alignment import RigidTransform, robust_fit

    rng = np.random.default_rng(11)
    src = rng.uniform(-5.0, 5.0, (80, 3))
    dst = RigidTransform.from_yaw(0.4, [1.0, 2.0, 0.0]).apply(src) + rng.normal(0.0, 0.05, src.shape)
    dst[::7] += 3.0  # outliers, so that the draws matter
    for seed in (0, 3):
        cached = [robust_fit(src, dst, "4dof", None, seed) for _ in range(2)]
        fresh = robust_fit(src, dst, "4dof", None, np.random.default_rng(seed))
        for got in cached:
            assert np.array_equal(got.transform.rotation, fresh.transform.rotation)
            assert np.array_equal(got.inlier_mask, fresh.inlier_mask)
    default = robust_fit(src, dst, "4dof")  # no rng: seed 0
    assert np.array_equal(
        default.inlier_mask, robust_fit(src, dst, "4dof", None, np.random.default_rng(0)).inlier_mask
    )
