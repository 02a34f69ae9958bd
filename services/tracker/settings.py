"""The tracker service's settings: the paper's λ, μ, σ per class, the track lifecycle, and a switch to
the paper's filter alone; they become the core's ``TrackerSettingsCore`` (``core()``), whose values are
the defaults here."""

from __future__ import annotations

import dataclasses
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveInt
from pydantic_settings import SettingsConfigDict

from services.tracker.core import DEFAULT_NOISE, NoiseSettings, TrackerSettingsCore
from shared.service import ServiceSettings

_CORE = TrackerSettingsCore()


class ClassNoise(BaseModel):
    """The paper's filter noise for one class of road user (per 0.1 s revolution)."""

    model_config = ConfigDict(extra="forbid")

    lam_m: float = Field(ge=0, description="λ: position uncertainty added per revolution (m)")
    mu_mps: float = Field(ge=0, description="μ: velocity uncertainty added per revolution (m/s)")
    sigma_m: float = Field(gt=0, description="σ: the detector's position accuracy (m)")


def _noise(kind: str) -> ClassNoise:
    return ClassNoise(**dataclasses.asdict(DEFAULT_NOISE[kind]))


class FilterNoise(BaseModel):
    # defaults as instances, not factories: a setting for one field of one class keeps the rest
    model_config = ConfigDict(extra="forbid")

    pedestrian: ClassNoise = _noise("pedestrian")
    cyclist: ClassNoise = _noise("cyclist")
    car: ClassNoise = _noise("car")
    unknown: ClassNoise = _noise("unknown")


class ClassSpeeds(BaseModel):
    model_config = ConfigDict(extra="forbid")

    pedestrian: float = Field(default=_CORE.initial_velocity_sd_mps["pedestrian"], gt=0)
    cyclist: float = Field(default=_CORE.initial_velocity_sd_mps["cyclist"], gt=0)
    car: float = Field(default=_CORE.initial_velocity_sd_mps["car"], gt=0)
    unknown: float = Field(default=_CORE.initial_velocity_sd_mps["unknown"], gt=0)


class TrackerSettings(ServiceSettings):
    """tracker: the Kalman multi-target tracker that fuses detections into site-frame tracks."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_TRACKER__")

    sensors: list[str] = Field(default=["*"], description='sensor ids whose detections are fused ("*" = all)')
    noise: FilterNoise = Field(default=FilterNoise(), description="the paper's λ, μ, σ per class")
    confirm_hits: int = Field(
        default=_CORE.confirm_hits, ge=1, description="hits within confirm_window_s that confirm a track"
    )
    confirm_window_s: float = Field(default=_CORE.confirm_window_s, gt=0)
    confirm_hits_by_class: dict[Literal["pedestrian", "cyclist", "car", "unknown"], PositiveInt] = Field(
        default={},
        description="confirm_hits for these classes instead (a detector's precision differs by class)",
    )
    coast_after_s: float = Field(
        default=_CORE.coast_after_s, gt=0, description="a confirmed track unseen this long is coasting"
    )
    max_coast_s: float = Field(
        default=_CORE.max_coast_s, gt=0, description="a track unseen this long is deleted"
    )
    recall_s: float = Field(
        default=_CORE.recall_s,
        ge=0,
        description="a confirmed track deleted this long ago gives its id back to a track confirmed where "
        "it was or was going (an object hidden for longer than max_coast_s); 0: never (a sensor that moves)",
    )
    paper_filter: bool = Field(
        default=False,
        description="the paper's constant-velocity filter alone: no heading constraint, no manoeuvre gain",
    )
    initial_velocity_sd_mps: ClassSpeeds = Field(
        default=ClassSpeeds(),
        description="a new track's velocity spread per class: its second detection must fall in the gate "
        "this opens, so it caps the speed at which anything can be confirmed",
    )
    course_heading_min_speed_mps: float = Field(
        default=_CORE.course_heading_min_speed_mps,
        gt=0,
        description="a box's published yaw is the track's course above this speed, else its detection's "
        "(.inf: always the detection's, for a sensor that moves)",
    )

    def core(self) -> TrackerSettingsCore:
        noise = {kind: NoiseSettings(**getattr(self.noise, kind).model_dump()) for kind in DEFAULT_NOISE}
        core = dataclasses.replace(
            _CORE,
            noise=noise,
            confirm_hits=self.confirm_hits,
            confirm_window_s=self.confirm_window_s,
            confirm_hits_by_class={str(k): v for k, v in self.confirm_hits_by_class.items()},
            coast_after_s=self.coast_after_s,
            max_coast_s=self.max_coast_s,
            recall_s=self.recall_s,
            initial_velocity_sd_mps=self.initial_velocity_sd_mps.model_dump(),
            course_heading_min_speed_mps=self.course_heading_min_speed_mps,
        )
        return core.paper_filter() if self.paper_filter else core
