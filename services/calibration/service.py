"""Bus adapter of calibration: tracks, headset poses and commands in, site -> headset transforms out."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

from services.calibration.core import CalibrationConfig, CalibrationCore
from services.calibration.settings import CalibrationSettings
from services.calibration.store import TransformStore
from shared.bus import RawSample
from shared.schemas import CalibrationCommand, FrameTransform, HeadsetPose, TrackList
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed
from shared.service.timings import Timings

NAME = "calibration"


def core_from(settings: CalibrationSettings) -> CalibrationCore:
    config = CalibrationConfig(
        auto_start=settings.auto_start,
        mode=settings.mode,
        min_walk_s=settings.min_walk_s,
        max_rmse_m=settings.max_rmse_m,
        max_uncertainty_m=settings.max_uncertainty_m,
        drift_threshold_m=settings.drift_threshold_m,
        limits=dataclasses.replace(CalibrationConfig().limits, min_path_m=settings.min_path_m),
        max_headsets=settings.max_headsets,
        max_track_age_s=settings.max_track_age_s,
    )
    store = TransformStore(settings.state_dir) if settings.state_dir is not None else None
    return CalibrationCore(config, store)


def setup(ctx: ServiceContext[CalibrationSettings]) -> dict[str, Handler]:
    topics = ctx.bus.topics
    core = core_from(ctx.settings)
    transforms = ctx.bus.publishers(topics.headset_transform, FrameTransform, priority="interactive_high")
    timings_ms = Timings()

    def publish(messages: list[FrameTransform]) -> None:
        for message in messages:
            transforms.put((message.headset_id,), message)
            ctx.board.count("transforms_published")

    def on_pose(pose: HeadsetPose, sample: RawSample) -> None:
        publish(core.on_pose(pose))

    def on_tracks(tracks: TrackList, sample: RawSample) -> None:
        started = time.perf_counter()
        publish(core.on_tracks(tracks))
        timings_ms.add((time.perf_counter() - started) * 1e3)

    def on_command(command: CalibrationCommand, sample: RawSample) -> None:
        publish(core.on_command(command))

    def state() -> dict[str, object]:
        return {
            "headsets": {
                hid: {
                    "status": st.status,
                    "progress": round(st.progress, 2),
                    "failure_reason": st.failure_reason,
                }
                | (
                    {"rmse_m": round(st.quality.rmse_m, 4), "ego_track_id": st.quality.ego_track_id}
                    if st.quality
                    else {}
                )
                for hid, st in core.headsets.items()
            },
            "core": dict(core.counters),
            "track_update_ms": timings_ms.summary(),
        }

    ctx.every(ctx.settings.republish_every_s, lambda: publish(core.snapshot(time.time())))
    ctx.board.add_state_provider(state)
    tracks = ctx.bus.subscribe(topics.tracks(), ctx.inbox, depth=8, accepts=TrackList)
    poses = ctx.bus.subscribe(topics.headset_pose("*"), ctx.inbox, depth=512, accepts=HeadsetPose)
    commands = ctx.bus.subscribe(topics.headset_command("*"), ctx.inbox, depth=16, accepts=CalibrationCommand)
    return {
        tracks: typed(ctx, TrackList, "track_lists_received", on_tracks),
        poses: typed(ctx, HeadsetPose, "poses_received", on_pose),
        commands: typed(ctx, CalibrationCommand, "commands_received", on_command),
    }


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, CalibrationSettings, setup, argv)
