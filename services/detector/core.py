"""The detector's pure core: one revolution in, the objects in it out (site frame).

cloud -> site frame (sensor pose) -> background subtraction (range image) -> ground removal (local ground
grid) -> clustering in the ground plane -> parts cut apart by a shadow joined (``occlusion``) ->
clusters split between established tracks (``priors``) -> oriented boxes and classes (cars the tracks
know completed from them) -> the nearest ``max_targets``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.detector.background import BackgroundSettings, RangeImageBackground
from services.detector.boxes import ExpectedCar, FittedBox, fit_box, moments, rectangle_yaw
from services.detector.clustering import cluster
from services.detector.ground import GroundGrid
from services.detector.mixed import MixedPixelSettings, between_surfaces, isolated
from services.detector.occlusion import OcclusionSettings, merge_shadowed, range_image
from services.detector.priors import (
    NO_PRIORS,
    Priors,
    deskew_seam,
    join_by_priors,
    known_car,
    known_other,
    riding,
    split_by_priors,
    split_off_cars,
)
from shared.files import inside
from shared.schemas import POINT_DTYPE, Box, Detection, DetectionList, PointCloud, Pose
from shared.topics import check_chunk

GROUND_EVERY_FRAMES = 20


def rotation(pose: Pose) -> np.ndarray:
    x, y, z, w = pose.orientation_xyzw
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


POINTS_FOR_EVIDENCE = 10.0


def detection_score(num_points: int, class_confidence: float) -> float:
    """How sure a detection is an object, 0 to 1: the class fit (a shape no road user has scores low) times
    the evidence of its points, which saturates (1 − e^(−n / 10)): three points may be a leaf or a
    reflection, thirty are a body."""
    return float(class_confidence * (1.0 - np.exp(-num_points / POINTS_FOR_EVIDENCE)))


@dataclass(frozen=True)
class DetectorSettingsCore:
    max_targets: int = 32
    min_points: int = 3
    eps_m: float = 0.45
    eps_per_m: float = 0.012
    max_height_m: float = 4.0  # foreground taller than this above ground is not a road user (trees, signs)
    background: BackgroundSettings = field(default_factory=BackgroundSettings)
    occlusion: OcclusionSettings = field(default_factory=OcclusionSettings)
    mixed_pixels: MixedPixelSettings = field(default_factory=MixedPixelSettings)


@dataclass
class SensorState:
    background: RangeImageBackground
    ground: GroundGrid


class Detector:
    """Keeps one background model per sensor; ``detect`` handles any sensor's cloud."""

    def __init__(self, settings: DetectorSettingsCore | None = None, model_dir: Path | None = None) -> None:
        self.settings = settings or DetectorSettingsCore()
        self.model_dir = model_dir
        self.sensors: dict[str, SensorState] = {}

    def _state(self, cloud: PointCloud) -> SensorState:
        state = self.sensors.get(cloud.sensor_id)
        if state is None:
            rings = int(cloud.points["ring"].max()) + 1 if len(cloud.points) else 16
            rings = 16 if rings <= 16 else 32
            loaded = (
                RangeImageBackground.load(self._path(cloud.sensor_id), rings, self.settings.background)
                if self.model_dir
                else None
            )
            state = SensorState(loaded or RangeImageBackground(rings, self.settings.background), GroundGrid())
            self.sensors[cloud.sensor_id] = state
        return state

    def _path(self, sensor_id: str) -> Path:
        assert self.model_dir is not None
        return inside(self.model_dir, f"background_{check_chunk(sensor_id, 'sensor id')}.npz")

    def save(self) -> None:
        if self.model_dir is None:
            return
        for sensor_id, state in self.sensors.items():
            if state.background.learned:
                state.background.save(self._path(sensor_id))

    def detect(self, cloud: PointCloud, priors: Priors = NO_PRIORS) -> DetectionList:
        """One revolution's detections; ``priors``: the tracker's established objects predicted to this
        revolution (``priors.revolution_priors``), which split merged neighbours and complete cars seen
        end-on or in part."""
        state = self._state(cloud)
        pts = cloud.points
        x, y, z = pts["x"], pts["y"], pts["z"]
        rot = rotation(cloud.sensor_pose)
        origin = np.asarray(cloud.sensor_pose.position_m)

        def site(index: np.ndarray | slice) -> np.ndarray:  # only the points needed go to the site frame
            return np.column_stack([x[index], y[index], z[index]]).astype(np.float64) @ rot.T + origin

        background = state.background
        cell, range_m = background.cells_and_ranges(pts)
        foreground = background.update(pts["ring"], pts["azimuth_deg"], range_m, cloud.stamp_s, cell)
        if not state.background.learned:
            state.ground.learn(site(slice(None)))
        elif state.background.frames % GROUND_EVERY_FRAMES == 0:  # the road does not change between turns
            state.ground.learn(site(~foreground))
        candidates = np.nonzero(foreground)[0]
        if len(candidates) and self.settings.mixed_pixels.enabled:
            # returns from beams that straddled an edge float between two surfaces
            image = np.full(background.rings * background.bins, np.inf, np.float32)
            image[cell] = range_m
            c, r, mp = cell[candidates], range_m[candidates], self.settings.mixed_pixels
            mixed = between_surfaces(c, r, image, background.bins, mp)
            mixed |= isolated(c, r, image, background.rings, background.bins, mp)
            candidates = candidates[~mixed]
        xyz = site(candidates)
        if len(candidates):
            above = state.ground.above_ground(xyz)
            candidates, xyz = candidates[above], xyz[above]
        detections = self._objects(
            xyz,
            range_m[candidates].astype(np.float64),
            pts["time_s"][candidates],
            cloud,
            state,
            origin,
            lambda: (cell[candidates], range_image(cell, range_m, background.rings, background.bins)),
            priors,
            float(pts["time_s"][-1]) if len(pts) else 0.0,
        )
        dropped = max(0, len(detections) - self.settings.max_targets)
        detections.sort(
            key=lambda d: np.hypot(d[0].box.center_m[0] - origin[0], d[0].box.center_m[1] - origin[1])
        )
        kept = [d for d, _ in detections[: self.settings.max_targets]]
        return DetectionList(
            stamp_s=cloud.stamp_s,
            frame_id="site",
            sensor_id=cloud.sensor_id,
            scan_index=cloud.scan_index,
            detections=kept,
            dropped=dropped,
        )

    def _objects(
        self,
        xyz: np.ndarray,
        range_m: np.ndarray,
        times: np.ndarray,
        cloud: PointCloud,
        state: SensorState,
        origin: np.ndarray,
        shadows: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None,
        priors: Priors = NO_PRIORS,
        revolution_s: float = 0.1,
    ) -> list[tuple[Detection, int]]:
        """Clusters of the foreground points to detections; ``shadows`` gives the points' range-image cells
        and the revolution's range image, to join objects cut in two by something in front of them;
        ``times``: the points' offsets from the cloud's stamp, ``revolution_s`` the revolution's span."""
        s = self.settings
        labels = cluster(xyz[:, :2], range_m, s.eps_m, s.eps_per_m, s.min_points)
        members = [np.nonzero(labels == label)[0] for label in range(labels.max() + 1 if len(labels) else 0)]
        if shadows is not None and len(members) >= 2:
            cell, image = shadows()
            members = merge_shadowed(
                members, cell, range_m, xyz[:, :2], image, s.background.azimuth_bin_deg, s.occlusion
            )
        prior_distance = priors.distances(xyz[:, :2]) if len(priors) and members else None
        if prior_distance is not None:
            members = split_by_priors(members, prior_distance, priors, s.min_points)
            members = split_off_cars(members, prior_distance, priors, xyz, s.min_points)
            members = join_by_priors(members, prior_distance, priors)
        deskew_seam(members, xyz, times, revolution_s, prior_distance, priors)
        members.sort(key=len, reverse=True)
        # one ground lookup for all clusters (a lookup costs as much as a small cluster's box)
        parts = [xyz[m] for m in members]
        grounds = (
            state.ground.height_at(np.array([moments(part)[:2] for part in parts]))
            if members
            else np.empty(0)
        )
        boxes: list[FittedBox | None] = [
            fit_box(part, float(g), origin[:2]) for part, g in zip(parts, grounds, strict=True)
        ]
        expected: list[ExpectedCar | None] = [None] * len(members)
        # inside a car's predicted footprint: not a car by its shape, or a piece of one
        if prior_distance is not None:
            for i, (m, g) in enumerate(zip(members, grounds, strict=True)):
                box = boxes[i]
                # a car-shaped cluster nearly its car's length keeps its own fit (completing it from the
                # track, too, fed the constant-velocity prediction's lag in a turn back into the
                # detections); a shorter one is partly hidden, and grown away from the sensor its box
                # goes the wrong way when what hides it is another road user
                if box is None:
                    continue
                tracked = known_car(prior_distance[m], priors, cloud.stamp_s + float(times[m].mean()))
                if tracked is None:
                    if box.object_class == "car" and known_other(prior_distance[m], priors):
                        boxes[i] = fit_box(parts[i], float(g), origin[:2], not_car=True)
                    continue
                if box.object_class == "car":
                    seen = _seen_length(parts[i][:, :2], tracked)
                    if seen >= SHORTER_THAN * tracked.length:
                        continue
                    if seen < PIECE_OF_LENGTH * tracked.length:
                        tracked = dataclasses.replace(tracked, track_axes=True)
                expected[i] = tracked
                boxes[i] = fit_box(parts[i], float(g), origin[:2], tracked)
        # a car seen in pieces (occluded in part, or a gap between its faces): smaller clusters inside its
        # completed box are part of it
        reach: np.ndarray | None = None  # each cluster's points: their centre and the farthest one from it
        for i in range(len(members)):
            car = boxes[i]
            if car is None or car.object_class != "car":
                continue
            if reach is None:
                reach = _reach(xyz, members)
            # a cluster whose every point is beyond the car's corners cannot be inside it: not worth the
            # share's arithmetic (most pairs, when a revolution has a dozen objects)
            corner = float(np.hypot(car.size[0] / 2 + PIECE_MARGIN_M, car.size[1] / 2 + PIECE_MARGIN_M))
            apart = np.hypot(reach[:, 0] - car.center[0], reach[:, 1] - car.center[1]) - reach[:, 2] > corner
            # (its points tell, not its box: a roof seen apart from the side face, completed from the
            # track to a whole car, has its box's centre a car's width off)
            absorbed = [
                j
                for j in range(i + 1, len(members))
                if (other := boxes[j]) is not None
                and (
                    _inside(other.center, car, margin_m=0.0)
                    or (
                        not apart[j]
                        and _share_inside(xyz[members[j], :2], car, margin_m=PIECE_MARGIN_M) >= PIECE_SHARE
                    )
                )
            ]
            if absorbed:
                members[i] = np.concatenate([members[i], *(members[j] for j in absorbed)])
                boxes[i] = self._fit(xyz[members[i]], state, origin, expected[i])
                for j in absorbed:
                    boxes[j] = None
        out = []
        for member, box in zip(members, boxes, strict=True):
            if box is None or box.size[2] > s.max_height_m:
                continue
            if (
                box.object_class == "pedestrian"
                and prior_distance is not None
                and riding(prior_distance[member], priors)
            ):  # upright, but faster than anyone walks: a rider (an e-scooter's deck is at the road)
                box = dataclasses.replace(box, object_class="cyclist")
            out.append(
                (
                    Detection(
                        box=Box(
                            center_m=tuple(box.center.tolist()),
                            size_m=tuple(box.size.tolist()),
                            yaw_rad=box.yaw,
                        ),
                        num_points=len(member),
                        object_class=box.object_class,  # type: ignore[arg-type]
                        class_confidence=box.confidence,
                        score=detection_score(len(member), box.confidence),
                        sensor_id=cloud.sensor_id,
                        time_offset_s=float(times[member].mean()),
                        yaw_availability="sign_unknown" if box.yaw_measured else "unavailable",
                    ),
                    len(member),
                )
            )
        return out

    @staticmethod
    def _fit(
        points: np.ndarray,
        state: SensorState,
        origin: np.ndarray,
        known: ExpectedCar | None = None,
    ) -> FittedBox:
        ground = state.ground.height_at(points[:, :2].mean(axis=0, keepdims=True))[0]
        return fit_box(points, float(ground), origin[:2], known)


SHORTER_THAN = 0.9  # a car-shaped cluster shorter than this share of its track's car is completed from it
PIECE_OF_LENGTH = 0.5  # shorter still, a piece of it whose own axes are not worth the track's


def _seen_length(xy: np.ndarray, car: ExpectedCar) -> float:
    along = xy @ np.array([np.cos(car.yaw), np.sin(car.yaw)])
    return float(np.ptp(along))


PIECE_MARGIN_M = 0.1
PIECE_SHARE = 0.9  # of a smaller cluster's points inside a car's box: a piece of that car


def _reach(xyz: np.ndarray, members: list[np.ndarray]) -> np.ndarray:
    """(K, 3): each cluster's centre in the ground plane and its points' largest distance from it."""
    out = np.empty((len(members), 3))
    for k, m in enumerate(members):
        xy = xyz[m, :2]
        centre = xy.mean(axis=0)
        out[k, :2] = centre
        out[k, 2] = float(np.sqrt(((xy - centre) ** 2).sum(axis=1).max()))
    return out


def _share_inside(xy: np.ndarray, box: FittedBox, margin_m: float) -> float:
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    d = xy - box.center[:2]
    along, across = d @ np.array([c, s]), d @ np.array([-s, c])
    inside = (np.abs(along) <= box.size[0] / 2 + margin_m) & (np.abs(across) <= box.size[1] / 2 + margin_m)
    return float(inside.mean())


def _inside(point: np.ndarray, box: FittedBox, margin_m: float) -> bool:
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    dx, dy = point[0] - box.center[0], point[1] - box.center[1]
    along, across = c * dx + s * dy, -s * dx + c * dy
    return bool(abs(along) <= box.size[0] / 2 + margin_m and abs(across) <= box.size[1] / 2 + margin_m)


def warm_up() -> None:
    """Compile (or load from numba's cache) the clustering, box and per-point loops now, not on the first
    cloud (compiled on it, they held that cloud for seconds and the inbox dropped the next ones), on
    arrays typed as the service meets them: a cloud's fields are read-only views of the bus payload."""
    xy = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.05], [0.1, 0.2]])
    cluster(xy, np.ones(len(xy)))
    rectangle_yaw(xy)
    walker = np.column_stack([xy + 8.0, np.linspace(0.2, 1.7, len(xy))])
    fit_box(walker, 0.0, np.zeros(2))
    received = np.frombuffer(np.zeros(4, POINT_DTYPE).tobytes(), POINT_DTYPE)
    RangeImageBackground(16).warm_up(received)
