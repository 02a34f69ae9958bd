"""The paths service's settings: how tracks become paths, and where they are kept."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.paths.core import PathLearnerSettings
from shared.service import ServiceSettings

_CORE = PathLearnerSettings()


class PathsSettings(ServiceSettings):
    """paths: the site's motion paths, learned from confirmed tracks (and given in a site file)."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_PATHS__")

    min_tracks: int = Field(default=_CORE.min_tracks, ge=1, description="tracks that make a path")
    max_traces: int = Field(default=_CORE.max_traces, ge=1, description="finished tracks kept per group")
    end_after_s: float = Field(default=_CORE.end_after_s, gt=0, description="a track unseen this long ended")
    publish_every_s: float = Field(
        default=5.0,
        gt=0,
        description="the path set is published this often (and learned again if it changed)",
    )
    state_dir: Path | None = Field(
        default=None, description="where the finished tracks are kept across restarts (paths.npz)"
    )
    site_paths_file: Path | None = Field(
        default=None,
        description="YAML of lanes given by hand (lanes: [{group, centre_m, width_m, speed_mps}]), "
        "published beside the learned paths",
    )
    save_every_s: float = Field(default=60.0, gt=0)

    def core(self) -> PathLearnerSettings:
        return PathLearnerSettings(
            min_tracks=self.min_tracks, max_traces=self.max_traces, end_after_s=self.end_after_s
        )
