from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class DetectorSettings(ServiceSettings):
    """detector: dynamic objects out of each LiDAR revolution."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_DETECTOR__")

    sensors: list[str] = Field(
        default=["*"], description='sensor ids whose clouds this instance processes ("*" = all)'
    )
