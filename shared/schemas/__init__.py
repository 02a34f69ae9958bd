"""Every message on the ARCAS bus, and the codec that puts them on the wire.

Import message classes from here; ``decode(payload)`` turns any ARCAS payload back into its model.
"""

from shared.schemas.arrays import Array
from shared.schemas.base import REGISTRY, Message, construct_all
from shared.schemas.codec import decode, encode, encode_fields, zenoh_encoding_string
from shared.schemas.geometry import IDENTITY_QUAT, Pose, Quat, Vec3
from shared.schemas.hazards import (
    HAZARD_ITEM_DTYPE,
    HazardItem,
    HazardList,
    HazardTarget,
    SiteHazards,
    hazard_list,
    headset_rows,
)
from shared.schemas.headset import (
    CalibrationCommand,
    FrameTransform,
    GroupCommand,
    HeadsetPose,
    SharedPose,
    TransformQuality,
)
from shared.schemas.lidar import (
    POINT_DTYPE,
    RETURN_BOTH,
    RETURN_LAST,
    RETURN_STRONGEST,
    VELODYNE_DATA_PACKET_BYTES,
    PacketBatch,
    PointCloud,
)
from shared.schemas.paths import GROUP_OF_CLASS, PATH_GROUPS, PathGroup, PathSet, SitePath
from shared.schemas.perception import Box, Detection, DetectionList, Track, TrackList
from shared.schemas.status import ServiceStatus

__all__ = [
    "GROUP_OF_CLASS",
    "HAZARD_ITEM_DTYPE",
    "IDENTITY_QUAT",
    "PATH_GROUPS",
    "POINT_DTYPE",
    "REGISTRY",
    "RETURN_BOTH",
    "RETURN_LAST",
    "RETURN_STRONGEST",
    "VELODYNE_DATA_PACKET_BYTES",
    "Array",
    "Box",
    "CalibrationCommand",
    "Detection",
    "DetectionList",
    "FrameTransform",
    "GroupCommand",
    "HazardItem",
    "HazardList",
    "HazardTarget",
    "HeadsetPose",
    "Message",
    "PacketBatch",
    "PathGroup",
    "PathSet",
    "PointCloud",
    "Pose",
    "Quat",
    "ServiceStatus",
    "SharedPose",
    "SiteHazards",
    "SitePath",
    "Track",
    "TrackList",
    "TransformQuality",
    "Vec3",
    "construct_all",
    "decode",
    "encode",
    "encode_fields",
    "hazard_list",
    "headset_rows",
    "zenoh_encoding_string",
]
