"""Bus adapter of the tracker: detection lists in, track lists out (the filter lands with its issue)."""

from __future__ import annotations

from collections.abc import Sequence

from services.tracker.settings import TrackerSettings
from shared.schemas import DetectionList
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed

NAME = "tracker"


def setup(ctx: ServiceContext[TrackerSettings]) -> dict[str, Handler]:
    name = ctx.bus.subscribe(ctx.bus.topics.detections("*"), ctx.inbox, depth=8)
    return {name: typed(ctx, DetectionList, "detections_received")}


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, TrackerSettings, setup, argv)
