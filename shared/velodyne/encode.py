"""Writing Velodyne data packets: the inverse of the decoder's byte layout.

Used by the simulator to synthesise a sensor and by tests and benchmarks to make streams with known
content. ``RotatingSensor`` yields the packets of a sensor spinning at a steady rate.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from shared.velodyne.packet import (
    BLOCK_FLAG,
    BLOCKS_PER_PACKET,
    CHANNELS_PER_BLOCK,
    PACKET_DTYPE,
    ReturnModeByte,
)
from shared.velodyne.tables import LaserModel


def encode_packet(
    block_azimuth: np.ndarray,
    distance: np.ndarray,
    reflectivity: np.ndarray,
    timestamp_us: int,
    return_mode: int,
    product_id: int,
) -> bytes:
    """One 1206-byte packet. ``block_azimuth`` (12,) in 0.01°; ``distance`` (12, 32) in resolution units."""
    packet = np.zeros(1, PACKET_DTYPE)[0]
    blocks = packet["blocks"]
    blocks["flag"] = BLOCK_FLAG
    blocks["azimuth"] = np.asarray(block_azimuth) % 36000
    blocks["channels"]["distance"] = distance
    blocks["channels"]["reflectivity"] = reflectivity
    packet["timestamp_us"] = timestamp_us % 3_600_000_000
    packet["return_mode"] = return_mode
    packet["product_id"] = product_id
    return packet.tobytes()


# distance (m) for (packet index, block azimuths in degrees (12,), channel) -> (12, 32) metres
RangeFunction = Callable[[int, np.ndarray], np.ndarray]


@dataclass
class RotatingSensor:
    """A sensor turning at ``rpm`` whose every laser sees ``range_m(...)`` metres (0 = no return)."""

    model: LaserModel
    rpm: float = 600.0
    return_mode: int = ReturnModeByte.STRONGEST
    start_azimuth_deg: float = 0.0

    @property
    def dual(self) -> bool:
        return self.return_mode == ReturnModeByte.DUAL

    @property
    def packet_period_s(self) -> float:
        return self.model.packet_period_s / (2 if self.dual else 1)

    @property
    def packets_per_revolution(self) -> float:
        return 60.0 / self.rpm / self.packet_period_s

    def block_azimuths_deg(self, index: int) -> np.ndarray:
        """(12,) azimuth of each block of packet ``index``."""
        deg_per_s = self.rpm * 6.0
        columns = np.arange(BLOCKS_PER_PACKET) // 2 if self.dual else np.arange(BLOCKS_PER_PACKET)
        t = index * self.packet_period_s + columns * self.model.block_period_s
        return (self.start_azimuth_deg + deg_per_s * t) % 360.0

    def packets(
        self,
        range_m: RangeFunction,
        start_time_s: float,
        count: int,
        strongest_range_m: RangeFunction | None = None,
    ) -> Iterator[tuple[float, bytes]]:
        """(first firing time, payload) of ``count`` packets. In dual mode even blocks carry ``range_m``
        (last return) and odd blocks ``strongest_range_m`` (default: the same echo)."""
        res = self.model.distance_resolution_m
        reflect = np.full((BLOCKS_PER_PACKET, CHANNELS_PER_BLOCK), 40, np.uint8)
        for i in range(count):
            az = self.block_azimuths_deg(i)
            metres = np.asarray(range_m(i, az), np.float64)
            if self.dual and strongest_range_m is not None:
                metres = metres.copy()
                metres[1::2] = np.asarray(strongest_range_m(i, az), np.float64)[1::2]
            units = np.clip(np.rint(metres / res), 0, 65535).astype(np.uint16)
            t = start_time_s + i * self.packet_period_s
            timestamp_us = round((t % 3600.0) * 1e6)
            azimuth_units = np.rint(az * 100).astype(np.int64) % 36000
            yield (
                t,
                encode_packet(
                    azimuth_units, units, reflect, timestamp_us, self.return_mode, self.model.product_id
                ),
            )
