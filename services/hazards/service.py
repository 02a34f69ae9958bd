"""Bus adapter of the hazards stage: tracks, poses, transforms and shared poses in, hazards out.

One ``SiteHazards`` per track update on ``arcas/<site>/hazards`` (what gateways read: one message
whatever the number of headsets), and, for each headset some subscriber listens to (Zenoh's matching
status), its ``HazardList`` on ``arcas/<site>/headsets/<id>/hazards``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from services.hazards import futures, risk
from services.hazards.core import HazardStage
from services.hazards.settings import HazardsSettings
from shared.bus import RawSample
from shared.schemas import (
    FrameTransform,
    GroupCommand,
    HazardList,
    HeadsetPose,
    PathSet,
    SharedPose,
    SiteHazards,
    TrackList,
    hazard_list,
)
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed
from shared.service.timings import Timings

NAME = "hazards"


def setup(ctx: ServiceContext[HazardsSettings]) -> dict[str, Handler]:
    topics = ctx.bus.topics
    settings = ctx.settings
    stage = HazardStage(settings.core())
    risk.warm_up()
    futures.warm_up()
    site_out = ctx.bus.publisher(topics.hazards(), SiteHazards, priority="interactive_high", express=True)
    per_headset = ctx.bus.publishers(topics.headset_hazards, HazardList, priority="interactive_high")
    latency_ms = Timings()  # track list on the bus -> its hazards published
    update_ms = Timings()
    before_update_ms = Timings()  # bus arrival -> the update starts: decoding and the lock
    publish_ms = Timings()
    last_tracks_s = [0.0]
    # Track lists are handled on the Zenoh thread that delivers them (no hop to the service loop, which
    # handles everything else): the stage is shared under this lock.
    lock = threading.Lock()

    def publish(hazards: SiteHazards | None) -> None:
        if hazards is None:
            return
        site_out.put(hazards)
        ctx.board.count("idle_updates_published" if hazards.idle else "updates_published")
        if not settings.per_headset_topics:
            return
        for headset_id in hazards.headset_ids:
            if headset_id not in per_headset and len(per_headset) >= settings.max_headsets:
                ctx.board.count("per_headset_topics_full")
                continue
            publisher = per_headset.get((headset_id,))
            if publisher.has_subscribers():  # built only for someone who listens
                publisher.put(hazard_list(hazards, headset_id))
                ctx.board.count("headset_lists_published")

    def on_tracks(tracks: TrackList, sample: RawSample) -> None:
        with lock:
            started = time.perf_counter()
            now = time.time()
            before_update_ms.add((now - sample.received_s) * 1e3)
            last_tracks_s[0] = now
            hazards = stage.update(tracks, now)
            updated = time.perf_counter()
            update_ms.add((updated - started) * 1e3)
            publish(hazards)
            publish_ms.add((time.perf_counter() - updated) * 1e3)
        if hazards is not None:
            latency_ms.add((time.time() - sample.received_s) * 1e3)

    def idle() -> None:
        with lock:
            now = time.time()
            if now - last_tracks_s[0] > settings.idle_after_s:
                publish(stage.update(None, now, idle=True))

    def locked(fn: Callable[[Any], None]) -> Callable[[Any, RawSample], None]:
        def call(message: Any, sample: RawSample) -> None:
            with lock:
                fn(message)

        return call

    def state() -> dict[str, object]:
        with lock:  # the status thread reads what the Zenoh thread and the loop change
            headsets = len(stage.wearers)
            calibrated = sum(w.site_to_headset is not None for w in stage.wearers.values())
            counters = dict(stage.counters)
        return {
            "headsets": headsets,
            "headsets_calibrated": calibrated,
            "bus_to_published_ms": latency_ms.summary(),
            "update_ms": update_ms.summary(),
            "before_update_ms": before_update_ms.summary(),
            "publish_ms": publish_ms.summary(),
            "core": counters,
        }

    ctx.board.add_state_provider(state)
    ctx.every(1.0 / settings.idle_hz, idle)
    ctx.direct(topics.tracks(), TrackList, "track_lists_received", on_tracks)
    # 40 of each headset's 72 poses a second are plenty for its place and its velocity over 0.2 s; the
    # others are skipped before they are copied or decoded (7,200 a second with 100 headsets).
    poses = ctx.bus.subscribe(
        topics.headset_pose("*"),
        ctx.inbox,
        depth=1024,
        accepts=HeadsetPose,
        min_interval_s=settings.pose_interval_s,
    )
    transforms = ctx.bus.subscribe(topics.headset_transform("*"), ctx.inbox, depth=64, accepts=FrameTransform)
    group_transforms = ctx.bus.subscribe(
        topics.group_transform("*", "*"), ctx.inbox, depth=64, accepts=FrameTransform
    )
    commands = ctx.bus.subscribe(topics.group_command("*", "*"), ctx.inbox, depth=64, accepts=GroupCommand)
    shared = ctx.bus.subscribe(topics.group_pose("*", "*"), ctx.inbox, depth=512, accepts=SharedPose)
    paths = ctx.bus.subscribe(topics.paths(), ctx.inbox, depth=2, accepts=PathSet)
    return {
        paths: typed(ctx, PathSet, "path_sets_received", locked(stage.on_paths)),
        poses: typed(ctx, HeadsetPose, "poses_received", locked(stage.on_pose)),
        transforms: typed(ctx, FrameTransform, "transforms_received", locked(stage.on_transform)),
        group_transforms: typed(
            ctx, FrameTransform, "group_transforms_received", locked(stage.on_group_transform)
        ),
        commands: typed(ctx, GroupCommand, "group_commands_received", locked(stage.on_group_command)),
        shared: typed(ctx, SharedPose, "shared_poses_received", locked(stage.on_shared_pose)),
    }


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, HazardsSettings, setup, argv)
