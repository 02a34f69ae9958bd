"""Byte layout of a Velodyne 16/32-beam data packet (UDP payload, 1206 bytes, little-endian).

    12 blocks × 100 bytes:  flag 0xFFEE (bytes FF EE) | azimuth uint16 (0.01°, 0-35999)
                            | 32 × (distance uint16 in distance-resolution units, reflectivity uint8)
    timestamp uint32        µs past the top of the hour (first firing of the packet)
    return mode uint8       0x37 strongest, 0x38 last, 0x39 dual
    product id uint8        0x21 HDL-32E, 0x22 VLP-16, 0x28 VLP-32C, ...

Position packets (GPS/PPS telemetry) are 512 bytes, sent to port 8308.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

DATA_PACKET_BYTES = 1206
POSITION_PACKET_BYTES = 512
BLOCKS_PER_PACKET = 12
CHANNELS_PER_BLOCK = 32
BLOCK_FLAG = 0xEEFF  # bytes FF EE read as little-endian uint16
MAX_AZIMUTH = 35999

CHANNEL_DTYPE = np.dtype([("distance", "<u2"), ("reflectivity", "u1")])
BLOCK_DTYPE = np.dtype(
    [("flag", "<u2"), ("azimuth", "<u2"), ("channels", CHANNEL_DTYPE, (CHANNELS_PER_BLOCK,))]
)
PACKET_DTYPE = np.dtype(
    [
        ("blocks", BLOCK_DTYPE, (BLOCKS_PER_PACKET,)),
        ("timestamp_us", "<u4"),
        ("return_mode", "u1"),
        ("product_id", "u1"),
    ]
)
assert PACKET_DTYPE.itemsize == DATA_PACKET_BYTES


class ReturnModeByte(IntEnum):
    STRONGEST = 0x37
    LAST = 0x38
    DUAL = 0x39


RETURN_MODE_BYTES: dict[int, str] = {
    ReturnModeByte.STRONGEST: "strongest",
    ReturnModeByte.LAST: "last",
    ReturnModeByte.DUAL: "dual",
}
