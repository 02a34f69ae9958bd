from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.tracker.core import TrackerSettingsCore
from shared.service import ServiceSettings


class TrackerSettings(ServiceSettings):
    """tracker: the Kalman multi-target tracker that fuses detections into site-frame tracks."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_TRACKER__")

    sensors: list[str] = Field(default=["*"], description='sensor ids whose detections are fused ("*" = all)')
    max_coast_s: float = Field(
        default=TrackerSettingsCore.max_coast_s, gt=0, description="a track unseen this long is deleted"
    )
