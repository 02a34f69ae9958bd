"""Bus adapter of lidar_ingest. The sources and decoder land with the lidar_ingest issue; until then the
service is alive and answers status with no source attached."""

from __future__ import annotations

from collections.abc import Sequence

from services.lidar_ingest.settings import LidarIngestSettings
from shared.service import Handler, ServiceContext, main_for

NAME = "lidar_ingest"


def setup(ctx: ServiceContext[LidarIngestSettings]) -> dict[str, Handler]:
    ctx.board.set_state(source="none", sensor_id=ctx.settings.sensor_id)
    return {}


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, LidarIngestSettings, setup, argv)
