"""LiDAR messages: raw packet batches and one point cloud per revolution."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from shared.schemas.arrays import Array
from shared.schemas.base import Id, Message, WireLimits
from shared.schemas.geometry import Pose

VELODYNE_DATA_PACKET_BYTES = 1206

LidarModel = Literal["VLP-16", "VLP-32C", "HDL-32E"]
ReturnMode = Literal["strongest", "last", "dual"]

# return_type values of a point (same meaning as velodyne-decoder's: which echo it is)
RETURN_STRONGEST = 1
RETURN_LAST = 2
RETURN_BOTH = 3  # dual mode, the strongest echo was also the last one

# One decoded point. Packed (23 bytes) because it travels as raw bytes.
POINT_DTYPE = np.dtype(
    [
        ("x", "<f4"),  # m, sensor frame: x forward at azimuth 0, y left, z up
        ("y", "<f4"),
        ("z", "<f4"),
        ("intensity", "u1"),  # calibrated reflectivity 0-255
        ("ring", "u1"),  # laser index ordered by elevation, 0 = lowest
        ("return_type", "u1"),  # RETURN_* above
        ("azimuth_deg", "<f4"),  # firing azimuth, degrees clockwise from x seen from above, 0-360
        ("time_s", "<f4"),  # firing time relative to the cloud's stamp_s
    ]
)


# The largest revolution any supported sensor makes: an HDL-32E in dual-return mode (3,616 packets/s
# of 384 points) over lidar_ingest's longest revolution, 0.25 s.
MAX_CLOUD_POINTS = 3616 * 384 // 4
MAX_BATCH_PACKETS = 1024


class PacketBatch(Message):
    """Raw data packets as received, for recording and remote decoding. ``frame_id`` is the sensor id."""

    msg_type = "lidar.PacketBatch"
    schema_version = 1
    wire_limits = WireLimits(
        max_bytes=MAX_BATCH_PACKETS * (VELODYNE_DATA_PACKET_BYTES + 8) + 4096, max_containers=32
    )

    sensor_id: Id
    model: LidarModel
    payloads: Array(np.uint8, (None, VELODYNE_DATA_PACKET_BYTES)) = Field(  # type: ignore[valid-type]
        description="N data-packet payloads of 1206 bytes each, in arrival order"
    )
    stamps_s: Array(np.float64, (None,)) = Field(  # type: ignore[valid-type]
        description="first firing of each packet (device clock resolved to UNIX epoch seconds)"
    )

    @model_validator(mode="after")
    def _same_count(self) -> PacketBatch:
        if len(self.payloads) != len(self.stamps_s):
            raise ValueError(f"{len(self.payloads)} payloads but {len(self.stamps_s)} stamps")
        return self


class PointCloud(Message):
    """One revolution in the sensor frame. ``stamp_s`` is the first firing, ``frame_id`` the sensor id."""

    msg_type = "lidar.PointCloud"
    schema_version = 1
    wire_limits = WireLimits(max_bytes=MAX_CLOUD_POINTS * POINT_DTYPE.itemsize + 4096, max_containers=32)

    sensor_id: Id
    model: LidarModel
    return_mode: ReturnMode
    scan_index: int = Field(ge=0, description="revolution counter of this sensor since the source started")
    end_stamp_s: float = Field(description="last firing of the revolution, UNIX epoch seconds")
    points: Array(POINT_DTYPE, (None,))  # type: ignore[valid-type]
    sensor_pose: Pose = Field(default_factory=Pose, description="sensor frame -> site frame")
    coverage: float = Field(ge=0.0, le=1.0, description="fraction of the 360° swept by received packets")
    complete: bool = Field(description="a whole revolution with no missing packets")
    packets: int = Field(ge=0, description="data packets that went into this cloud")
