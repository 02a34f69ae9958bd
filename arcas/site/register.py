"""``arcas register``: a second sensor's pose in the first's frame, from the static scene both see.

Each sensor's static returns (``survey.learn_static``) are levelled on their own ground plane, so the
coarse alignment is a search over x, y and yaw only: the two sensors' maps of what stands above the
ground (occupancy images, 0.4 m cells) are correlated by FFT at every yaw (every 1°, then 0.2°
around the best; within 25° and 3 m of an ``--initial`` guess when one is given). Open3D's FPFH
features matched by RANSAC are the second candidate, tried when the first does not overlap. Then ICP
refines all six degrees of freedom on the whole clouds (point-to-plane, then generalized ICP). The
result carries the fitness (share of the above-ground returns with a partner within 0.5 m), the RMSE
to the other's surfaces, a free-space check (how much of each cloud lies where the other sensor saw
through) and the point-to-plane information matrix of the alignment: an eigenvalue of it near zero
is a direction the scene does not pin down (two sensors that see only one wall and the ground can
slide along the wall): said, and refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from arcas.site.survey import GROUND_DISTANCE_M, level_planes

COARSE_VOXEL_M = 0.25
FINE_VOXEL_M = 0.10  # the shipped corner from its true pose: 0.3 cm off with 10 cm voxels, 7.7 cm with 5 cm
# From the coarse pose (within about 20 cm and 0.2°): point-to-plane, then generalized ICP (plane to
# plane: both clouds' local covariances). On the corner's first layout from the true pose: 0.6 cm /
# 0.006° with point-to-plane alone, 0.2 cm / 0.001° with these. A first stage at 1.5 m (tried) drew
# the shipped layout (sensors 23 m apart) 2.5 m off from the true pose: wrong pairs across surfaces.
ICP_STAGES = (("plane", 0.5), ("generalized", 0.4), ("generalized", 0.2))
NEIGHBOUR_M = 0.5  # a moved point with a partner this near overlaps the other cloud (rings are sparse)
MIN_FITNESS = 0.25  # below it the two clouds share too little to be registered
MAX_RMSE_M = 0.10  # rms distance to the other's surfaces (partners within 0.5 m): the corner 0.053
MAX_SEE_THROUGH = 0.07  # the corner 0.013 and 0.027 (each way); two different places aligned 0.12 and 0.14
# the weakest direction's eigenvalue, relative to the strongest: a wall alone 0.012, the shipped corner
# (sensors 23 m apart, registered to 0.35 cm) 0.041, its first, closer layout 0.16
MIN_CONSTRAINT = 0.025
DIRECTIONS = ("roll", "pitch", "yaw", "x", "y", "z")


@dataclass
class Registration:
    transform: np.ndarray  # 4x4: points of the moving sensor's frame -> the reference sensor's frame
    fitness: float
    rmse_m: float
    information: np.ndarray  # 6x6, (rx, ry, rz, tx, ty, tz), rotations scaled to metres at the scene's size
    constraint: dict[str, float] = field(default_factory=dict)  # eigenvalue share of the weakest directions
    see_through: float = 0.0  # the larger share, each way, of one's points the other saw through
    coarse: str = "fpfh"
    refused: bool = False
    reason: str | None = None


def _cloud(points: np.ndarray, voxel_m: float) -> Any:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel_m)
    # A LiDAR's returns lie on rings metres apart: within a small radius they are a line, whose normal is
    # any direction across it. Normals from a metre around reach the next rings.
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=max(1.0, 4 * voxel_m), max_nn=60))
    return cloud


def without_ground(points: np.ndarray) -> np.ndarray:
    """The points off the largest level plane below the sensor (kept whole when there is none)."""
    planes = level_planes(points[points[:, 2] < -0.3], wanted=1)
    if not planes:
        return points
    ground = planes[0]
    return points[np.abs(points @ ground.normal + ground.offset_m) > 3 * GROUND_DISTANCE_M]


CELL_M = 0.4
HALF_WINDOW_M = 60.0
ABOVE_GROUND_M = (0.3, 5.0)  # what is mapped: above the kerb, below the roofs (the other may not see them)


@dataclass
class Level:
    """A sensor's frame levelled on its ground: p_level = rotation p + (0, 0, height)."""

    rotation: np.ndarray
    height_m: float

    def matrix(self) -> np.ndarray:
        return matrix(self.rotation, (0.0, 0.0, self.height_m))


def level_of(points: np.ndarray) -> Level:
    planes = level_planes(points[points[:, 2] < -0.3], wanted=1)
    if not planes:
        return Level(np.eye(3), 0.0)
    normal = planes[0].normal
    axis = np.cross(normal, [0.0, 0.0, 1.0])
    angle = math.asin(min(1.0, float(np.linalg.norm(axis))))
    if np.linalg.norm(axis) < 1e-12:
        return Level(np.eye(3), planes[0].offset_m)
    from scipy.spatial.transform import Rotation

    rotation = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    return Level(rotation, planes[0].offset_m)


def _occupancy(xy: np.ndarray, size: int) -> np.ndarray:
    cells = np.floor((xy + HALF_WINDOW_M) / CELL_M).astype(np.int64)
    inside = np.all((cells >= 0) & (cells < size), axis=1)
    image = np.zeros((size, size))
    np.add.at(image, (cells[inside, 0], cells[inside, 1]), 1.0)
    # occupied or not: a wall near one sensor, read a thousand times, weighs what it does far from the other
    return (image > 0).astype(float)


def coarse_correlative(
    moving: np.ndarray, reference: np.ndarray, initial: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """moving -> reference (4x4) from the best correlation of the two levelled occupancy images over
    yaw and shift, and that correlation's peak relative to the reference image's own energy."""
    lm, lr = level_of(moving), level_of(reference)
    pm = moving @ lm.rotation.T + [0.0, 0.0, lm.height_m]
    pr = reference @ lr.rotation.T + [0.0, 0.0, lr.height_m]
    low, high = ABOVE_GROUND_M
    pm, pr = pm[(pm[:, 2] > low) & (pm[:, 2] < high)], pr[(pr[:, 2] > low) & (pr[:, 2] < high)]
    size = int(2 * HALF_WINDOW_M / CELL_M)
    padded = 2 * size
    ref_image = np.zeros((padded, padded))
    ref_image[:size, :size] = _occupancy(pr[:, :2], size)
    ref_f = np.fft.rfft2(ref_image)
    if initial is not None:  # the guess in the levelled frames: where to search around
        guess = lr.matrix() @ initial @ np.linalg.inv(lm.matrix())
        yaw0 = math.degrees(math.atan2(guess[1, 0], guess[0, 0]))
        yaws = np.arange(yaw0 - 25.0, yaw0 + 25.0 + 1e-9, 1.0)
        shift0 = guess[:2, 3]
    else:
        yaws, shift0 = np.arange(-180.0, 180.0, 1.0), None

    def best_at(yaw_deg: float) -> tuple[float, np.ndarray]:
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        xy = pm[:, :2] @ np.array([[c, -s], [s, c]]).T
        image = np.zeros((padded, padded))
        image[:size, :size] = _occupancy(xy, size)
        corr = np.fft.irfft2(ref_f * np.conj(np.fft.rfft2(image)), s=(padded, padded))
        shifts = np.fft.fftfreq(padded, 1.0 / padded) * CELL_M  # index -> metres, negative past half
        if shift0 is not None:
            near = (np.abs(shifts[:, None] - shift0[0]) <= 3.0) & (np.abs(shifts[None, :] - shift0[1]) <= 3.0)
            corr = np.where(near, corr, -np.inf)
        k = np.unravel_index(int(np.argmax(corr)), corr.shape)
        return float(corr[k]), np.array([shifts[k[0]], shifts[k[1]]])

    scored = [(best_at(float(y)), float(y)) for y in yaws]
    (_, _), yaw = max(scored, key=lambda s: s[0][0])
    fine = [(best_at(float(y)), float(y)) for y in np.arange(yaw - 1.0, yaw + 1.0 + 1e-9, 0.2)]
    (peak, shift), yaw = max(fine, key=lambda s: s[0][0])
    c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    levelled = matrix(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), (shift[0], shift[1], 0.0))
    energy = float(np.sum(ref_image**2)) or 1.0
    return np.linalg.inv(lr.matrix()) @ levelled @ lm.matrix(), peak / energy


def coarse_fpfh(moving: np.ndarray, reference: np.ndarray, seed: int = 0) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    o3d.utility.random.seed(seed)
    src, tgt = (
        _cloud(without_ground(moving), COARSE_VOXEL_M),
        _cloud(without_ground(reference), COARSE_VOXEL_M),
    )
    feature = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * COARSE_VOXEL_M, max_nn=100)
    src_f = reg.compute_fpfh_feature(src, feature)  # type: ignore[call-arg]  # the stubs miss a default
    tgt_f = reg.compute_fpfh_feature(tgt, feature)  # type: ignore[call-arg]
    distance = 1.5 * COARSE_VOXEL_M
    result = reg.registration_ransac_based_on_feature_matching(
        src,
        tgt,
        src_f,
        tgt_f,
        True,
        distance,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(distance)],
        reg.RANSACConvergenceCriteria(200_000, 0.9999),
    )
    return np.asarray(result.transformation)


def refine(moving: Any, reference: Any, initial: np.ndarray) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    transform = initial
    criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=80)
    for kind, distance in ICP_STAGES:
        if kind == "plane":
            result = reg.registration_icp(
                moving, reference, distance, transform, reg.TransformationEstimationPointToPlane(), criteria
            )
        else:
            result = reg.registration_generalized_icp(
                moving,
                reference,
                distance,
                transform,
                reg.TransformationEstimationForGeneralizedICP(),
                criteria,
            )
        transform = np.asarray(result.transformation)
    return transform


def register(moving: np.ndarray, reference: np.ndarray, initial: np.ndarray | None = None) -> Registration:
    """``moving`` and ``reference``: static points (n, 3) in each sensor's own frame; ``initial``: a 4x4
    guess of moving -> reference (else searched for over every yaw)."""
    src, tgt = _cloud(moving, FINE_VOXEL_M), _cloud(reference, FINE_VOXEL_M)
    # The overlap is judged on what stands above the ground: two levelled grounds overlap however
    # one is slid over the other.
    structure = _cloud(without_ground(moving), FINE_VOXEL_M)

    def fitness_of(transform: np.ndarray) -> float:
        return _quality(structure, tgt, transform)[0]

    coarse, _ = coarse_correlative(moving, reference, initial)
    candidates = [("correlative" if initial is None else "initial", refine(src, tgt, coarse))]
    if fitness_of(candidates[0][1]) < MIN_FITNESS:
        candidates.append(("fpfh", refine(src, tgt, coarse_fpfh(moving, reference))))
    fitness, how, transform = max(((fitness_of(t), name, t) for name, t in candidates), key=lambda c: c[0])
    rmse = _quality(src, tgt, transform)[1]
    scaled = information(src, tgt, transform, _size(reference))
    values, vectors = np.linalg.eigh(scaled)
    back = np.linalg.inv(transform)
    through = max(
        see_through(moving, reference @ back[:3, :3].T + back[:3, 3]),
        see_through(reference, moving @ transform[:3, :3].T + transform[:3, 3]),
    )
    out = Registration(transform, fitness, rmse, scaled, see_through=through, coarse=how)
    top = max(float(values[-1]), 1e-12)
    out.constraint = {_direction(vectors[:, k]): round(float(values[k]) / top, 6) for k in range(2)}
    if fitness < MIN_FITNESS:
        out.refused = True
        out.reason = f"the two sensors share too little of the scene (fitness {fitness:.2f} above the ground)"
    elif through > MAX_SEE_THROUGH:
        out.refused = True
        out.reason = (
            f"no alignment of the two scenes agrees with what each sensor saw: {through:.0%} of one's "
            "surfaces lie where the other saw through (nothing in common?)"
        )
    elif rmse > MAX_RMSE_M:
        out.refused, out.reason = (
            True,
            f"no close alignment: rmse {rmse * 100:.1f} cm to the other's surfaces",
        )
    elif values[0] / top < MIN_CONSTRAINT:
        out.refused = True
        out.reason = (
            f"the scene does not pin down {_direction(vectors[:, 0])}: its constraint is "
            f"{values[0] / top:.1e} of the strongest (a wall and the ground alone leave a slide free)"
        )
    return out


ELEVATION_BIN_DEG = 0.5
AZIMUTH_BIN_DEG = 0.5
SEE_THROUGH_M = 0.5


def see_through(sensor_points: np.ndarray, other: np.ndarray, max_range_m: float = 60.0) -> float:
    """The share of ``other``'s points (in this sensor's frame) that this sensor saw through: along
    their direction it measured a static surface more than ``SEE_THROUGH_M`` farther. Two views of one
    scene never do (an occlusion makes a range shorter, not longer); a wrong alignment of two
    scenes with similar walls puts walls where the other sensor saw open street."""

    def cells(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        distance = np.linalg.norm(points, axis=1)
        elevation = np.degrees(np.arcsin(np.clip(points[:, 2] / np.maximum(distance, 1e-9), -1, 1)))
        azimuth = np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 360.0
        rows = np.floor((elevation + 90.0) / ELEVATION_BIN_DEG).astype(np.int64)
        cols = np.floor(azimuth / AZIMUTH_BIN_DEG).astype(np.int64)
        return rows * int(360 / AZIMUTH_BIN_DEG) + cols, distance

    own_cell, own_range = cells(sensor_points)
    farthest = np.zeros(int(180 / ELEVATION_BIN_DEG + 1) * int(360 / AZIMUTH_BIN_DEG))
    np.maximum.at(farthest, own_cell, own_range)
    cell, distance = cells(other)
    seen = (farthest[cell] > 0) & (distance < max_range_m) & (distance > 1.0)
    if not seen.any():
        return 0.0
    return float(np.mean(farthest[cell[seen]] > distance[seen] + SEE_THROUGH_M))


def _pairs(src: Any, tgt: Any, transform: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moved source points with a target partner within ``NEIGHBOUR_M``: (points, partners, normals)."""
    from scipy.spatial import cKDTree

    points = np.asarray(src.points) @ transform[:3, :3].T + transform[:3, 3]
    target = np.asarray(tgt.points)
    distance, index = cKDTree(target).query(points, distance_upper_bound=NEIGHBOUR_M)
    near = np.isfinite(distance)
    return points[near], target[index[near]], np.asarray(tgt.normals)[index[near]]


def information(src: Any, tgt: Any, transform: np.ndarray, scale_m: float) -> np.ndarray:
    """The point-to-plane information matrix (rx, ry, rz, tx, ty, tz) of an alignment: each pair gives
    J = [p × n, n]; H = Σ J Jᵀ. Its eigenvalues say how well each direction is held (a point on a wall
    says nothing of a slide along it, as point-to-point information would). Rotations scaled to metres
    of motion at ``scale_m``."""
    points, _, normals = _pairs(src, tgt, transform)
    jacobian = np.concatenate([np.cross(points, normals) / scale_m, normals], axis=1)
    return jacobian.T @ jacobian / max(1, len(points))


def _quality(src: Any, tgt: Any, transform: np.ndarray) -> tuple[float, float]:
    """The share of moved points with a partner within ``NEIGHBOUR_M`` (overlap), and the rms distance of
    those to the partner's tangent plane: two LiDARs sample a surface on different rings, so points
    rarely coincide, but they lie on the same planes."""
    from scipy.spatial import cKDTree

    points = np.asarray(src.points) @ transform[:3, :3].T + transform[:3, 3]
    target = np.asarray(tgt.points)
    normals = np.asarray(tgt.normals)
    distance, index = cKDTree(target).query(points, distance_upper_bound=NEIGHBOUR_M)
    near = np.isfinite(distance)
    if not near.any():
        return 0.0, float("inf")
    off = np.abs(np.sum((points[near] - target[index[near]]) * normals[index[near]], axis=1))
    return float(near.mean()), float(np.sqrt(np.mean(off**2)))


def _size(points: np.ndarray) -> float:
    return max(1.0, float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1)))))


def _direction(vector: np.ndarray) -> str:
    """The named direction an eigenvector mostly lies along."""
    k = int(np.argmax(np.abs(vector)))
    return DIRECTIONS[k]


def pose_of(moving_in_reference: np.ndarray, reference_to_site: np.ndarray) -> np.ndarray:
    """The moving sensor's site pose (4x4) from its registration and the reference sensor's site pose."""
    return reference_to_site @ moving_in_reference


def matrix(rotation: np.ndarray, translation: Any) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = np.asarray(translation, dtype=float)
    return out


def yaw_guess(x: float, y: float, yaw_deg: float, z: float = 0.0) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return matrix(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), (x, y, z))
