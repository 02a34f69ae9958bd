"""Bus adapter of the detector: clouds in, detection lists out (the detection core lands with its issue)."""

from __future__ import annotations

from collections.abc import Sequence

from services.detector.settings import DetectorSettings
from shared.schemas import PointCloud
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed

NAME = "detector"


def setup(ctx: ServiceContext[DetectorSettings]) -> dict[str, Handler]:
    handlers: dict[str, Handler] = {}
    for sensor in ctx.settings.sensors:
        name = ctx.bus.subscribe(ctx.bus.topics.lidar_cloud(sensor), ctx.inbox, depth=2)
        handlers[name] = typed(ctx, PointCloud, "clouds_received")
    return handlers


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, DetectorSettings, setup, argv)
