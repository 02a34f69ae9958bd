from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class LidarIngestSettings(ServiceSettings):
    """lidar_ingest: Velodyne packets from UDP or a capture, decoded into one cloud per revolution."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_LIDAR_INGEST__")

    sensor_id: str = Field(default="vlp16", description="id of the sensor in topic keys and frames")
