"""Bus adapter of multi_headset_sync: poses, LiDAR transforms and group commands in, shared poses out."""

from __future__ import annotations

from collections.abc import Sequence

from services.multi_headset_sync.core import MultiHeadsetCore, Output, SyncConfig
from services.multi_headset_sync.settings import MultiHeadsetSyncSettings
from shared.bus import RawSample
from shared.schemas import FrameTransform, GroupCommand, HeadsetPose, SharedPose
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed

NAME = "multi_headset_sync"


def setup(ctx: ServiceContext[MultiHeadsetSyncSettings]) -> dict[str, Handler]:
    topics = ctx.bus.topics
    core = MultiHeadsetCore(
        SyncConfig(
            groups={g: tuple(members) for g, members in ctx.settings.groups.items()},
            anchor_motion_s=ctx.settings.anchor_motion_s,
            max_rmse_m=ctx.settings.max_rmse_m,
        )
    )
    poses_out = ctx.bus.publishers(topics.group_pose, SharedPose, priority="interactive_high", express=True)
    transforms_out = ctx.bus.publishers(topics.group_transform, FrameTransform, priority="interactive_high")

    def publish(messages: Output) -> None:
        for message in messages:
            if isinstance(message, SharedPose):
                poses_out.put((message.group_id, message.headset_id), message)
                ctx.board.count("shared_poses_published")
            else:
                assert message.group_id is not None
                transforms_out.put((message.group_id, message.headset_id), message)
                ctx.board.count("group_transforms_published")

    def on_pose(pose: HeadsetPose, sample: RawSample) -> None:
        publish(core.on_pose(pose))

    def on_transform(transform: FrameTransform, sample: RawSample) -> None:
        publish(core.on_transform(transform))

    def on_command(command: GroupCommand, sample: RawSample) -> None:
        publish(core.on_command(command))

    def state() -> dict[str, object]:
        return {
            "groups": {
                g.group_id: {
                    "frame": g.frame,
                    "primary": g.primary,
                    "members": {m.headset_id: core.to_group(g, m)[1] for m in g.members.values()},
                }
                for g in core.groups.values()
            },
            "core": dict(core.counters),
        }

    ctx.board.add_state_provider(state)
    poses = ctx.bus.subscribe(topics.headset_pose("*"), ctx.inbox, depth=512, accepts=HeadsetPose)
    transforms = ctx.bus.subscribe(topics.headset_transform("*"), ctx.inbox, depth=32, accepts=FrameTransform)
    commands = ctx.bus.subscribe(topics.group_command("*", "*"), ctx.inbox, depth=32, accepts=GroupCommand)
    return {
        poses: typed(ctx, HeadsetPose, "poses_received", on_pose),
        transforms: typed(ctx, FrameTransform, "transforms_received", on_transform),
        commands: typed(ctx, GroupCommand, "commands_received", on_command),
    }


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, MultiHeadsetSyncSettings, setup, argv)
