"""The web view's pure core: ARCAS messages in, the JSON the page draws out.

Two views:

- **site** (``SiteState.state``): the site frame from above — sensors with their range, the latest
  revolution's points (decimated), confirmed and coasting tracks as oriented boxes, every headset
  placed in the site with its transform in force, its view cone, calibration state and active hazards
  as lines to their targets, and every service's health. ``GET /api/state`` is this document.
- **wearer** (``wearer_view``): what one headset is sent, from the gateway's own frames as an observer
  reads them (``shared.headset_protocol.observer``): the camera at the headset's pose, each item in the
  frame's cue — a box projected into the view, or an arrow at the edge — with its TTC and risk.
  Nothing is recomputed: the cue, side and vertical are the frame's; only the drawing is done here.

Headset poses, calibration and hazards are kept by the foxglove view's ``BusScene``: the two views show
the same state. Nothing here touches the bus or a socket.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared import schemas
from shared.alignment import RigidTransform
from shared.headset_protocol import conventions
from shared.headset_protocol.observer import Watched
from shared.schemas.hazards import hazard_list
from shared.service.metrics import QUANTILES, leaves

# Horizontal range drawn around each sensor, by model (the data sheets' ranges).
SENSOR_RANGE_M = {"VLP-16": 100.0, "VLP-32C": 200.0, "HDL-32E": 100.0}
SHOWN_TRACKS = ("confirmed", "coasting")  # a tentative track is not a hazard either (docs/protocol.md)
# The corners of a unit box, centred: the bottom face, then the top (the page draws edges by index).
CORNERS = np.array(
    [
        [0.5, 0.5, -0.5],
        [0.5, -0.5, -0.5],
        [-0.5, -0.5, -0.5],
        [-0.5, 0.5, -0.5],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [-0.5, -0.5, 0.5],
        [-0.5, 0.5, 0.5],
    ]
)
NEAR_M = 0.1  # a corner nearer the eye than this (or behind it) is not projected


def _r(value: float | None, digits: int = 3) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), digits)


def _path_length(points: np.ndarray) -> float:
    return float(np.hypot(*np.diff(points, axis=0).T).sum()) if len(points) > 1 else 0.0


def _yaw_of(rotation: np.ndarray) -> float:
    return float(math.atan2(rotation[1, 0], rotation[0, 0]))


def quat_matrix(xyzw: Any) -> np.ndarray:
    x, y, z, w = (float(c) for c in xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass
class Headset:
    pose: schemas.HeadsetPose | None = None
    transform: schemas.FrameTransform | None = None  # the calibration's, site -> headset


@dataclass
class ViewSettings:
    max_points: int = 6000
    cone_range_m: float = 6.0
    tracks_fresh_s: float = 1.0  # a track list older than this is not shown (no tracker running)
    headset_fresh_s: float = 3.0  # a headset with no pose for this long is not shown
    max_headsets: int = 256


class SiteState:
    """The site view's state, kept from the messages as they come."""

    def __init__(self, settings: ViewSettings | None = None) -> None:
        self.settings = settings or ViewSettings()
        self.headsets: dict[str, Headset] = {}
        self.hazards: schemas.SiteHazards | None = None
        self.tracks: schemas.TrackList | None = None
        self.tracks_s = 0.0  # when it arrived
        self.paths: list[dict[str, Any]] = []  # the site's paths as drawn (the newest set)
        self.sensors: dict[str, dict[str, Any]] = {}
        self.clouds: dict[str, dict[str, Any]] = {}
        self.services: list[dict[str, Any]] = []
        self._counters: dict[tuple[str, str], tuple[float, dict[str, int]]] = {}

    # ---- inputs ------------------------------------------------------------------------------------

    def on_tracks(self, tracks: schemas.TrackList, now_s: float) -> None:
        self.tracks, self.tracks_s = tracks, now_s

    def on_paths(self, paths: schemas.PathSet) -> None:
        """The site's paths, each centre-line at most every 2 m (cm), with its group, source and tracks."""
        rows = []
        for path in paths.paths:
            step = max(1, int(np.ceil(len(path.centre_m) / max(1.0, _path_length(path.centre_m) / 2.0))))
            keep = np.r_[0 : len(path.centre_m) : step, len(path.centre_m) - 1]
            rows.append(
                {
                    "id": path.path_id,
                    "group": path.group,
                    "source": path.source,
                    "tracks": int(path.tracks.max()),
                    "width_m": _r(float(np.median(path.width_m)), 2),
                    "speed_mps": _r(float(np.median(path.speed_mps)), 1),
                    "points": np.round(path.centre_m[np.unique(keep)], 2).reshape(-1).tolist(),
                }
            )
        self.paths = rows

    def _headset(self, headset_id: str) -> Headset:
        headset = self.headsets.get(headset_id)
        if headset is None:
            if len(self.headsets) >= self.settings.max_headsets:
                self.headsets.pop(next(iter(self.headsets)))  # bounded: the first heard goes
            headset = self.headsets[headset_id] = Headset()
        return headset

    def on_pose(self, pose: schemas.HeadsetPose) -> None:
        self._headset(pose.headset_id).pose = pose

    def on_transform(self, transform: schemas.FrameTransform) -> None:
        if transform.group_id is None:  # a calibration (site -> headset), not a group frame
            self._headset(transform.headset_id).transform = transform

    def on_hazards(self, hazards: schemas.SiteHazards) -> None:
        self.hazards = hazards

    def on_cloud(self, cloud: schemas.PointCloud, now_s: float) -> None:
        """The revolution's points in the site frame, decimated, as a flat [x, y, z, ...] list (cm)."""
        pose = cloud.sensor_pose
        to_site = RigidTransform.from_quaternion(pose.orientation_xyzw, pose.position_m)
        points = cloud.points[:: max(1, math.ceil(len(cloud.points) / self.settings.max_points))]
        xyz = np.stack([points["x"], points["y"], points["z"]], axis=1).astype(np.float64)
        site = to_site.apply(xyz) if len(xyz) else xyz
        self.sensors[cloud.sensor_id] = {
            "id": cloud.sensor_id,
            "model": cloud.model,
            "x": _r(pose.position_m[0]),
            "y": _r(pose.position_m[1]),
            "z": _r(pose.position_m[2]),
            "range_m": SENSOR_RANGE_M.get(cloud.model, 100.0),
        }
        self.clouds[cloud.sensor_id] = {
            "sensor": cloud.sensor_id,
            "stamp_s": cloud.stamp_s,
            "received_s": now_s,
            "points": np.round(site, 2).ravel().tolist(),
        }

    def on_status(self, rows: list[dict[str, Any]], now_s: float) -> None:
        """``arcas status``'s rows: each service's health, its counters as rates, its p50/p90 timings."""
        out = []
        for row in rows:
            key = (row["service"], row["instance"])
            counters = {k: int(v) for k, v in row.get("counters", {}).items() if isinstance(v, int | float)}
            before = self._counters.get(key)
            rates: dict[str, float] = {}
            if before is not None and now_s > before[0]:
                dt = now_s - before[0]
                rates = {
                    k: round((v - before[1].get(k, 0)) / dt, 2)
                    for k, v in counters.items()
                    if v >= before[1].get(k, 0) and v != before[1].get(k, 0)
                }
            self._counters[key] = (now_s, counters)
            timings: dict[str, dict[str, float]] = {}
            for path, number in leaves(row.get("state", {})):
                *head, last = path
                if last in QUANTILES and head:
                    timings.setdefault(".".join(head), {})[last] = number
            out.append(
                {
                    "service": row["service"],
                    "instance": row["instance"],
                    "alive": bool(row.get("alive")),
                    "healthy": bool(row.get("healthy")),
                    "stalled": row.get("stalled", []),
                    "uptime_s": _r(row.get("uptime_s"), 1),
                    "rates": dict(sorted(rates.items(), key=lambda kv: -kv[1])[:6]),
                    "rejected": sum(int(v) for v in row.get("rejected", {}).values()),
                    "rejected_by": row.get("rejected", {}),
                    "timings": timings,
                    "last_error": row.get("last_error"),
                }
            )
            for sensor_id, sensor in (row.get("state", {}).get("sensors", {}) or {}).items():
                if row["service"] == "lidar_ingest" and isinstance(sensor, dict):
                    self._sensor_from_status(sensor_id, sensor)
        self.services = out

    def _sensor_from_status(self, sensor_id: str, sensor: dict[str, Any]) -> None:
        """A sensor known from lidar_ingest's status, before (or without) any cloud."""
        if sensor_id in self.sensors:
            return
        try:
            pose = schemas.Pose.model_validate(sensor.get("pose") or {})
        except ValueError:
            return
        model = str(sensor.get("model", "VLP-16"))
        self.sensors[sensor_id] = {
            "id": sensor_id,
            "model": model,
            "x": _r(pose.position_m[0]),
            "y": _r(pose.position_m[1]),
            "z": _r(pose.position_m[2]),
            "range_m": SENSOR_RANGE_M.get(model, 100.0),
        }

    # ---- outputs -----------------------------------------------------------------------------------

    def site_from_headset(self, headset_id: str) -> RigidTransform | None:
        """headset frame -> site frame while the headset is calibrated, else None."""
        headset = self.headsets.get(headset_id)
        transform = headset.transform if headset is not None else None
        if transform is None or transform.status != "calibrated":
            return None
        return RigidTransform.from_quaternion(transform.rotation_xyzw, transform.translation_m).inverse()

    def track_rows(self, now_s: float) -> list[dict[str, Any]]:
        tracks = self.tracks
        if tracks is None or now_s - self.tracks_s > self.settings.tracks_fresh_s:
            return []
        rows = []
        for t in tracks.tracks:
            if t.state not in SHOWN_TRACKS:
                continue
            (x, y, z), (length, width, height) = t.box.center_m, t.box.size_m
            vx, vy, _ = t.velocity_mps
            rows.append(
                {
                    "id": t.track_id,
                    "class": t.object_class,
                    "state": t.state,
                    "x": _r(x),
                    "y": _r(y),
                    "z": _r(z),
                    "length": _r(length),
                    "width": _r(width),
                    "height": _r(height),
                    "yaw": _r(t.box.yaw_rad, 4),
                    "vx": _r(vx),
                    "vy": _r(vy),
                    "speed": _r(math.hypot(vx, vy), 2),
                }
            )
        return rows

    def headset_rows(self, now_s: float) -> list[dict[str, Any]]:
        hazards = self.hazards
        hazard_ids = set(hazards.headset_ids) if hazards is not None else set()
        rows = []
        for headset_id, headset in self.headsets.items():
            pose = headset.pose
            if pose is None or now_s - pose.stamp_s > self.settings.headset_fresh_s:
                continue
            to_site = self.site_from_headset(headset_id)
            transform = headset.transform
            quality = transform.quality if transform is not None else None
            row: dict[str, Any] = {
                "id": headset_id,
                "calibration": transform.status if transform is not None else "uncalibrated",
                "tracking": pose.tracking_state,
                "fov_deg": pose.fov_deg,
                "uncertainty_m": _r(quality.uncertainty_m) if quality is not None else None,
                "placed": to_site is not None,
                "x": None,
                "y": None,
                "yaw": None,
                "hazards": [],
            }
            if to_site is not None:
                eye = to_site.apply(np.array([pose.position_m], dtype=float))[0]
                heading = to_site.rotation @ quat_matrix(pose.orientation_xyzw)
                row.update(x=_r(eye[0]), y=_r(eye[1]), yaw=_r(_yaw_of(heading), 4))
                if hazards is not None and headset_id in hazard_ids:
                    row["hazards"] = self._hazard_lines(hazards, headset_id, to_site)
            rows.append(row)
        return rows

    def _hazard_lines(
        self, hazards: schemas.SiteHazards, headset_id: str, to_site: RigidTransform
    ) -> list[dict[str, Any]]:
        """The active hazards (risk above low, or a cue shown) with their targets placed in the site."""
        out = []
        for item in hazard_list(hazards, headset_id).items:
            if item.risk == "low" and item.cue == "none":
                continue
            target = to_site.apply(np.array([item.p], dtype=float))[0]
            out.append(
                {
                    "target": item.id,
                    "source": item.source,
                    "class": item.object_class,
                    "risk": item.risk,
                    "cue": item.cue,
                    "ttc_s": _r(item.ttc_s, 2),
                    "distance_m": _r(item.distance_m, 2),
                    "x": _r(target[0]),
                    "y": _r(target[1]),
                }
            )
        return out

    def state(self, now_s: float) -> dict[str, Any]:
        tracks = self.tracks
        fresh = tracks is not None and now_s - self.tracks_s <= self.settings.tracks_fresh_s
        return {
            "t": now_s,
            "tracks_stamp_s": tracks.stamp_s if tracks is not None and fresh else None,  # what is drawn
            "tracks": self.track_rows(now_s),
            "headsets": self.headset_rows(now_s),
            "sensors": list(self.sensors.values()),
            "services": self.services,
            "paths": self.paths,
        }


# ---- the wearer's view ---------------------------------------------------------------------------


def project(camera_p: np.ndarray, camera_r: np.ndarray, points: np.ndarray, fov_deg: float) -> list[Any]:
    """Points of the headset frame (right-handed, z up) seen from the eye at ``camera_p`` looking along
    body x of ``camera_r``, as image coordinates scaled so the horizontal field of view spans u in
    [-1, 1] (u right, v up; v is scaled as u: the page multiplies both by half its width). A point
    behind the eye (or nearer than ``NEAR_M``) is None."""
    body = (points - camera_p) @ camera_r  # camera_r.T @ (p - eye), row-wise
    scale = 1.0 / math.tan(math.radians(min(fov_deg, 170.0)) / 2)
    out: list[Any] = []
    for x, y, z in body:
        out.append(None if x < NEAR_M else [round(-y / x * scale, 4), round(z / x * scale, 4)])
    return out


def box_corners(p: Any, size: Any, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (CORNERS * np.asarray(size, dtype=float)) @ rotation.T + np.asarray(p, dtype=float)


def floor_grid(
    eye: np.ndarray, rotation: np.ndarray, fov_deg: float, step_m: float = 2.0, reach_m: float = 20.0
) -> list[Any]:
    """World-locked lines on the floor of the headset frame (z = 0: its origin is on the floor), every
    ``step_m`` within ``reach_m`` of the eye, projected as polylines (a None breaks a line): the ground
    the wearer stands on, so the view reads as a view."""
    n = int(reach_m / step_m)
    x0, y0 = (round(float(c) / step_m) * step_m for c in eye[:2])
    ticks = np.arange(-n, n + 1) * step_m
    samples = np.linspace(-reach_m, reach_m, 2 * n + 1)
    lines = []
    for axis in (0, 1):
        for tick in ticks:
            points = np.zeros((len(samples), 3))
            points[:, axis] = (x0 if axis == 0 else y0) + samples
            points[:, 1 - axis] = (y0 if axis == 0 else x0) + tick
            lines.append(project(eye, rotation, points, fov_deg))
    return lines


def wearer_view(headset_id: str, watched: Watched | None) -> dict[str, Any]:
    """What ``headset_id`` is sent, ready to draw: its camera, and each item of its newest hazards frame
    with the frame's cue; boxes with their corners projected into its view."""
    view: dict[str, Any] = {
        "headset": headset_id,
        "connected": watched is not None and watched.connected,
        "error": (watched.error or {}).get("code") if watched is not None else None,
        "calibration": None,
        "seq": None,
        "t": None,
        "stale": None,
        "data_age_s": None,
        "fov_deg": 106.0,
        "camera": None,
        "floor": [],
        "items": [],
        "boxes": 0,
        "arrows": 0,
    }
    if watched is None:
        return view
    if watched.calibration is not None:
        view["calibration"] = watched.calibration.get("status")
    pose, frame = watched.pose, watched.hazards
    convention = (pose or {}).get("convention", "unity")
    camera: tuple[np.ndarray, np.ndarray] | None = None
    if pose is not None:
        eye = np.array(conventions.point_to_rh(convention, pose["p"]), dtype=float)
        rotation = quat_matrix(conventions.quat_to_rh(convention, pose["q"]))
        camera = (eye, rotation)
        view["fov_deg"] = float(pose.get("fov_deg", 106.0))
        view["camera"] = {"p": [_r(c) for c in eye], "yaw": _r(_yaw_of(rotation), 4), "t": pose.get("t")}
        view["floor"] = floor_grid(eye, rotation, view["fov_deg"])
    if frame is None:
        return view
    view.update(seq=frame["seq"], t=frame["t"], stale=frame["stale"], data_age_s=_r(frame.get("data_age_s")))
    for item in frame["items"]:
        p = conventions.point_to_rh(convention, item["p"])
        _, _, qz, qw = conventions.quat_to_rh(convention, item["q"])
        yaw = 2.0 * math.atan2(qz, qw)  # a rotation about up only
        row = {
            "id": item["id"],
            "source": item["source"],
            "class": item["class"],
            "cue": item["cue"],
            "side": item["side"],
            "vertical": item["vertical"],
            "risk": item["risk"],
            "ttc_s": _r(item["ttc_s"], 2),
            "distance_m": _r(item["distance_m"], 2),
            "bearing_deg": _r(item["bearing_deg"], 1),
            "p": [_r(c) for c in p],
            "size": [_r(c) for c in item["size"]],
            "yaw": _r(yaw, 4),
            "corners": None,
            "label": None,
        }
        if item["cue"] == "box" and camera is not None:
            corners = box_corners(p, item["size"], yaw)
            row["corners"] = project(camera[0], camera[1], corners, view["fov_deg"])
            top = np.array([[p[0], p[1], p[2] + float(item["size"][2]) / 2]])
            row["label"] = project(camera[0], camera[1], top, view["fov_deg"])[0]
        view["items"].append(row)
    view["boxes"] = sum(1 for i in view["items"] if i["cue"] == "box")
    view["arrows"] = sum(1 for i in view["items"] if i["cue"] == "arrow")
    return view
