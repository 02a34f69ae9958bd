"""Detections of one revolution and the fused track list, both in the site frame."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shared.schemas.arrays import Array
from shared.schemas.base import Id, Message, WireLimits
from shared.schemas.geometry import Vec3

ObjectClass = Literal["pedestrian", "cyclist", "car", "unknown"]
TrackState = Literal["tentative", "confirmed", "coasting"]
# what a box's yaw says of the object's heading (as Autoware's ``orientation_availability``): its heading
# or the opposite one ("sign_unknown": a fitted rectangle's axis), its heading ("available": a learned
# detector's), or nothing measured ("unavailable": the yaw was taken from elsewhere, e.g. the track)
YawAvailability = Literal["sign_unknown", "available", "unavailable"]


class Box(BaseModel):
    """An upright oriented box: centre, size along its own axes, yaw about z."""

    model_config = ConfigDict(extra="forbid")

    center_m: Vec3
    size_m: Vec3 = Field(description="length (along yaw), width, height, metres")
    yaw_rad: float = Field(description="heading of the length axis from site x, counter-clockwise, radians")


class Detection(BaseModel):
    model_config = ConfigDict(extra="forbid")

    box: Box
    num_points: int = Field(ge=0)
    object_class: ObjectClass = "unknown"
    class_confidence: float = Field(default=0.0, ge=0.0, le=1.0)
    score: float = Field(
        default=1.0,
        allow_inf_nan=False,
        description="how sure the detector is that this is an object at all, higher is surer, on the "
        "detector's own scale (ours: 0 to 1; a learned detector's logit may be negative); a track's score "
        "is its mean",
    )
    sensor_id: Id
    time_offset_s: float = Field(
        default=0.0, description="mean firing time of its points after the list's stamp_s"
    )
    yaw_availability: YawAvailability = Field(
        default="sign_unknown",
        description="whether box.yaw_rad was measured: the heading up to its sign (sign_unknown), the "
        "heading (available), or not at all (unavailable: taken from elsewhere, e.g. the track, and no "
        "measurement of the heading)",
    )


class DetectionList(Message):
    """Every object found in one revolution. ``stamp_s`` is the cloud's, ``frame_id`` is ``"site"``."""

    msg_type = "perception.DetectionList"
    schema_version = 3  # 2: Detection.score; 3: Detection.yaw_availability
    # 2,000 detections (4 maps and arrays each, about 200 bytes), far above the detector's max_targets
    wire_limits = WireLimits(max_bytes=1024 * 1024, max_containers=8_192)

    sensor_id: Id
    scan_index: int = Field(ge=0)
    detections: list[Detection]
    dropped: int = Field(default=0, ge=0, description="objects left out because max_targets was reached")


class Track(BaseModel):
    """One tracked object: Kalman state [x, y, z, vx, vy, vz] with its covariance."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)

    track_id: int = Field(ge=0)
    state: TrackState
    object_class: ObjectClass = "unknown"
    class_confidence: float = Field(default=0.0, ge=0.0, le=1.0)
    score: float = Field(default=0.0, allow_inf_nan=False, description="the mean score of its detections")
    position_m: Vec3
    velocity_mps: Vec3
    covariance: Array(np.float64, (6, 6)) = Field(  # type: ignore[valid-type]
        description="state covariance, m² and (m/s)², order x y z vx vy vz"
    )
    box: Box
    age_s: float = Field(ge=0.0)
    hits: int = Field(ge=0)
    misses: int = Field(ge=0, description="consecutive updates without a detection")


class TrackList(Message):
    """The fused track set after one update. ``frame_id`` is ``"site"``; ``stamp_s`` is the time the
    updated states describe (the detections' mean firing time), which is what predictions start from."""

    msg_type = "perception.TrackList"
    schema_version = 2  # 2: Track.score
    wire_limits = WireLimits(max_bytes=2 * 1024 * 1024, max_containers=16_384)  # 2,000 tracks (8 each)

    tracks: list[Track]
    sensors: list[str] = Field(
        default_factory=list, description="sensors whose detections went into this update"
    )
