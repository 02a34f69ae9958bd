from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class CalibrationSettings(ServiceSettings):
    """calibration: automatic LiDAR-to-headset alignment from the wearer's walk."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_CALIBRATION__")
