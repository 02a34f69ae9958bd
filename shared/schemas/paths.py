"""The motion paths a site knows: where its vehicles, cyclists and pedestrians go, as centre-lines.

Published by the ``paths`` service (learned from confirmed tracks, or given by hand in a site file)
on ``arcas/<site>/paths``; the hazards stage predicts a target along the paths it can be on. Site
frame, horizontal plane. Each path is sampled along its centre-line every ``spacing`` metres or so;
``width_m`` is the lateral spread (σ) of the tracks about it at each sample, ``speed_mps`` their
median speed there, and ``tracks`` how many tracks passed each sample: where two paths share their
start, the counts say how traffic divides between the branches.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.schemas.arrays import Array
from shared.schemas.base import Message, WireLimits

PathGroup = Literal["vehicle", "cyclist", "pedestrian"]
PATH_GROUPS: tuple[PathGroup, ...] = ("vehicle", "cyclist", "pedestrian")
# A track's class -> the paths it can follow (an unknown object follows none: the straight-line guess)
GROUP_OF_CLASS: dict[str, PathGroup] = {"car": "vehicle", "cyclist": "cyclist", "pedestrian": "pedestrian"}
MAX_PATH_POINTS = 2048


class SitePath(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)

    path_id: int = Field(ge=0)
    group: PathGroup
    source: Literal["learned", "site_file"] = "learned"
    centre_m: Array(np.float64, (None, 2))  # type: ignore[valid-type]
    width_m: Array(np.float64, (None,))  # type: ignore[valid-type]
    speed_mps: Array(np.float64, (None,))  # type: ignore[valid-type]
    tracks: Array(np.int32, (None,))  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _consistent(self) -> SitePath:
        n = len(self.centre_m)
        if not 2 <= n <= MAX_PATH_POINTS:
            raise ValueError(f"a path has 2 to {MAX_PATH_POINTS} centre-line points, got {n}")
        for name in ("width_m", "speed_mps", "tracks"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} values for {n} centre-line points")
        values = (self.centre_m, self.width_m, self.speed_mps)
        if not all(np.isfinite(v).all() for v in values):
            raise ValueError("a path's centre-line, widths and speeds must be finite")
        if (self.width_m <= 0).any() or (self.speed_mps < 0).any() or (self.tracks < 0).any():
            raise ValueError("widths must be positive, speeds and track counts not negative")
        return self


class PathSet(Message):
    """Every path of the site, replacing the previous set. ``frame_id`` is ``"site"``."""

    msg_type = "paths.PathSet"
    schema_version = 1
    wire_limits = WireLimits(max_bytes=4 * 1024 * 1024, max_containers=4_096)

    paths: list[SitePath] = Field(max_length=512)
    tracks_learned: dict[PathGroup, int] = Field(
        default_factory=dict, description="finished tracks the learned paths come from, per group"
    )
