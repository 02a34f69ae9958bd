"""Bus adapter of multi_headset_sync: headset poses and transforms in, shared poses out."""

from __future__ import annotations

from collections.abc import Sequence

from services.multi_headset_sync.settings import MultiHeadsetSyncSettings
from shared.schemas import FrameTransform, HeadsetPose
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed

NAME = "multi_headset_sync"


def setup(ctx: ServiceContext[MultiHeadsetSyncSettings]) -> dict[str, Handler]:
    topics = ctx.bus.topics
    poses = ctx.bus.subscribe(topics.headset_pose("*"), ctx.inbox, depth=256)
    transforms = ctx.bus.subscribe(topics.headset_transform("*"), ctx.inbox, depth=16)
    return {
        poses: typed(ctx, HeadsetPose, "poses_received"),
        transforms: typed(ctx, FrameTransform, "transforms_received"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, MultiHeadsetSyncSettings, setup, argv)
