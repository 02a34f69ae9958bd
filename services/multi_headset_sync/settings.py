from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class MultiHeadsetSyncSettings(ServiceSettings):
    """multi_headset_sync: a shared world frame for a group of headsets."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_MULTI_HEADSET_SYNC__")

    groups: dict[str, list[str]] = Field(
        default_factory=dict,
        description="group id -> headset ids, the first is the primary (headsets may also join at runtime)",
    )
    anchor_motion_s: float = Field(
        default=10.0, gt=0, description="seconds the headsets move together after the reference point"
    )
    max_rmse_m: float = Field(default=0.10, gt=0, description="a group fit with a larger residual is refused")
