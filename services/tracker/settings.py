from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class TrackerSettings(ServiceSettings):
    """tracker: the Kalman multi-target tracker that fuses detections into site-frame tracks."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_TRACKER__")
