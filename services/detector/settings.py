from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared.service import ServiceSettings


class DetectorSettings(ServiceSettings):
    """detector: dynamic objects out of each LiDAR revolution."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_DETECTOR__")

    sensors: list[str] = Field(
        default=["*"], description='sensor ids whose clouds this instance processes ("*" = all)'
    )
    max_targets: int = Field(default=32, ge=1, description="the paper's n: the nearest ones are kept")
    learn_s: float = Field(
        default=3.0, gt=0, description="seconds of clouds that teach the static background"
    )
    absorb_after_s: float = Field(
        default=30.0, gt=0, description="an object still this long joins the background"
    )
    min_points: int = Field(default=3, ge=1, description="fewest points that make an object")
    model_dir: Path | None = Field(
        default=None, description="where the learned background is saved and reloaded"
    )
    max_sensors: int = Field(
        default=16,
        ge=1,
        description="most sensors one instance keeps a background for; clouds of more are refused",
    )
    save_every_s: float = Field(default=60.0, gt=0, description="how often a learned background is saved")
    use_tracks: bool = Field(
        default=True,
        description="take the tracker's established tracks as priors (cars seen end-on, neighbours split)",
    )
    tracks_max_hz: float = Field(
        default=20.0,
        gt=0,
        description="fused track lists taken as priors at most this often (they are predicted to each "
        "revolution): the tracker publishes one per detection list of any sensor, and every detector "
        "decoding every one of them grew as the square of the sensors",
    )
