from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.calibration.core import CalibrationConfig
from shared.service import ServiceSettings


class CalibrationSettings(ServiceSettings):
    """calibration: automatic LiDAR-to-headset alignment from the wearer's walk."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_CALIBRATION__")

    mode: Literal["auto", "6dof", "4dof"] = Field(
        default="auto",
        description="4dof (yaw + translation) for gravity-aligned frames; auto picks by height spread",
    )
    auto_start: bool = Field(
        default=True, description="start collecting when an uncalibrated headset appears"
    )
    min_walk_s: float = Field(default=8.0, gt=0, description="seconds of walk before a solve is tried")
    min_path_m: float = Field(default=4.0, gt=0, description="metres of walk before a solve is tried")
    max_rmse_m: float = Field(
        default=CalibrationConfig().max_rmse_m,
        gt=0,
        description="a fit with a larger residual (over its inliers) is refused",
    )
    max_uncertainty_m: float = Field(
        default=CalibrationConfig().max_uncertainty_m,
        gt=0,
        description="a transform with a larger reported uncertainty places no hazard (the headset collects)",
    )
    drift_threshold_m: float = Field(
        default=0.35, gt=0, description="residual that flags drift and recalibrates"
    )
    state_dir: Path | None = Field(
        default=None, description="where transforms are kept per (headset, SLAM session) across restarts"
    )
    max_track_age_s: float = Field(
        default=1.0,
        gt=0,
        description="track lists further than this from the newest headset pose are ignored",
    )
    max_headsets: int = Field(default=64, ge=1, description="headsets followed at once")
    republish_every_s: float = Field(
        default=1.0, gt=0, description="how often every headset's state is republished"
    )
