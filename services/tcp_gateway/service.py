"""Bus adapter of the gateway: tracks, transforms and shared poses in (TCP server: its own issue)."""

from __future__ import annotations

from collections.abc import Sequence

from services.tcp_gateway.settings import TcpGatewaySettings
from shared.schemas import FrameTransform, SharedPose, TrackList
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed

NAME = "tcp_gateway"


def setup(ctx: ServiceContext[TcpGatewaySettings]) -> dict[str, Handler]:
    topics = ctx.bus.topics
    tracks = ctx.bus.subscribe(topics.tracks(), ctx.inbox, depth=4)
    transforms = ctx.bus.subscribe(topics.headset_transform("*"), ctx.inbox, depth=16)
    shared = ctx.bus.subscribe(topics.group_pose("*", "*"), ctx.inbox, depth=256)
    return {
        tracks: typed(ctx, TrackList, "track_lists_received"),
        transforms: typed(ctx, FrameTransform, "transforms_received"),
        shared: typed(ctx, SharedPose, "shared_poses_received"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, TcpGatewaySettings, setup, argv)
