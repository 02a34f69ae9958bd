"""Bus adapter of the paths learner: track lists in, the site's path set out every few seconds.

The set is published whether or not it changed (a hazards stage that starts later has it within
``publish_every_s``); it is learned again only when a track has finished since.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

from services.paths.core import PathLearner, load_site_lanes, load_traces, save_traces
from services.paths.settings import PathsSettings
from shared.bus import RawSample
from shared.files import inside
from shared.schemas import PathSet, TrackList
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed
from shared.service.timings import Timings

NAME = "paths"
STATE_FILE = "paths.npz"


def setup(ctx: ServiceContext[PathsSettings]) -> dict[str, Handler]:
    settings = ctx.settings
    learner = PathLearner(settings.core())
    given = load_site_lanes(settings.site_paths_file) if settings.site_paths_file is not None else []
    state = inside(settings.state_dir, STATE_FILE) if settings.state_dir is not None else None
    if state is not None:
        settings.state_dir.mkdir(parents=True, exist_ok=True)  # type: ignore[union-attr]
        if state.is_file():
            ctx.board.count("traces_loaded", load_traces(learner, state))
    publisher = ctx.bus.publisher(ctx.bus.topics.paths(), PathSet, priority="background")
    learn_ms = Timings()
    current: list[PathSet] = []
    lock = threading.Lock()  # the status thread reads what the loop changes

    def on_tracks(tracks: TrackList, sample: RawSample) -> None:
        with lock:
            before = sum(learner.learned.values())
            learner.on_tracks(tracks)
            ctx.board.count("tracks_finished", sum(learner.learned.values()) - before)

    def publish() -> None:
        with lock:
            if learner.changed or not current:
                started = time.perf_counter()
                current[:] = [learner.paths(time.time(), given)]
                learn_ms.add((time.perf_counter() - started) * 1e3)
            paths = current[0].model_copy(update={"stamp_s": time.time()})
        publisher.put(paths)
        ctx.board.count("path_sets_published")

    def save() -> None:
        if state is not None:
            with lock:
                save_traces(learner, state)

    def status() -> dict[str, object]:
        with lock:
            found = current[0] if current else None
            return {
                "paths": {
                    group: sum(p.group == group for p in found.paths)
                    for group in ("vehicle", "cyclist", "pedestrian")
                }
                if found is not None
                else {},
                "traces": {group: len(kept) for group, kept in learner.traces.items()},
                "open_tracks": len(learner.open),
                "learn_ms": learn_ms.summary(),
            }

    ctx.board.add_state_provider(status)
    ctx.every(settings.publish_every_s, publish)
    ctx.every(settings.save_every_s, save)
    ctx.on_shutdown(save)
    name = ctx.bus.subscribe(ctx.bus.topics.tracks(), ctx.inbox, depth=64, accepts=TrackList)
    return {name: typed(ctx, TrackList, "track_lists_received", on_tracks)}


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, PathsSettings, setup, argv)
