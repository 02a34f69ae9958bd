"""Headset poses, calibration transforms and shared-frame poses of headset groups."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.schemas.base import Id, Message
from shared.schemas.geometry import IDENTITY_QUAT, Quat, Vec3

TrackingState = Literal["tracking", "limited", "lost"]

# Where a wearer's eyes (the headset's tracked point) are below the top of the head: the one body
# measure that ties a LiDAR box (its top) to a headset pose. Calibration and simulated headsets use it.
EYE_BELOW_TOP_M = 0.11
CalibrationStatus = Literal["uncalibrated", "collecting", "calibrated", "failed", "drifting"]
AlignmentMode = Literal["6dof", "4dof"]


class HeadsetPose(Message):
    """A headset's pose in its own SLAM frame (right-handed, z up). ``frame_id`` is the headset id.

    ``stamp_s`` is server time (the gateway corrects the headset clock); ``device_stamp_s`` is the
    headset's own clock as sent.
    """

    msg_type = "headset.HeadsetPose"
    schema_version = 1

    headset_id: Id
    position_m: Vec3
    orientation_xyzw: Quat
    tracking_state: TrackingState = "tracking"
    slam_session_id: Id = Field(description="changes when the headset's SLAM map is reset")
    device_stamp_s: float
    fov_deg: float = Field(default=106.0, gt=0.0, le=360.0, description="horizontal field of view (hello)")


class TransformQuality(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rmse_m: float = Field(ge=0.0, description="residual of the alignment over its inliers, metres")
    uncertainty_m: float | None = Field(
        default=None,
        ge=0.0,
        description="how far off the wearer's placement may be with this transform (about 90 % of the time "
        "on real AR tracking): 3 × the RMS residual over every pair of the fit, outliers included, or over "
        "its last second's pairs when those are worse; calibration refuses a transform above 4 m",
    )
    samples: int = Field(ge=0)
    path_length_m: float = Field(ge=0.0)
    mode: AlignmentMode
    ego_track_id: int | None = None
    singular_values: tuple[float, float, float] | None = None


class FrameTransform(Message):
    """p_target = R p_source + t, with R from ``rotation_xyzw`` and t from ``translation_m``.

    ``frame_id`` is the target frame. Calibration publishes site -> headset (``source_frame="site"``,
    ``frame_id`` = headset id); group sync publishes member headset -> group frame.
    """

    msg_type = "headset.FrameTransform"
    schema_version = 2  # 2: TransformQuality.uncertainty_m

    headset_id: Id
    source_frame: str
    group_id: Id | None = None
    slam_session_id: Id | None = None
    status: CalibrationStatus
    progress: float = Field(default=0.0, ge=0.0, le=1.0, description="fraction of the calibration walk done")
    rotation_xyzw: Quat = IDENTITY_QUAT
    translation_m: Vec3 = (0.0, 0.0, 0.0)
    quality: TransformQuality | None = None
    failure_reason: str | None = None


class SharedPose(Message):
    """A group member's pose in the group's shared frame (``frame_id``), at pose rate."""

    msg_type = "headset.SharedPose"
    schema_version = 1

    group_id: Id
    headset_id: Id
    position_m: Vec3
    orientation_xyzw: Quat
    velocity_mps: Vec3 = (0.0, 0.0, 0.0)
    needs_reanchor: bool = Field(
        default=False, description="the member's SLAM was reset since it was anchored"
    )


CalibrationAction = Literal["start", "cancel", "reset"]
GroupAction = Literal["join", "leave", "anchor"]


class CalibrationCommand(Message):
    """A headset asks calibration to start a walk, cancel it, or forget its transform (``reset``)."""

    msg_type = "headset.CalibrationCommand"
    schema_version = 1

    headset_id: Id
    action: CalibrationAction


class GroupCommand(Message):
    """Group membership and the reference-point procedure of multi-headset operation.

    ``join`` adds the headset to ``group_id`` (``primary`` makes it the group's frame), ``anchor`` says
    every member stands at the reference point now, facing about the same way, and the calibration
    motion starts; ``leave`` removes it.
    """

    msg_type = "headset.GroupCommand"
    schema_version = 1

    group_id: Id
    headset_id: Id
    action: GroupAction
    primary: bool = False
