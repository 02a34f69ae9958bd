"""Bus adapter of the detector: clouds in, one detection list per revolution out."""

from __future__ import annotations

import time
from collections.abc import Sequence

from services.detector.background import BackgroundSettings
from services.detector.core import Detector, DetectorSettingsCore, warm_up
from services.detector.priors import NO_PRIORS, revolution_priors
from services.detector.settings import DetectorSettings
from shared.bus import RawSample, TypedPublisher
from shared.schemas import DetectionList, PointCloud, TrackList
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed
from shared.service.timings import Timings
from shared.topics import id_from_key

NAME = "detector"


def core_settings(settings: DetectorSettings) -> DetectorSettingsCore:
    return DetectorSettingsCore(
        max_targets=settings.max_targets,
        min_points=settings.min_points,
        background=BackgroundSettings(learn_s=settings.learn_s, absorb_after_s=settings.absorb_after_s),
    )


def setup(ctx: ServiceContext[DetectorSettings]) -> dict[str, Handler]:
    detector = Detector(core_settings(ctx.settings), ctx.settings.model_dir)
    warm_up()
    timings_ms = Timings()
    publishers: dict[str, TypedPublisher] = {}
    latest_tracks: list[TrackList] = []  # the newest track list, fed back as priors
    saved: set[str] = set()  # sensors whose learned background is on disk (a restart reloads it)

    def on_tracks(tracks: TrackList, sample: RawSample) -> None:
        latest_tracks[:] = [tracks]

    def admitted(cloud: PointCloud, sample: RawSample) -> bool:
        if cloud.sensor_id != id_from_key(sample.key, "lidar"):
            ctx.board.reject("sensor_id_mismatch", f"{sample.key} carries sensor {cloud.sensor_id!r}")
            return False
        if cloud.sensor_id not in detector.sensors and len(detector.sensors) >= ctx.settings.max_sensors:
            ctx.board.reject(
                "too_many_sensors", f"{cloud.sensor_id}: {ctx.settings.max_sensors} kept already"
            )
            return False
        return True

    def on_cloud(cloud: PointCloud, sample: RawSample) -> None:
        if not admitted(cloud, sample):
            return
        started = time.perf_counter()
        priors = revolution_priors(latest_tracks[0], cloud) if latest_tracks else NO_PRIORS
        detections = detector.detect(cloud, priors)
        timings_ms.add((time.perf_counter() - started) * 1e3)
        pub = publishers.get(cloud.sensor_id)
        if pub is None:
            pub = publishers[cloud.sensor_id] = ctx.bus.publisher(
                ctx.bus.topics.detections(cloud.sensor_id), DetectionList, priority="data_high", express=True
            )
        pub.put(detections)
        if cloud.sensor_id not in saved and detector.sensors[cloud.sensor_id].background.learned:
            saved.add(cloud.sensor_id)
            detector.save()  # as soon as it is learned: a restarted detector need not learn it again
        ctx.board.count("detections", len(detections.detections))
        ctx.board.count("dropped_targets", detections.dropped)

    def state() -> dict[str, object]:
        return {
            "background": {sid: st.background.state for sid, st in detector.sensors.items()},
            "processing_ms": timings_ms.summary(),
        }

    handlers: dict[str, Handler] = {}
    for sensor in ctx.settings.sensors:
        name = ctx.bus.subscribe(ctx.bus.topics.lidar_cloud(sensor), ctx.inbox, depth=2, accepts=PointCloud)
        handlers[name] = typed(ctx, PointCloud, "clouds_received", on_cloud)
    if ctx.settings.use_tracks:
        name = ctx.bus.subscribe(
            ctx.bus.topics.tracks(),
            ctx.inbox,
            depth=2,
            accepts=TrackList,
            min_interval_s=1.0 / ctx.settings.tracks_max_hz,
        )
        handlers[name] = typed(ctx, TrackList, "tracks_received", on_tracks)
    ctx.board.add_state_provider(state)
    ctx.every(ctx.settings.save_every_s, detector.save)
    ctx.on_shutdown(detector.save)
    return handlers


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, DetectorSettings, setup, argv)
