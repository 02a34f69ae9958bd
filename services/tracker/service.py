"""Bus adapter of the tracker: detection lists in, the fused track list out after every update."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence

import numpy as np

from services.tracker.core import Tracker, TrackerSettingsCore
from services.tracker.settings import TrackerSettings
from shared.bus import RawSample
from shared.schemas import DetectionList, TrackList
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed

NAME = "tracker"


def setup(ctx: ServiceContext[TrackerSettings]) -> dict[str, Handler]:
    tracker = Tracker(TrackerSettingsCore(max_coast_s=ctx.settings.max_coast_s))
    publisher = ctx.bus.publisher(
        ctx.bus.topics.tracks(), TrackList, priority="interactive_high", express=True
    )
    timings_ms: deque[float] = deque(maxlen=1000)

    def on_detections(detections: DetectionList, sample: RawSample) -> None:
        started = time.perf_counter()
        tracks = tracker.update(detections)
        timings_ms.append((time.perf_counter() - started) * 1e3)
        publisher.put(tracks)
        ctx.board.count("track_lists_published")

    def state() -> dict[str, object]:
        t = np.asarray(timings_ms)
        return {
            "tracks": len(tracker.tracks),
            "confirmed": sum(tracker.state_of(t) != "tentative" for t in tracker.tracks),
            "update_ms": {
                "p50": round(float(np.percentile(t, 50)), 3),
                "p90": round(float(np.percentile(t, 90)), 3),
            }
            if len(t)
            else None,
        }

    handlers: dict[str, Handler] = {}
    for sensor in ctx.settings.sensors:
        name = ctx.bus.subscribe(ctx.bus.topics.detections(sensor), ctx.inbox, depth=8)
        handlers[name] = typed(ctx, DetectionList, "detections_received", on_detections)
    ctx.board.add_state_provider(state)
    return handlers


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, TrackerSettings, setup, argv)
