"""ARCAS messages as Foxglove messages: the pure core of the foxglove service and of ``arcas record``.

Frames, as the 3D panel sees them (a tree under ``site``):

- ``site``: the site frame (z up), where tracks live.
- ``lidar/<sensor>``: a sensor's frame; its cloud is drawn in it; site -> sensor from its pose.
- ``headset/<id>``: a headset's SLAM frame (the bus convention: right-handed, z up, body x forward); its
  pose and its hazards are drawn in it. Its parent is ``site`` while calibrated, else ``group/<g>``
  while it is in a group with a transform to the group's frame (a group frame is a tree of its own).

Foxglove's ``FrameTransform`` gives the child frame's pose in the parent (p_parent = R p_child + t).
ARCAS' calibration transform maps the other way (p_headset = R p_site + t) and is inverted here; a
sensor pose (sensor -> site) and a group transform (member -> group) already point the right way.

Nothing here touches the bus or a socket: every method takes messages and returns Foxglove messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    PointCloud,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from pydantic import BaseModel

from shared import schemas
from shared.alignment import RigidTransform
from shared.schemas.hazards import RISKS, hazard_list

SITE_FRAME = "site"

CLASS_COLOURS: dict[str, tuple[float, float, float]] = {
    "pedestrian": (1.0, 0.6, 0.1),
    "cyclist": (0.2, 0.85, 0.3),
    "car": (0.25, 0.5, 1.0),
    "unknown": (0.7, 0.7, 0.7),
}
RISK_COLOURS: dict[str, tuple[float, float, float]] = {
    "low": (0.9, 0.9, 0.2),
    "medium": (1.0, 0.55, 0.0),
    "high": (1.0, 0.1, 0.1),
}
STATE_COLOURS: dict[str, tuple[float, float, float]] = {
    "calibrated": (0.2, 0.9, 0.3),
    "collecting": (0.3, 0.7, 1.0),
    "drifting": (1.0, 0.55, 0.0),
    "failed": (1.0, 0.1, 0.1),
    "uncalibrated": (0.8, 0.8, 0.8),
}
CONFIRMED_ALPHA = 0.55
DIMMED_ALPHA = 0.18  # coasting and tentative tracks: seen before, not now


def sensor_frame(sensor_id: str) -> str:
    return f"lidar/{sensor_id}"


def headset_frame(headset_id: str) -> str:
    return f"headset/{headset_id}"


def group_frame(group_id: str) -> str:
    return f"group/{group_id}"


def stamp(seconds: float) -> Timestamp:
    return Timestamp.from_epoch_secs(max(0.0, seconds))


def _colour(rgb: tuple[float, float, float], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)


def _pose(position: Any = (0.0, 0.0, 0.0), xyzw: Any = (0.0, 0.0, 0.0, 1.0)) -> Pose:
    x, y, z = (float(c) for c in position)
    qx, qy, qz, qw = (float(c) for c in xyzw)
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _transform(parent: str, child: str, t: RigidTransform, at_s: float) -> FrameTransform:
    x, y, z = t.translation_tuple()
    qx, qy, qz, qw = t.quaternion_xyzw()
    return FrameTransform(
        timestamp=stamp(at_s),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=x, y=y, z=z),
        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


# The cloud channel's point layout: what a 3D panel colours by (intensity, ring), nothing it cannot use.
CLOUD_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "u1"), ("ring", "u1")])
CLOUD_FIELDS = [
    PackedElementField(name="x", offset=0, type=PackedElementFieldNumericType.Float32),
    PackedElementField(name="y", offset=4, type=PackedElementFieldNumericType.Float32),
    PackedElementField(name="z", offset=8, type=PackedElementFieldNumericType.Float32),
    PackedElementField(name="intensity", offset=12, type=PackedElementFieldNumericType.Uint8),
    PackedElementField(name="ring", offset=13, type=PackedElementFieldNumericType.Uint8),
]


def decimate(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` of ``points``, evenly spaced through the revolution (every k-th firing, so
    every ring and azimuth keeps its share), as ``CLOUD_DTYPE``."""
    step = max(1, math.ceil(len(points) / max(1, max_points)))
    kept = points[::step]
    out = np.empty(len(kept), CLOUD_DTYPE)
    for name in CLOUD_DTYPE.names or ():
        out[name] = kept[name]
    return out


def point_cloud(cloud: schemas.PointCloud, max_points: int) -> PointCloud:
    """One revolution as a ``foxglove.PointCloud`` in its sensor's frame."""
    return points_message(cloud.points, sensor_frame(cloud.sensor_id), cloud.stamp_s, max_points)


def points_message(points: np.ndarray, frame_id: str, stamp_s: float, max_points: int) -> PointCloud:
    """``POINT_DTYPE`` points as a ``foxglove.PointCloud`` (x, y, z, intensity, ring)."""
    return PointCloud(
        timestamp=stamp(stamp_s),
        frame_id=frame_id,
        pose=_pose(),
        point_stride=CLOUD_DTYPE.itemsize,
        fields=CLOUD_FIELDS,
        data=decimate(points, max_points).tobytes(),
    )


def sensor_transform(sensor_id: str, pose: schemas.Pose, at_s: float) -> FrameTransform:
    """site -> sensor from the sensor's pose (sensor frame -> site frame)."""
    t = RigidTransform.from_quaternion(pose.orientation_xyzw, pose.position_m)
    return _transform(SITE_FRAME, sensor_frame(sensor_id), t, at_s)


def track_entity(track: schemas.Track, at_s: float, lifetime_s: float) -> SceneEntity:
    """A box in its class colour, ``#id class speed`` above it and an arrow of its velocity (1 s long);
    coasting and tentative tracks dimmed."""
    rgb = CLASS_COLOURS.get(track.object_class, CLASS_COLOURS["unknown"])
    alpha = CONFIRMED_ALPHA if track.state == "confirmed" else DIMMED_ALPHA
    box = track.box
    cx, cy, cz = box.center_m
    length, width, height = box.size_m
    vx, vy, _ = track.velocity_mps
    speed = math.hypot(vx, vy)
    label = f"#{track.track_id} {track.object_class} {speed:.1f} m/s"
    if track.state != "confirmed":
        label += f" ({track.state})"
    arrows = []
    if speed > 0.2:  # a standing target has no direction worth an arrow
        heading = math.atan2(vy, vx)
        arrows.append(
            ArrowPrimitive(
                pose=_pose((cx, cy, cz + height / 2), _yaw_quat(heading)),
                shaft_length=max(0.05, speed - 0.3),
                shaft_diameter=0.08,
                head_length=0.3,
                head_diameter=0.25,
                color=_colour(rgb, min(1.0, alpha + 0.3)),
            )
        )
    return SceneEntity(
        timestamp=stamp(at_s),
        frame_id=SITE_FRAME,
        id=f"track/{track.track_id}",
        lifetime=Duration.from_secs(lifetime_s),
        cubes=[
            CubePrimitive(
                pose=_pose((cx, cy, cz), _yaw_quat(box.yaw_rad)),
                size=Vector3(x=length, y=width, z=height),
                color=_colour(rgb, alpha),
            )
        ],
        arrows=arrows,
        texts=[
            TextPrimitive(
                pose=_pose((cx, cy, cz + height / 2 + 0.4)),
                billboard=True,
                font_size=14,
                scale_invariant=True,
                color=_colour((1.0, 1.0, 1.0), 0.5 + alpha / 2),
                text=label,
            )
        ],
    )


def view_cone(fov_deg: float, range_m: float, segments: int = 16) -> list[Point3]:
    """The outline of a horizontal field of view in the body frame (x forward, y left): from the eye out
    to ``range_m`` along the left edge, round the arc and back along the right edge."""
    half = math.radians(min(fov_deg, 359.0)) / 2
    arc = [
        Point3(x=range_m * math.cos(a), y=range_m * math.sin(a), z=0.0)
        for a in np.linspace(half, -half, segments + 1)
    ]
    eye = Point3(x=0.0, y=0.0, z=0.0)
    return [eye, *arc, eye]


@dataclass
class HeadsetState:
    pose: schemas.HeadsetPose | None = None
    transform: schemas.FrameTransform | None = None  # the calibration's, site -> headset
    groups: dict[str, schemas.FrameTransform] = field(default_factory=dict)  # group id -> member -> group


@dataclass
class SceneSettings:
    max_points: int = 30_000
    cone_range_m: float = 6.0
    lifetime_s: float = 0.5  # an entity not refreshed within this vanishes (a track that ended)
    max_headsets: int = 256


class BusScene:
    """What the 3D panel shows, kept from the messages as they come: the latest pose, calibration and
    group transforms of each headset, the latest hazards and sensor poses."""

    def __init__(self, settings: SceneSettings | None = None) -> None:
        self.settings = settings or SceneSettings()
        self.headsets: dict[str, HeadsetState] = {}
        self.sensor_poses: dict[str, schemas.Pose] = {}
        self.hazards: schemas.SiteHazards | None = None

    def _headset(self, headset_id: str) -> HeadsetState:
        state = self.headsets.get(headset_id)
        if state is None:
            if len(self.headsets) >= self.settings.max_headsets:
                self.headsets.pop(next(iter(self.headsets)))  # bounded: the first heard goes
            state = self.headsets[headset_id] = HeadsetState()
        return state

    # ---- inputs ------------------------------------------------------------------------------------

    def on_pose(self, pose: schemas.HeadsetPose) -> None:
        self._headset(pose.headset_id).pose = pose

    def on_transform(self, transform: schemas.FrameTransform) -> FrameTransforms | None:
        """A calibration transform (site -> headset) or a group transform (member -> group); returns the
        ``/tf`` message it changes."""
        state = self._headset(transform.headset_id)
        if transform.group_id is not None:
            state.groups[transform.group_id] = transform
        else:
            state.transform = transform
        tf = self.headset_transform(transform.headset_id, transform.stamp_s)
        return FrameTransforms(transforms=[tf]) if tf is not None else None

    def on_sensor_pose(self, sensor_id: str, pose: schemas.Pose, at_s: float) -> FrameTransforms | None:
        """A sensor's pose (from its cloud or its ingest's status); ``/tf`` when it is new or moved."""
        if self.sensor_poses.get(sensor_id) == pose:
            return None
        self.sensor_poses[sensor_id] = pose
        return FrameTransforms(transforms=[sensor_transform(sensor_id, pose, at_s)])

    def on_hazards(self, hazards: schemas.SiteHazards) -> None:
        self.hazards = hazards

    # ---- outputs -----------------------------------------------------------------------------------

    def headset_transform(self, headset_id: str, at_s: float) -> FrameTransform | None:
        """The headset frame's parent: the site while calibrated, else its (first) group."""
        state = self.headsets.get(headset_id)
        if state is None:
            return None
        calibration = state.transform
        if calibration is not None and calibration.status == "calibrated":
            site_to_headset = RigidTransform.from_quaternion(
                calibration.rotation_xyzw, calibration.translation_m
            )
            return _transform(SITE_FRAME, headset_frame(headset_id), site_to_headset.inverse(), at_s)
        for group_id, member in state.groups.items():
            member_to_group = RigidTransform.from_quaternion(member.rotation_xyzw, member.translation_m)
            return _transform(group_frame(group_id), headset_frame(headset_id), member_to_group, at_s)
        return None

    def transforms(self, at_s: float) -> FrameTransforms | None:
        """Every frame known now (sent every second so a viewer that joins late has the whole tree)."""
        out = [sensor_transform(s, pose, at_s) for s, pose in self.sensor_poses.items()]
        for headset_id in self.headsets:
            tf = self.headset_transform(headset_id, at_s)
            if tf is not None:
                out.append(tf)
        return FrameTransforms(transforms=out) if out else None

    def calibration_state(self, headset_id: str) -> str:
        state = self.headsets.get(headset_id)
        if state is None or state.transform is None:
            return "uncalibrated"
        return state.transform.status

    def headset_entity(self, headset_id: str, at_s: float) -> SceneEntity | None:
        state = self.headsets.get(headset_id)
        if state is None or state.pose is None:
            return None
        pose = state.pose
        calibration = self.calibration_state(headset_id)
        rgb = STATE_COLOURS.get(calibration, STATE_COLOURS["uncalibrated"])
        x, y, z = pose.position_m
        label = f"{headset_id} {calibration}"
        if pose.tracking_state != "tracking":
            label += f" (SLAM {pose.tracking_state})"
        return SceneEntity(
            timestamp=stamp(at_s),
            frame_id=headset_frame(headset_id),
            id=f"headset/{headset_id}",
            lifetime=Duration.from_secs(max(self.settings.lifetime_s, 1.0)),
            spheres=[
                SpherePrimitive(
                    pose=_pose((x, y, z)), size=Vector3(x=0.25, y=0.25, z=0.25), color=_colour(rgb)
                )
            ],
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    pose=_pose((x, y, z), pose.orientation_xyzw),
                    thickness=2.0,
                    scale_invariant=True,
                    points=view_cone(pose.fov_deg, self.settings.cone_range_m),
                    color=_colour(rgb, 0.8),
                )
            ],
            texts=[
                TextPrimitive(
                    pose=_pose((x, y, z + 0.5)),
                    billboard=True,
                    font_size=14,
                    scale_invariant=True,
                    color=_colour(rgb),
                    text=label,
                )
            ],
        )

    def hazard_entities(self, at_s: float) -> list[SceneEntity]:
        """Each active hazard (risk above low, or a cue shown) as a line from the wearer to the target in
        the wearer's frame, with its risk and TTC."""
        hazards = self.hazards
        if hazards is None:
            return []
        out = []
        for headset_id in hazards.headset_ids:
            state = self.headsets.get(headset_id)
            if state is None or state.pose is None:
                continue
            wearer = state.pose.position_m
            for item in hazard_list(hazards, headset_id).items:
                if item.risk == "low" and item.cue == "none":
                    continue
                rgb = RISK_COLOURS[item.risk]
                ttc = "no TTC" if item.ttc_s is None else f"TTC {item.ttc_s:.1f} s"
                mid = [(a + b) / 2 for a, b in zip(wearer, item.p, strict=True)]
                out.append(
                    SceneEntity(
                        timestamp=stamp(at_s),
                        frame_id=headset_frame(headset_id),
                        id=f"hazard/{headset_id}/{item.source}/{item.id}",
                        lifetime=Duration.from_secs(self.settings.lifetime_s),
                        lines=[
                            LinePrimitive(
                                type=LinePrimitiveLineType.LineStrip,
                                thickness=3.0,
                                scale_invariant=True,
                                points=[Point3(x=p[0], y=p[1], z=p[2]) for p in (wearer, item.p)],
                                color=_colour(rgb, 0.9),
                            )
                        ],
                        texts=[
                            TextPrimitive(
                                pose=_pose(mid),
                                billboard=True,
                                font_size=13,
                                scale_invariant=True,
                                color=_colour(rgb),
                                text=f"{item.risk} {ttc} ({item.cue})",
                            )
                        ],
                    )
                )
        return out

    def scene(self, tracks: schemas.TrackList | None, at_s: float) -> SceneUpdate:
        """The whole scene: tracks (when given), every headset with a pose, the active hazards. Entities
        of the previous update that are not in this one are deleted."""
        lifetime = self.settings.lifetime_s
        entities = [track_entity(t, at_s, lifetime) for t in tracks.tracks] if tracks is not None else []
        entities += [e for h in self.headsets if (e := self.headset_entity(h, at_s)) is not None]
        entities += self.hazard_entities(at_s)
        deletions = []
        if tracks is not None:  # a track list is the whole set: anything older goes
            deletions.append(SceneEntityDeletion(timestamp=stamp(at_s), type=SceneEntityDeletionType.All))
        return SceneUpdate(deletions=deletions, entities=entities)


# ---- raw messages as JSON --------------------------------------------------------------------------

# Arrays with more elements than this are summarised (dtype, shape, bytes), as the zenoh CLI codec does:
# a cloud's 28k points belong on the PointCloud channel, not in a JSON tree.
JSON_ARRAY_LIMIT = 256


def _jsonable(value: Any) -> Any:
    if isinstance(value, BaseModel):  # the fields themselves: the wire serialiser would pack arrays
        return {name: _jsonable(getattr(value, name)) for name in type(value).model_fields}
    if isinstance(value, np.ndarray):
        if value.size > JSON_ARRAY_LIMIT:
            return {"dtype": str(value.dtype), "shape": list(value.shape), "nbytes": int(value.nbytes)}
        if value.dtype.names is not None:
            return [{n: _jsonable(row[n]) for n in value.dtype.names} for row in value]
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None  # JSON has no NaN: the protocol's nil
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def as_json(message: schemas.Message) -> dict[str, Any]:
    """A message as a JSON object for the Raw Messages and Plot panels: its fields, with small arrays as
    lists (structured ones as lists of objects) and large ones summarised."""
    body: dict[str, Any] = _jsonable(message)
    body["msg_type"] = message.msg_type
    return body


def json_schema(message_cls: type[schemas.Message]) -> dict[str, Any]:
    """The JSON schema of a message class, as Foxglove wants it for a channel (a plain object schema;
    array fields are left open since they may be lists or summaries)."""
    schema = _open_arrays(message_cls.model_json_schema(mode="serialization"))
    schema["properties"]["msg_type"] = {"const": message_cls.msg_type}
    return {**schema, "title": f"arcas.{message_cls.msg_type}"}


def _open_arrays(schema: Any) -> Any:
    """An array field's serialisation schema says "an object" (the wire form); here it is a list when small
    and a summary object when large."""
    if isinstance(schema, dict):
        if (
            schema.get("type") == "object"
            and schema.get("additionalProperties") is True
            and ("properties" not in schema)
        ):
            return {**schema, "type": ["array", "object"]}
        return {k: _open_arrays(v) for k, v in schema.items()}
    if isinstance(schema, list):
        return [_open_arrays(v) for v in schema]
    return schema


# ---- every ARCAS message -> the Foxglove channels it feeds ---------------------------------------

SCENE_TOPIC = "/arcas/scene"
TF_TOPIC = "/tf"
STATS_TOPIC = "/arcas/stats"


def cloud_topic(sensor_id: str) -> str:
    return f"/arcas/{sensor_id}/cloud"


def sensor_of_cloud_topic(topic: str) -> str | None:
    """The sensor id of a ``cloud_topic``, None for any other topic."""
    middle = topic.removeprefix("/arcas/").removesuffix("/cloud")
    return middle if topic == cloud_topic(middle) and "/" not in middle else None


def json_topic(key: str) -> str:
    """The JSON channel of a Zenoh key: the key with a leading slash (``/arcas/demo/tracks``)."""
    return "/" + key.lstrip("/")


Output = tuple[str, Any]  # (Foxglove topic, a foxglove.messages object or a JSON dict)


class BusView:
    """Turns each ARCAS message on a key into what the Foxglove channels carry. ``wanted(topic, cls)``
    says whether anyone reads a channel (``cls``: the message class of a JSON channel, for its schema;
    None for Foxglove's own): nothing is built for a channel nobody reads (the live service asks its
    WebSocket clients; a recording wants everything)."""

    def __init__(self, settings: SceneSettings | None = None) -> None:
        self.scene = BusScene(settings)
        self.last_tracks_s = 0.0

    def outputs(
        self,
        key: str,
        message: schemas.Message,
        now_s: float,
        wanted: Any = lambda topic, message_cls: True,
    ) -> list[Output]:
        scene = self.scene
        out: list[Output] = []
        if isinstance(message, schemas.PointCloud):
            tf = scene.on_sensor_pose(message.sensor_id, message.sensor_pose, message.stamp_s)
            if tf is not None:
                out.append((TF_TOPIC, tf))
            if wanted(cloud_topic(message.sensor_id), None):
                out.append((cloud_topic(message.sensor_id), point_cloud(message, scene.settings.max_points)))
            return out  # no JSON: the points are on the cloud channel
        if isinstance(message, schemas.PacketBatch):
            return out  # raw Velodyne bytes: for replay, nothing to look at
        if isinstance(message, schemas.HeadsetPose):
            scene.on_pose(message)
        elif isinstance(message, schemas.FrameTransform):
            tf = scene.on_transform(message)
            if tf is not None:
                out.append((TF_TOPIC, tf))
        elif isinstance(message, schemas.SiteHazards):
            scene.on_hazards(message)
            for headset_id in message.headset_ids:
                topic = json_topic(f"{key.rsplit('/', 1)[0]}/headsets/{headset_id}/hazards")
                if wanted(topic, schemas.HazardList):  # what the hazards stage would put on that key
                    out.append((topic, as_json(hazard_list(message, headset_id))))
        elif isinstance(message, schemas.TrackList):
            self.last_tracks_s = now_s
            if wanted(SCENE_TOPIC, None):
                out.append((SCENE_TOPIC, scene.scene(message, message.stamp_s)))
            if wanted(STATS_TOPIC, None):
                out.append((STATS_TOPIC, self.stats(message, now_s)))
        if wanted(json_topic(key), type(message)):
            out.append((json_topic(key), as_json(message)))
        return out

    def idle(self, now_s: float, after_s: float, wanted: Any = lambda topic, cls: True) -> list[Output]:
        """With no track list for ``after_s``: the headsets and hazards still move (no LiDAR needed)."""
        if now_s - self.last_tracks_s < after_s or not wanted(SCENE_TOPIC, None):
            return []
        return [(SCENE_TOPIC, self.scene.scene(None, now_s))]

    def stats(self, tracks: schemas.TrackList, now_s: float) -> dict[str, Any]:
        """Counts and ages for the Plot panel, measured where the viewer sits."""
        scene = self.scene
        hazards = scene.hazards
        items = hazards.items if hazards is not None else np.zeros(0, schemas.HAZARD_ITEM_DTYPE)
        return {
            "tracks": len(tracks.tracks),
            "confirmed": sum(t.state == "confirmed" for t in tracks.tracks),
            "sensors": len(tracks.sensors),
            "headsets": len(scene.headsets),
            "calibrated": sum(scene.calibration_state(h) == "calibrated" for h in scene.headsets),
            "hazard_items": len(items),
            "hazards_high": int(np.count_nonzero(items["risk"] == RISKS.index("high"))),
            "track_age_ms": round((now_s - tracks.stamp_s) * 1e3, 3),
            "hazards_data_age_ms": (
                None if hazards is None or hazards.data_age_s is None else round(hazards.data_age_s * 1e3, 3)
            ),
        }
