"""What each wearer is warned about: the hazards stage's output, before any headset protocol.

Everything is in each headset's own SLAM frame, right-handed with z up (the bus convention); the
gateway converts to the client's convention and predicts positions to its send time.

- ``SiteHazards`` (``arcas/<site>/hazards``): one message per track update with every headset's rows
  as columns (one structured array of items, ``counts`` items per headset, in ``headset_ids``
  order). This is what the gateway reads: one decode per update whatever the number of headsets.
- ``HazardList`` (``arcas/<site>/headsets/<id>/hazards``): one headset's items as the protocol's
  ``hazards`` frame carries them, one object per item, for recordings, views and evaluations.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, model_validator

from shared.schemas.arrays import Array
from shared.schemas.base import Id, Message, WireLimits
from shared.schemas.geometry import Quat, Vec3
from shared.schemas.perception import ObjectClass

Risk = Literal["low", "medium", "high"]
Cue = Literal["none", "box", "arrow"]
TargetSource = Literal["lidar", "teammate"]
RISKS: tuple[Risk, ...] = ("low", "medium", "high")
CUES: tuple[Cue, ...] = ("none", "box", "arrow")

# One hazard item of SiteHazards. NaN where the protocol sends nil (ttc_s; ttc_other_s and eip).
HAZARD_ITEM_DTYPE = np.dtype(
    [
        ("target", "<i4"),  # row of SiteHazards.targets: id, source, class
        *((name, "<f8") for name in ("x", "y", "z", "vx", "vy", "vz", "length", "width", "height")),
        ("yaw", "<f8"),  # of the box's length axis about z, in the headset frame
        ("distance_m", "<f8"),
        ("bearing_deg", "<f8"),
        ("ttc_s", "<f8"),
        ("ttc_other_s", "<f8"),
        ("eip_x", "<f8"),
        ("eip_y", "<f8"),
        ("eip_z", "<f8"),
        ("closest_dist_m", "<f8"),
        ("closest_t_s", "<f8"),
        ("risk", "u1"),  # index into RISKS
        ("cue", "u1"),  # index into CUES
        ("side_right", "u1"),  # arrow on the right (arrows only)
        ("vertical_up", "u1"),  # arrow pointing up (arrows only)
    ]
)


class HazardTarget(BaseModel):
    model_config = ConfigDict(extra="forbid")

    id: StrictInt | Id = Field(description="track id for LiDAR targets, headset id for teammates")
    source: TargetSource
    object_class: ObjectClass


class SiteHazards(Message):
    """Every headset's hazards of one track update. ``stamp_s`` is the time the items are predicted to;
    ``frame_id`` is ``"site"`` (each headset's rows are in that headset's frame)."""

    msg_type = "headset.SiteHazards"
    schema_version = 1
    # 1,024 headsets × 64 items (about 140 bytes each) and 4,096 targets
    wire_limits = WireLimits(max_bytes=12 * 1024 * 1024, max_containers=8_192)

    track_stamp_s: float = Field(
        description="stamp of the track list the LiDAR items come from (0: none yet)"
    )
    data_age_s: float | None = Field(description="stamp_s - track_stamp_s; None before any track list")
    stale: bool = Field(description="no LiDAR data young enough to predict from: no LiDAR items")
    idle: bool = Field(default=False, description="sent again without a new track list (teammates, stale)")
    headset_ids: list[Id]
    counts: Array(np.int32, (None,))  # type: ignore[valid-type]
    targets: list[HazardTarget]
    items: Array(HAZARD_ITEM_DTYPE, (None,))  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _rows_add_up(self) -> SiteHazards:
        """What a gateway indexes with is checked here, so a forged list is refused, not a crash."""
        counts, items = self.counts, self.items
        if len(counts) != len(self.headset_ids):
            raise ValueError(f"{len(counts)} counts for {len(self.headset_ids)} headsets")
        if len(counts) and (counts.min() < 0 or int(counts.sum()) != len(items)):
            raise ValueError(f"counts add up to {int(counts.sum())}, not to the {len(items)} items")
        if len(items) and not (items["target"].min() >= 0 and items["target"].max() < len(self.targets)):
            raise ValueError(f"an item's target is not one of the {len(self.targets)} targets")
        if len(items) and (items["risk"].max() >= len(RISKS) or items["cue"].max() >= len(CUES)):
            raise ValueError("an item's risk or cue is out of range")
        return self


class HazardItem(BaseModel):
    """One item of the protocol's ``hazards`` frame (docs/protocol.md), right-handed, z up."""

    model_config = ConfigDict(extra="forbid")

    id: StrictInt | Id
    source: TargetSource
    object_class: ObjectClass = Field(description="the protocol's 'class'")
    p: Vec3
    v: Vec3
    size: Vec3
    q: Quat
    distance_m: float
    bearing_deg: float
    ttc_s: float | None
    ttc_other_s: float | None
    eip: Vec3 | None
    closest_dist_m: float
    closest_t_s: float
    risk: Risk
    cue: Cue
    side: Literal["left", "right"] | None
    vertical: Literal["up", "down"] | None


class HazardList(Message):
    """One headset's hazards of one track update; ``frame_id`` is the headset id, ``stamp_s`` the time
    the items are predicted to."""

    msg_type = "headset.HazardList"
    schema_version = 1
    wire_limits = WireLimits(max_bytes=1024 * 1024, max_containers=16_384)

    headset_id: Id
    track_stamp_s: float
    data_age_s: float | None
    stale: bool
    items: list[HazardItem]


def headset_rows(hazards: SiteHazards, headset_id: str) -> np.ndarray:
    """The items of one headset (empty if it has no rows in this update)."""
    try:
        h = hazards.headset_ids.index(headset_id)
    except ValueError:
        return hazards.items[:0]
    start = int(np.sum(hazards.counts[:h]))
    return hazards.items[start : start + int(hazards.counts[h])]


def hazard_list(hazards: SiteHazards, headset_id: str) -> HazardList:
    """One headset's rows of ``hazards`` as a ``HazardList`` (what its per-headset key carries)."""
    rows = headset_rows(hazards, headset_id)
    items = []
    for r in rows.tolist():  # tuples, in HAZARD_ITEM_DTYPE order
        (target, x, y, z, vx, vy, vz, length, width, height, yaw, dist, bearing, ttc, ttc_o) = r[:15]
        (ex, ey, ez, closest, closest_t, risk, cue, right, up) = r[15:]
        who = hazards.targets[target]
        arrow = CUES[cue] == "arrow"
        items.append(
            HazardItem(
                id=who.id,
                source=who.source,
                object_class=who.object_class,
                p=(x, y, z),
                v=(vx, vy, vz),
                size=(length, width, height),
                q=(0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))),
                distance_m=dist,
                bearing_deg=bearing,
                ttc_s=None if np.isnan(ttc) else ttc,
                ttc_other_s=None if np.isnan(ttc_o) else ttc_o,
                eip=None if np.isnan(ttc_o) else (ex, ey, ez),
                closest_dist_m=closest,
                closest_t_s=closest_t,
                risk=RISKS[risk],
                cue=CUES[cue],
                side=("right" if right else "left") if arrow else None,
                vertical=("up" if up else "down") if arrow else None,
            )
        )
    return HazardList(
        stamp_s=hazards.stamp_s,
        frame_id=headset_id,
        headset_id=headset_id,
        track_stamp_s=hazards.track_stamp_s,
        data_age_s=hazards.data_age_s,
        stale=hazards.stale,
        items=items,
    )
