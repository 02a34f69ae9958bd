from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class MultiHeadsetSyncSettings(ServiceSettings):
    """multi_headset_sync: a shared world frame for a group of headsets."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_MULTI_HEADSET_SYNC__")
