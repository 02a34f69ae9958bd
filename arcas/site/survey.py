"""``arcas survey``: one sensor's height, roll and pitch from its own data.

The static scene is learned as the detector learns its background (``RangeImageBackground``): returns
that repeat revolution after revolution are surfaces; people and cars passing are not. The ground is
the largest near-horizontal plane of those static points below the sensor (Open3D's RANSAC, then a
least-squares refit on its inliers); its normal is the site's up in the sensor frame, its distance
the sensor's height. Refused, with the reason, when there is no clear ground (too few inliers, or a
second level plane nearly as large: a terrace, a ramp) or when the scene does not stand still (a
moving sensor: the learned background explains few of the later returns).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from services.detector.background import BackgroundSettings, RangeImageBackground
from shared.schemas import PointCloud

GROUND_DISTANCE_M = 0.06  # RANSAC inlier distance (the range noise of a VLP-16 is ~2-3 cm)
MAX_TILT_DEG = 25.0  # a plane tilted more than this in the sensor frame is a wall or a slope, not the ground
MIN_GROUND_POINTS = 300
MIN_GROUND_SHARE = 0.05  # of the static points
SECOND_PLANE_SHARE = 0.35  # a second level plane this large (of the first's inliers) ...
SECOND_PLANE_OFFSET_M = 0.25  # ... this far above or below it: two grounds, no clear one
MIN_STATIC_SHARE = 0.85  # below it, the scene moved (or the sensor did): still real captures 0.96-0.99
STATIC_MARGIN_M = 0.15


@dataclass
class StaticScene:
    points: np.ndarray  # (n, 3) float64, sensor frame: returns the learned background explains
    revolutions: int
    static_share: float | None  # share of the later revolutions' returns on the background; None: too few
    learned_from: int  # revolutions the background was learned from


def learn_static(
    clouds: Iterable[PointCloud], rings: int | None = None, max_revolutions: int = 600
) -> StaticScene:
    """The static returns of a capture's revolutions. The first half (at least 3 revolutions) teaches
    the background; every return of every revolution that falls on it is kept. With fewer than 4
    revolutions nothing can be told apart: every return is kept and ``static_share`` is None."""
    scans = [c.points for c in clouds if len(c.points)][:max_revolutions]
    if not scans:
        return StaticScene(np.zeros((0, 3)), 0, None, 0)
    rings = rings or int(max(int(s["ring"].max()) for s in scans)) + 1
    if len(scans) < 4:
        xyz = np.concatenate([_xyz(s) for s in scans])
        return StaticScene(xyz, len(scans), None, 0)
    learn = max(3, len(scans) // 2)
    background = RangeImageBackground(
        rings, BackgroundSettings(learn_s=float(learn - 1), min_support=min(3, learn))
    )
    for k in range(learn):  # one revolution a "second": learn_s counts revolutions here
        s = scans[k]
        background.update(s["ring"], s["azimuth_deg"], _range(s), float(k))
    flat = background.range_m.reshape(-1)
    kept, explained, total = [], 0, 0
    for k, s in enumerate(scans):
        cell = background.cells(s["ring"], s["azimuth_deg"])
        ref = flat[cell]
        on = np.isfinite(ref) & (
            np.abs(_range(s) - ref) < STATIC_MARGIN_M + 0.01 * np.where(np.isfinite(ref), ref, 0)
        )
        kept.append(_xyz(s)[on])
        if k >= learn:
            explained += int(on.sum())
            total += len(s)
    return StaticScene(np.concatenate(kept), len(scans), explained / total if total else None, learn)


def _xyz(points: np.ndarray) -> np.ndarray:
    return np.stack([points["x"], points["y"], points["z"]], axis=1).astype(np.float64)


def _range(points: np.ndarray) -> np.ndarray:
    return np.sqrt(points["x"] ** 2 + points["y"] ** 2 + points["z"] ** 2)


@dataclass
class Plane:
    normal: np.ndarray  # unit, pointing up (towards the sensor)
    offset_m: float  # n·p + offset = 0; the sensor (origin) is offset_m above it
    inliers: int
    residual_m: float  # rms distance of the inliers


def _ransac_plane(points: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    o3d.utility.random.seed(seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    model, inliers = cloud.segment_plane(
        distance_threshold=GROUND_DISTANCE_M, ransac_n=3, num_iterations=2000
    )
    return np.asarray(model, dtype=np.float64), np.asarray(inliers, dtype=np.int64)


def refit(points: np.ndarray) -> Plane:
    """The least-squares plane of ``points`` (the smallest principal axis), its normal pointing up."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[2] if vt[2][2] >= 0 else -vt[2]
    offset = -float(normal @ centre)
    residual = float(np.sqrt(np.mean((points @ normal + offset) ** 2)))
    return Plane(normal, offset, len(points), residual)


def level_planes(points: np.ndarray, wanted: int = 2, tries: int = 6, seed: int = 0) -> list[Plane]:
    """Up to ``wanted`` near-horizontal planes, largest first: RANSAC, refit on its inliers, and the
    inliers taken away before the next; a steep plane (a wall) is taken away and not counted."""
    planes: list[Plane] = []
    rest = points
    for k in range(tries):
        if len(planes) >= wanted or len(rest) < MIN_GROUND_POINTS:
            break
        _, inliers = _ransac_plane(rest, seed + k)
        if len(inliers) < 3:
            break
        plane = refit(rest[inliers])
        # the refit's own inliers (its band), so a second plane is what is left beyond this one
        band = np.abs(rest @ plane.normal + plane.offset_m) < GROUND_DISTANCE_M
        if math.degrees(math.acos(min(1.0, abs(plane.normal[2])))) <= MAX_TILT_DEG and plane.offset_m > 0:
            plane = refit(rest[band])
            planes.append(plane)
        rest = rest[~band]
    return planes


@dataclass
class Survey:
    height_m: float | None = None
    roll_deg: float | None = None
    pitch_deg: float | None = None
    yaw_deg: float | None = None  # as given (--heading-deg), else None: left as it is
    ground_inliers: int = 0
    ground_share: float = 0.0
    residual_m: float | None = None
    static_points: int = 0
    static_share: float | None = None
    revolutions: int = 0
    refused: bool = False
    reason: str | None = None
    warnings: list[str] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        out = asdict(self)
        for key in ("height_m", "residual_m"):
            if out[key] is not None:
                out[key] = round(out[key], 4)
        for key in ("roll_deg", "pitch_deg", "static_share", "ground_share"):
            if out[key] is not None:
                out[key] = round(out[key], 4)
        return out


def tilt_from_up(normal: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (degrees) of a sensor whose frame sees the site's up as ``normal``: with the
    sensor -> site rotation Rz(yaw) Ry(pitch) Rx(roll), R^T e_z = (-sin p, sin r cos p, cos r cos p)."""
    n = normal / np.linalg.norm(normal)
    pitch = math.asin(max(-1.0, min(1.0, -float(n[0]))))
    roll = math.atan2(float(n[1]), float(n[2]))
    return math.degrees(roll), math.degrees(pitch)


def survey(scene: StaticScene, heading_deg: float | None = None, max_range_m: float = 40.0) -> Survey:
    result = Survey(
        yaw_deg=heading_deg,
        static_points=len(scene.points),
        static_share=scene.static_share,
        revolutions=scene.revolutions,
    )
    if scene.static_share is None:
        result.warnings.append(
            f"{scene.revolutions} revolution(s): too few to tell the static scene from what moves; "
            "every return was used"
        )
    elif scene.static_share < MIN_STATIC_SHARE:
        return _refuse(
            result,
            f"the scene does not stand still: the learned background explains {scene.static_share:.0%} of "
            "the later returns (a moving sensor?)",
        )
    p = scene.points
    horizontal = np.hypot(p[:, 0], p[:, 1])
    below = p[(horizontal > 1.0) & (horizontal < max_range_m) & (p[:, 2] < -0.3)]
    if len(below) < MIN_GROUND_POINTS:
        return _refuse(result, f"only {len(below)} static returns below the sensor within {max_range_m:g} m")
    planes = level_planes(below)
    if not planes:
        return _refuse(result, "no near-horizontal plane below the sensor")
    ground = planes[0]
    result.ground_inliers = ground.inliers
    result.ground_share = ground.inliers / len(scene.points)
    result.residual_m = ground.residual_m
    if ground.inliers < MIN_GROUND_POINTS or result.ground_share < MIN_GROUND_SHARE:
        return _refuse(
            result,
            f"no clear ground: {ground.inliers} inliers, {result.ground_share:.1%} of the static returns",
        )
    if len(planes) > 1:
        second = planes[1]
        apart = abs(second.offset_m - ground.offset_m)
        if second.inliers >= SECOND_PLANE_SHARE * ground.inliers and apart > SECOND_PLANE_OFFSET_M:
            return _refuse(
                result,
                f"two ground planes {ground.offset_m:.2f} m and {second.offset_m:.2f} m below the sensor "
                f"({ground.inliers} and {second.inliers} inliers): no clear ground",
            )
    result.height_m = ground.offset_m
    result.roll_deg, result.pitch_deg = tilt_from_up(ground.normal)
    return result


def _refuse(result: Survey, reason: str) -> Survey:
    result.refused, result.reason = True, reason
    return result


def clouds_of(source: str, model: str, seconds: float) -> Sequence[PointCloud]:
    """The revolutions of a capture file, or of ``seconds`` of a live sensor at ``udp://HOST:PORT``."""
    from pathlib import Path

    from services.lidar_ingest.offline import capture_clouds

    if source.startswith("udp://"):
        return list(_live_clouds(source, model, seconds))
    path = Path(source.removeprefix("pcap://"))
    clouds = []
    for cloud in capture_clouds(path, model):
        clouds.append(cloud)
        if cloud.end_stamp_s - clouds[0].stamp_s >= seconds:
            break
    return clouds


def _live_clouds(source: str, model: str, seconds: float) -> Iterable[PointCloud]:
    import time

    from services.lidar_ingest.pipeline import SensorPipeline, model_by_name, scan_to_cloud
    from services.lidar_ingest.sources import UdpSource, parse_source
    from shared.schemas import Pose
    from shared.velodyne import DATA_PACKET_BYTES

    url = parse_source(source)
    udp = UdpSource(url.host, url.port)
    pipeline = SensorPipeline("survey", model_by_name(model), lambda reason, detail: None)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            datagram = udp.receive(lambda reason: None)
            if datagram is None or len(datagram.payload) != DATA_PACKET_BYTES:
                continue
            for scan in pipeline.feed(datagram.payload, datagram.recv_s).scans:
                assert pipeline.model is not None
                yield scan_to_cloud(scan, "survey", pipeline.model, Pose())
    finally:
        udp.close()
