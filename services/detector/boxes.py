"""An object's points to an oriented box and a class.

The box is the points' extent along the axes of the rectangle that best fits them in the ground plane,
from the local ground to the highest point. The axes come from L-shape fitting (Zhang et al., "Efficient
L-Shape Fitting for Vehicle Detection Using Laser Scanners", IV 2017, closeness criterion): a car seen
at an angle shows two faces at right angles, and the principal axes (PCA) of such an L lie between the
faces, and the box completed from them ended up beside the car.
A car seen from one side shows one or two faces only, so a car-sized cluster is completed to the
nominal car footprint by growing it away from the sensor. The class comes from size and shape with a
confidence that falls off outside the class's typical dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

# (length, width, height) ranges in metres: what each class usually measures. The width has no lower
# bound: seen from one side an object shows a single face, a few centimetres thick.
CLASS_SIZES = {
    "pedestrian": ((0.1, 0.9), (0.0, 1.0), (1.0, 2.2)),
    "cyclist": ((1.0, 2.4), (0.0, 1.2), (1.0, 2.3)),
    # a car's windows return little or nothing: seen end-on it can be a low strip, bumper to belt line
    "car": ((2.2, 6.5), (0.0, 2.6), (0.6, 2.6)),
}
NOMINAL_CAR = (4.5, 1.8)
NOMINAL_CAR_HEIGHT_M = 1.45  # a car seen lower than this (below its windows) is completed to it
UPPER_BODY_SHARE = 0.5  # a pedestrian's points above half its height: trunk, head (where it is)
END_FACE_MAX_M = 2.3  # a low car face no longer than this is its front or back (a side is 4-5 m)
LOW_CAR_M = 1.2  # a car seen no higher than this showed its body below the windows only
NOMINAL_DEPTH_M = {"cyclist": 0.55}  # how deep such a body is along any beam
# a walker's trunk is about 0.23 m deep (adult chest depth) and near round at the beam's scale: returns
# spread evenly across a circle's near half have their median √3/2 of its radius in front of its axis
WALKER_AXIS_BEHIND_M = np.sqrt(3) / 2 * 0.115


@dataclass(frozen=True)
class FittedBox:
    center: np.ndarray  # (3,)
    size: np.ndarray  # (3,) length >= width
    yaw: float
    object_class: str
    confidence: float
    # False when the yaw is the track's, not the points' (a piece with no face to give the axes): taken
    # back by the tracker as a measured heading, a turning car's track would hold its own course
    yaw_measured: bool = True


def _score(size: list[float], ranges: tuple[tuple[float, float], ...]) -> float:
    score = 1.0
    for value, (low, high) in zip(size, ranges, strict=True):
        if value < low:
            score *= max(0.0, 1 - (low - value) / max(low, 0.3))
        elif value > high:
            score *= max(0.0, 1 - (value - high) / high)
    return score


def classify(size: np.ndarray, not_car: bool = False) -> tuple[str, float]:
    """The class a box's size says, and how sure; ``not_car``: the best of the other classes (its track
    says it is not a car)."""
    values = [float(v) for v in size]  # Python floats: numpy scalars made this 10 µs a box
    scores = {
        name: _score(values, ranges)
        for name, ranges in CLASS_SIZES.items()
        if not (not_car and name == "car")
    }
    best = max(scores, key=scores.__getitem__)
    if scores[best] < 0.3:
        return "unknown", 1 - scores[best]
    # a partial car seen end-on (about 1.8 m wide and short) still scores as a car
    others = sorted(scores.values())[-2]
    return best, min(max(scores[best] - 0.5 * others, 0.05), 1.0)


COARSE_ANGLES = np.deg2rad(np.arange(0.0, 90.0, 5.0))
FINE_OFFSETS = np.deg2rad(np.arange(-4.0, 5.0))
MAX_FIT_POINTS = 256  # a near car returns thousands; a spread subset has the same faces
MIN_CLOSENESS_M = 0.01  # the paper's d0: a point on a face is not infinitely close


def _edge_directions(angles: np.ndarray) -> np.ndarray:
    """(2K, 2) unit vectors: each rectangle's two edge directions, all first edges then all second."""
    both = np.concatenate([angles, angles + np.pi / 2])
    return np.stack([np.cos(both), np.sin(both)], axis=1)


COARSE_DIRECTIONS = _edge_directions(COARSE_ANGLES)
FINE_ANGLES = COARSE_ANGLES[:, None] + FINE_OFFSETS[None, :]  # the fine search around each coarse angle
FINE_DIRECTIONS = np.stack([_edge_directions(row) for row in FINE_ANGLES])  # (coarse, 2 × fine, 2)


def _closeness(xy: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The closeness score of the rectangle with each pair of edge directions: every point scores 1 / its
    distance to the nearest edge, so a rectangle whose edges lie along the faces scores highest."""
    proj = directions @ xy.T  # (2K, N)
    to_edge = np.minimum(proj.max(axis=1, keepdims=True) - proj, proj - proj.min(axis=1, keepdims=True))
    k = len(directions) // 2
    nearest = np.maximum(np.minimum(to_edge[:k], to_edge[k:]), MIN_CLOSENESS_M)
    return np.asarray((1.0 / nearest).sum(axis=1))


@numba.njit(cache=True, nogil=True)
def _best_rectangle(xy: np.ndarray, directions: np.ndarray) -> int:  # pragma: no cover - compiled
    """``argmax(_closeness(xy, directions))`` as one loop: no (2K, N) projections in memory (10 boxes a
    revolution spent 0.5 ms in the array form's small operations)."""
    k = len(directions) // 2
    n = len(xy)
    best, best_score = 0, -1.0
    first = np.empty(n)
    for r in range(k):
        score = 0.0
        for edge in range(2):
            dx, dy = directions[r + edge * k, 0], directions[r + edge * k, 1]
            hi, lo = -np.inf, np.inf
            for i in range(n):
                p = dx * xy[i, 0] + dy * xy[i, 1]
                hi, lo = max(hi, p), min(lo, p)
            for i in range(n):
                p = dx * xy[i, 0] + dy * xy[i, 1]
                to_edge = min(hi - p, p - lo)
                if edge == 0:
                    first[i] = to_edge
                else:
                    score += 1.0 / max(min(first[i], to_edge), MIN_CLOSENESS_M)
        if score > best_score:
            best, best_score = r, score
    return best


def rectangle_yaw(xy: np.ndarray) -> float:
    """The angle in [0, 90°) of the rectangle that best fits the points (closeness criterion), searched
    in 5° steps and then 1° steps around the best."""
    if len(xy) < 3:
        return 0.0
    return float(_rectangle_yaw(np.ascontiguousarray(xy, np.float64)))


@numba.njit(cache=True, nogil=True)
def _rectangle_yaw(xy: np.ndarray) -> float:  # pragma: no cover - compiled
    """``rectangle_yaw`` compiled whole: the subset, the centring and both searches (the steps between
    them in numpy took as long as the searches)."""
    n = len(xy)
    m = min(n, MAX_FIT_POINTS)
    picked = np.empty((m, 2))
    step = (n - 1) / (m - 1)
    for k in range(m):  # evenly spread over the points, as np.linspace(0, n - 1, m).astype(int)
        i = k if m == n else (n - 1 if k == m - 1 else int(k * step))
        picked[k, 0], picked[k, 1] = xy[i, 0], xy[i, 1]
    mx, my = 0.0, 0.0
    for k in range(m):
        mx += picked[k, 0]
        my += picked[k, 1]
    mx, my = mx / m, my / m
    for k in range(m):
        picked[k, 0] -= mx
        picked[k, 1] -= my
    coarse = _best_rectangle(picked, COARSE_DIRECTIONS)
    fine = _best_rectangle(picked, FINE_DIRECTIONS[coarse])
    return FINE_ANGLES[coarse, fine] % (np.pi / 2)


KNOWN_CAR_CONFIDENCE = 0.5  # the shape alone did not say car; the track did


@dataclass(frozen=True)
class ExpectedCar:
    """The car a track says is here, predicted to this revolution."""

    yaw: float
    length: float
    width: float
    center_xy: np.ndarray
    # a short piece of the car (a strip of its roof between two things in front of it) has no faces
    # to give the axes: the track's heading does (and does for any piece that shows no faces)
    track_axes: bool = False


FACE_THICKNESS_M = 0.3  # points within this of a line are one face of a car, whose direction is an axis
# a piece with this share of its points within this of its rectangle's sides is two faces (an L): half
# a face's thickness, or any strip of roof narrower than twice that would count
ON_FACES_SHARE, ON_FACES_M = 0.9, FACE_THICKNESS_M / 2


def _on_faces(xy: np.ndarray, yaw: float) -> bool:
    """Whether the points are faces of a car on these axes: one face (no thicker than a face), or two at
    a right angle (an L, a car seen at its corner), not a patch (a strip of roof, pieces). Only faces
    give the axes: a windowless car seen at its corner is a low L, and taking the track's heading for
    it instead held a turning car's track to its old course."""
    local = xy @ np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    lo, hi = local.min(axis=0), local.max(axis=0)
    if (hi - lo).min() <= FACE_THICKNESS_M:
        return True
    to_side = np.minimum(local - lo, hi - local).min(axis=1)
    return bool(np.mean(to_side <= ON_FACES_M) >= ON_FACES_SHARE)


FACE_SPAN_SHARE = 0.7  # a face seen across this share of the car's other dimension is seen whole
FACE_LOW_M = 0.8  # its points below this height: a car's body under its windows (a roof strip is not a face)
FACE_GAP_M = 0.5  # with no gap across them wider than this


def _facing_face(
    local: np.ndarray,
    z: np.ndarray,
    axis: int,
    lo: np.ndarray,
    hi: np.ndarray,
    sensor_local: np.ndarray,
    span_m: float,
    bottom: float,
) -> int:
    """-1 or +1 when the points' low or high end along ``axis`` (in box axes) is a face of the car seen
    whole from the sensor: the sensor lies beyond that end, and the points within a face's thickness of
    it, below ``FACE_LOW_M`` (its body below the windows), span ``FACE_SPAN_SHARE`` of the car across
    (``span_m``) without a gap; else 0."""
    for side, end in ((-1, lo[axis]), (1, hi[axis])):
        if side * (sensor_local[axis] - end) <= 0:
            continue
        # the body below the windows only: a roof's edge and one wheel under it are no face
        near = (np.abs(local[:, axis] - end) <= FACE_THICKNESS_M) & (z <= bottom + FACE_LOW_M)
        if np.count_nonzero(near) < 3:
            continue
        spread = np.sort(local[near, 1 - axis])
        # a face is continuous across: two wheels seen under a dark body span its width with a gap
        if spread[-1] - spread[0] >= FACE_SPAN_SHARE * span_m and np.diff(spread).max() <= FACE_GAP_M:
            return side
    return 0


def _walker_centre(xyz: np.ndarray, upper_from_z: float, sensor_xy: np.ndarray) -> np.ndarray:
    """Where a walker stands: its legs and arms swing out ahead and behind, the trunk and head stay over
    the hips, so the centre is the upper body's. Only the near half of that round body returns: across
    the beam it spans the whole body (the middle of its extent), along the beam the returns' median lies
    short of its axis by ``WALKER_AXIS_BEHIND_M`` (a circle sampled evenly across its width)."""
    x, y = _walker_centre_kernel(
        np.ascontiguousarray(xyz, np.float64), float(upper_from_z), float(sensor_xy[0]), float(sensor_xy[1])
    )
    return np.array([x, y])


@numba.njit(cache=True, nogil=True)
def _walker_centre_kernel(
    xyz: np.ndarray, upper_from_z: float, sx: float, sy: float
) -> tuple[float, float]:  # pragma: no cover - compiled
    """``_walker_centre`` in one compiled pass (it ran for every walker, every revolution: 40 µs of
    small numpy calls each)."""
    n = len(xyz)
    upper = 0
    for i in range(n):
        upper += xyz[i, 2] >= upper_from_z
    use_all = upper < 3
    m = n if use_all else upper
    rx, ry = np.empty(m), np.empty(m)
    k = 0
    for i in range(n):
        if use_all or xyz[i, 2] >= upper_from_z:
            rx[k], ry[k] = xyz[i, 0] - sx, xyz[i, 1] - sy
            k += 1
    bx, by = 0.0, 0.0
    for i in range(m):
        bx += rx[i]
        by += ry[i]
    bx, by = bx / m, by / m
    norm = max(np.hypot(bx, by), 1e-6)
    ax, ay = bx / norm, by / norm  # along the beam; across it: (-ay, ax)
    along = np.empty(m)
    lo, hi = np.inf, -np.inf
    for i in range(m):
        along[i] = rx[i] * ax + ry[i] * ay
        across = -rx[i] * ay + ry[i] * ax
        lo, hi = min(lo, across), max(hi, across)
    a = np.median(along) + WALKER_AXIS_BEHIND_M
    c = (lo + hi) / 2
    return sx + ax * a - ay * c, sy + ay * a + ax * c


@numba.njit(cache=True, nogil=True)
def moments(xyz: np.ndarray) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """Mean x, mean y, lowest and highest z of (N, 3) points, in one pass."""
    sx, sy, lo, hi = 0.0, 0.0, np.inf, -np.inf
    for i in range(len(xyz)):
        sx += xyz[i, 0]
        sy += xyz[i, 1]
        lo, hi = min(lo, xyz[i, 2]), max(hi, xyz[i, 2])
    return sx / len(xyz), sy / len(xyz), lo, hi


@numba.njit(cache=True, nogil=True)
def _extent(
    xyz: np.ndarray, mx: float, my: float, cos: float, sin: float
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """The points' lowest and highest coordinates on the box axes (yaw's cos and sin) about the mean."""
    lo0, lo1, hi0, hi1 = np.inf, np.inf, -np.inf, -np.inf
    for i in range(len(xyz)):
        dx, dy = xyz[i, 0] - mx, xyz[i, 1] - my
        a, b = dx * cos + dy * sin, -dx * sin + dy * cos
        lo0, hi0 = min(lo0, a), max(hi0, a)
        lo1, hi1 = min(lo1, b), max(hi1, b)
    return lo0, lo1, hi0, hi1


def fit_box(
    xyz: np.ndarray,
    ground_z: float,
    sensor_xy: np.ndarray,
    known_car: ExpectedCar | None = None,
    not_car: bool = False,
) -> FittedBox:
    """The box and class of one object's points. ``known_car``: the car its track says is here (seen
    end-on it is one face, partly hidden a piece): the box takes that car's axes and size, placed to hold
    every point and, along what was not seen, as near the predicted centre as that allows. ``not_car``:
    its track says it is a road user that is not a car (a cyclist whose rider is hidden shows a low strip,
    its bicycle, shaped like a car's end): it is not completed to one."""
    xyz = np.ascontiguousarray(xyz, np.float64)
    xy = xyz[:, :2]
    mean_x, mean_y, z_min, z_max = moments(xyz)
    mean = np.array([mean_x, mean_y])
    yaw = rectangle_yaw(xy)
    yaw_measured = True
    if known_car is not None:  # the faces give the axes; the track says which one is the length
        turns = np.round((known_car.yaw - yaw) / (np.pi / 2))
        yaw = yaw + turns * np.pi / 2
        if len(xy) < 3 or known_car.track_axes or not _on_faces(xy - mean, yaw):
            yaw, yaw_measured = known_car.yaw, False
    cos, sin = float(np.cos(yaw)), float(np.sin(yaw))
    rot = np.array([[cos, sin], [-sin, cos]])  # world -> box axes
    if known_car is not None:
        local = (xy - mean) @ rot.T
        lo, hi = local.min(axis=0), local.max(axis=0)
    else:
        lo0, lo1, hi0, hi1 = _extent(xyz, mean_x, mean_y, cos, sin)
        lo, hi = np.array([lo0, lo1]), np.array([hi0, hi1])
    extent = np.maximum(hi - lo, 0.1)
    centre_local = (lo + hi) / 2
    bottom = min(z_min, ground_z) if np.isfinite(ground_z) else z_min
    height = z_max - bottom
    size = np.array([extent[0], extent[1], height])
    object_class, confidence = classify(np.array([max(extent), min(extent), height]), not_car)
    if known_car is not None:
        object_class, confidence = (
            "car",
            max(confidence if object_class == "car" else 0.0, KNOWN_CAR_CONFIDENCE),
        )
    if known_car is not None:  # the track's car, holding every point, as near its prediction as that allows
        predicted = (known_car.center_xy - mean) @ rot.T
        sensor_local = (sensor_xy - mean) @ rot.T
        nominals = (known_car.length, known_car.width)
        for axis, nominal in enumerate(nominals):
            if nominal > extent[axis]:
                centre_local[axis] = np.clip(predicted[axis], hi[axis] - nominal / 2, lo[axis] + nominal / 2)
                # the face across this axis on the sensor's side, seen whole, is where the car ends: the
                # prediction alone there let a going-away car's track lag it, revolution after revolution
                side = _facing_face(local, xyz[:, 2], axis, lo, hi, sensor_local, nominals[1 - axis], bottom)
                if side < 0:
                    centre_local[axis] = lo[axis] + nominal / 2
                elif side > 0:
                    centre_local[axis] = hi[axis] - nominal / 2
                extent[axis] = nominal
        size = np.array([extent[0], extent[1], height])
    elif object_class == "car":  # grow the visible faces to a whole car, away from the sensor
        to_sensor_local = (sensor_xy - mean) @ rot.T - centre_local
        axes = np.argsort(-extent)
        if extent[axes[0]] <= END_FACE_MAX_M and height < LOW_CAR_M:
            axes = axes[::-1]  # low (its windows gave nothing) and no longer than a car is wide: its end
        for axis, nominal in zip(axes, NOMINAL_CAR, strict=True):
            missing = nominal - extent[axis]
            if missing > 0:
                centre_local[axis] -= np.sign(to_sensor_local[axis]) * missing / 2
                extent[axis] = nominal
        size = np.array([extent[0], extent[1], height])
    if object_class == "car" and height < NOMINAL_CAR_HEIGHT_M:
        # its windows gave little or nothing: the top of a car seen to its belt line is not its roof
        height = NOMINAL_CAR_HEIGHT_M
        size[2] = height
    centre_xy = mean + centre_local @ rot
    if object_class == "pedestrian" and known_car is None:
        centre_xy = _walker_centre(xyz, bottom + UPPER_BODY_SHARE * height, sensor_xy)
    elif object_class in NOMINAL_DEPTH_M:
        # only the near surface is seen: the centre lies further along the beam
        los = centre_xy - sensor_xy
        los /= max(float(np.linalg.norm(los)), 1e-6)
        seen_depth = float(np.ptp((xy - centre_xy) @ los))
        centre_xy = centre_xy + los * max(0.0, NOMINAL_DEPTH_M[object_class] - seen_depth) / 2
    if size[1] > size[0]:  # length along the yaw axis is the longer side
        size = size[[1, 0, 2]]
        yaw += np.pi / 2
    yaw = float((yaw + np.pi / 2) % np.pi - np.pi / 2)  # a box is symmetric: yaw in [-90°, 90°)
    return FittedBox(
        np.array([centre_xy[0], centre_xy[1], bottom + height / 2]),
        size,
        yaw,
        object_class,
        confidence,
        yaw_measured,
    )
