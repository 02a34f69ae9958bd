"""Bus adapter of the tracker: detection lists in, the fused track list out after every update."""

from __future__ import annotations

import time
from collections.abc import Sequence

from services.tracker.core import Tracker
from services.tracker.settings import TrackerSettings
from shared.bus import RawSample
from shared.schemas import DetectionList, TrackList
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed
from shared.service.timings import Timings

NAME = "tracker"


def setup(ctx: ServiceContext[TrackerSettings]) -> dict[str, Handler]:
    tracker = Tracker(ctx.settings.core())
    publisher = ctx.bus.publisher(
        ctx.bus.topics.tracks(), TrackList, priority="interactive_high", express=True
    )
    timings_ms = Timings()

    def on_detections(detections: DetectionList, sample: RawSample) -> None:
        started = time.perf_counter()
        # the message's fields straight from the track arrays (the same bytes as encoding the objects)
        fields = tracker.track_list_fields(tracker.apply(detections), [detections.sensor_id])
        timings_ms.add((time.perf_counter() - started) * 1e3)
        publisher.put_fields(fields)
        ctx.board.count("track_lists_published")

    def state() -> dict[str, object]:
        return {
            "tracks": len(tracker.tracks),
            "confirmed": sum(tracker.state_of(track) != "tentative" for track in tracker.tracks),
            "update_ms": timings_ms.summary(),
        }

    handlers: dict[str, Handler] = {}
    for sensor in ctx.settings.sensors:
        name = ctx.bus.subscribe(ctx.bus.topics.detections(sensor), ctx.inbox, depth=8, accepts=DetectionList)
        handlers[name] = typed(ctx, DetectionList, "detections_received", on_detections)
    ctx.board.add_state_provider(state)
    return handlers


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, TrackerSettings, setup, argv)
