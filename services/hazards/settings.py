from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.hazards.core import HazardConfig
from services.hazards.risk import CueSettings
from shared.service import ServiceSettings


class HazardsSettings(ServiceSettings):
    """hazards: risk, TTC and cue of every target for every calibrated headset, on the bus."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_HAZARDS__")

    max_data_age_s: float = Field(
        default=0.4,
        gt=0,
        description="LiDAR data older than this is not predicted forward: the hazards say stale instead",
    )
    arrow_ttc_s: float | None = Field(
        default=4.0,
        description="also point at out-of-view hazards beyond 3 m with a TTC under this (null: off)",
    )
    idle_hz: float = Field(
        default=20.0, gt=0, le=100, description="rate of hazards while no track list comes (teammates, stale)"
    )
    idle_after_s: float = Field(default=0.15, gt=0, description="no track list for this long: the idle rate")
    pose_interval_s: float = Field(
        default=0.025,
        ge=0,
        description="a headset's poses closer together than this are skipped (0: take all)",
    )
    pose_stale_s: float = Field(
        default=1.0, gt=0, description="a headset without a pose this recent has no rows"
    )
    max_headsets: int = Field(
        default=1024, ge=1, description="headsets remembered (least recently heard go first)"
    )
    per_headset_topics: bool = Field(
        default=True,
        description="also publish headsets/<id>/hazards (HazardList) for each headset someone subscribes to",
    )

    use_paths: bool = Field(
        default=True,
        description="predict LiDAR targets along the site's paths too (the paths service's), not only "
        "straight on",
    )

    sustain_hits: int = Field(
        default=2,
        ge=1,
        description="a LiDAR target's risk level is reported once it came in this many track updates within "
        "sustain_window_s (1: each update's as it comes)",
    )
    sustain_window_s: float = Field(default=0.3, gt=0)

    def core(self) -> HazardConfig:
        return HazardConfig(
            use_paths=self.use_paths,
            sustain_hits=self.sustain_hits,
            sustain_window_s=self.sustain_window_s,
            cue=CueSettings(arrow_ttc_s=self.arrow_ttc_s),
            max_data_age_s=self.max_data_age_s,
            pose_stale_s=self.pose_stale_s,
            max_headsets=self.max_headsets,
        )
