"""Laser tables of the supported Velodyne models, from their user manuals.

Angles in degrees. ``azimuth_offset_deg`` is added to the block azimuth (the manual's "azimuth offset";
ROS calibration files store its negative as ``rot_correction``). ``vertical_offset_m`` is the laser's
height above the sensor origin (VLP-16 manual, table 9-1; z += offset). Firing times follow the
manuals' timing tables: VLP-16 fires 16 lasers 2.304 µs apart, twice per block (55.296 µs per
sequence); VLP-32C fires laser pairs 2.304 µs apart, once per block; HDL-32E fires 32 lasers
1.152 µs apart, once per 46.08 µs block.

The vertical offsets follow one physical law: each beam leaves the sensor at a horizontal distance R
from the rotation axis, so its height at the axis is −R·tan(elevation). The VLP-16 manual tabulates it
(R ≈ 41.9 mm, ±11.2 mm at ±15°); for VLP-32C and HDL-32E we use the same law with the R values
``velodyne-decoder`` 3.1 applies (42.4 mm and 28.95 mm, measured against its output on the captures in
shared/testdata, to 0.01 mm).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.velodyne.packet import BLOCKS_PER_PACKET, CHANNELS_PER_BLOCK

VLP32C_BEAM_RADIUS_M = 0.0424
HDL32E_BEAM_RADIUS_M = 0.028953


def beam_origin_offsets(elevation_deg: tuple[float, ...], radius_m: float) -> tuple[float, ...]:
    return tuple(float(-radius_m * np.tan(np.deg2rad(e))) for e in elevation_deg)


ModelName = str


@dataclass(frozen=True)
class LaserModel:
    name: ModelName
    product_id: int
    elevation_deg: tuple[float, ...]
    azimuth_offset_deg: tuple[float, ...]
    vertical_offset_m: tuple[float, ...]
    distance_resolution_m: float
    firing_sequences_per_block: int  # 2 for VLP-16 (16 lasers fired twice per block), else 1
    firing_step_s: float
    lasers_per_step: int  # lasers fired together (VLP-32C fires pairs)
    sequence_period_s: float
    max_range_m: float
    # derived tables, one entry per channel of a block (32)
    channel_laser: np.ndarray = field(init=False, repr=False, compare=False)
    channel_sequence: np.ndarray = field(init=False, repr=False, compare=False)
    ring_of_laser: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = self.num_lasers
        assert len(self.azimuth_offset_deg) == n and len(self.vertical_offset_m) == n
        channels = np.arange(CHANNELS_PER_BLOCK)
        object.__setattr__(self, "channel_laser", channels % n)
        object.__setattr__(self, "channel_sequence", channels // n)
        rings = np.empty(n, np.uint8)
        rings[np.argsort(self.elevation_deg, kind="stable")] = np.arange(n, dtype=np.uint8)
        object.__setattr__(self, "ring_of_laser", rings)

    @property
    def num_lasers(self) -> int:
        return len(self.elevation_deg)

    @property
    def block_period_s(self) -> float:
        """Time between consecutive blocks in single-return mode."""
        return self.sequence_period_s * self.firing_sequences_per_block

    @property
    def packet_period_s(self) -> float:
        """Time one single-return packet spans (dual-return packets span half of it)."""
        return self.block_period_s * BLOCKS_PER_PACKET

    def firing_offsets_s(self, dual: bool) -> np.ndarray:
        """(12, 32) firing time of each block/channel after the packet's first firing.

        In dual-return mode blocks come in pairs (last, strongest) that share one firing.
        """
        blocks = np.arange(BLOCKS_PER_PACKET)[:, None]
        column = blocks // 2 if dual else blocks
        laser = self.channel_laser[None, :]
        sequence = self.channel_sequence[None, :]
        step = laser // self.lasers_per_step
        return (
            column * self.block_period_s + sequence * self.sequence_period_s + step * self.firing_step_s
        ).astype(np.float64)


# fmt: off
VLP16 = LaserModel(
    name="VLP-16",
    product_id=0x22,
    elevation_deg=(-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15),
    azimuth_offset_deg=(0.0,) * 16,
    vertical_offset_m=tuple(v / 1000 for v in (
        11.2, -0.7, 9.7, -2.2, 8.1, -3.7, 6.6, -5.1, 5.1, -6.6, 3.7, -8.1, 2.2, -9.7, 0.7, -11.2)),
    distance_resolution_m=0.002,
    firing_sequences_per_block=2,
    firing_step_s=2.304e-6,
    lasers_per_step=1,
    sequence_period_s=55.296e-6,
    max_range_m=100.0,
)

VLP32C_ELEVATION_DEG = (
    -25.0, -1.0, -1.667, -15.639, -11.31, 0.0, -0.667, -8.843, -7.254, 0.333, -0.333, -6.148, -5.333, 1.333,
    0.667, -4.0, -4.667, 1.667, 1.0, -3.667, -3.333, 3.333, 2.333, -2.667, -3.0, 7.0, 4.667, -2.333, -2.0,
    15.0, 10.333, -1.333,
)
VLP32C = LaserModel(
    name="VLP-32C",
    product_id=0x28,
    elevation_deg=VLP32C_ELEVATION_DEG,
    azimuth_offset_deg=(
        1.4, -4.2, 1.4, -1.4, 1.4, -1.4, 4.2, -1.4, 1.4, -4.2, 1.4, -1.4, 4.2, -1.4, 4.2, -1.4,
        1.4, -4.2, 1.4, -4.2, 4.2, -1.4, 1.4, -1.4, 1.4, -1.4, 1.4, -4.2, 4.2, -1.4, 1.4, -1.4,
    ),
    vertical_offset_m=beam_origin_offsets(VLP32C_ELEVATION_DEG, VLP32C_BEAM_RADIUS_M),
    distance_resolution_m=0.004,
    firing_sequences_per_block=1,
    firing_step_s=2.304e-6,
    lasers_per_step=2,
    sequence_period_s=55.296e-6,
    max_range_m=200.0,
)

HDL32E_ELEVATION_DEG = (
    -30.67, -9.33, -29.33, -8.0, -28.0, -6.67, -26.67, -5.33, -25.33, -4.0, -24.0, -2.67, -22.67, -1.33,
    -21.33, 0.0, -20.0, 1.33, -18.67, 2.67, -17.33, 4.0, -16.0, 5.33, -14.67, 6.67, -13.33, 8.0, -12.0,
    9.33, -10.67, 10.67,
)
HDL32E = LaserModel(
    name="HDL-32E",
    product_id=0x21,
    elevation_deg=HDL32E_ELEVATION_DEG,
    azimuth_offset_deg=(0.0,) * 32,
    vertical_offset_m=beam_origin_offsets(HDL32E_ELEVATION_DEG, HDL32E_BEAM_RADIUS_M),
    distance_resolution_m=0.002,
    firing_sequences_per_block=1,
    firing_step_s=1.152e-6,
    lasers_per_step=1,
    sequence_period_s=46.08e-6,
    max_range_m=100.0,
)
# fmt: on

MODELS: dict[ModelName, LaserModel] = {m.name: m for m in (VLP16, VLP32C, HDL32E)}
PRODUCT_IDS: dict[int, LaserModel] = {m.product_id: m for m in MODELS.values()}


def model_for_product(product_id: int) -> LaserModel | None:
    return PRODUCT_IDS.get(product_id)
