"""Bus adapter of calibration: tracks and headset poses in, transforms out (solver: its own issue)."""

from __future__ import annotations

from collections.abc import Sequence

from services.calibration.settings import CalibrationSettings
from shared.schemas import HeadsetPose, TrackList
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed

NAME = "calibration"


def setup(ctx: ServiceContext[CalibrationSettings]) -> dict[str, Handler]:
    topics = ctx.bus.topics
    tracks = ctx.bus.subscribe(topics.tracks(), ctx.inbox, depth=8)
    poses = ctx.bus.subscribe(topics.headset_pose("*"), ctx.inbox, depth=256)
    return {
        tracks: typed(ctx, TrackList, "track_lists_received"),
        poses: typed(ctx, HeadsetPose, "poses_received"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, CalibrationSettings, setup, argv)
