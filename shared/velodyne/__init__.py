"""Velodyne data-packet layout and laser tables, shared by the decoder (lidar_ingest) and the simulator."""

from shared.velodyne.packet import (
    BLOCK_FLAG,
    BLOCKS_PER_PACKET,
    CHANNELS_PER_BLOCK,
    DATA_PACKET_BYTES,
    PACKET_DTYPE,
    POSITION_PACKET_BYTES,
    RETURN_MODE_BYTES,
    ReturnModeByte,
)
from shared.velodyne.tables import MODELS, PRODUCT_IDS, LaserModel, model_for_product

__all__ = [
    "BLOCKS_PER_PACKET",
    "BLOCK_FLAG",
    "CHANNELS_PER_BLOCK",
    "DATA_PACKET_BYTES",
    "MODELS",
    "PACKET_DTYPE",
    "POSITION_PACKET_BYTES",
    "PRODUCT_IDS",
    "RETURN_MODE_BYTES",
    "LaserModel",
    "ReturnModeByte",
    "model_for_product",
]
