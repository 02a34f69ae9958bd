"""``arcas bench hazards --headsets 20 --targets 40``: the hazards stage's update with the site's paths
against the same update without them (straight lines and arcs alone), in one run.

The site: a crossroads of two-way streets, its paths learned by the paths service's core from
synthetic noisy tracks (straight on and turning, cars, cyclists, walkers on the pavements); targets
placed on those paths at their speeds, headsets walking the pavements, all calibrated. Interleaved
rounds of both stages over the same inputs; p50/p90 of ``HazardStage.update``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import numpy as np

from services.hazards.core import HazardStage
from services.paths.core import PathLearner, Trace, resample
from shared.schemas import Box, FrameTransform, PathSet, Track, TrackList, TransformQuality
from shared.schemas.perception import ObjectClass

SPEEDS = {"vehicle": 10.0, "cyclist": 5.0, "pedestrian": 1.3}
CLASSES: dict[str, ObjectClass] = {"vehicle": "car", "cyclist": "cyclist", "pedestrian": "pedestrian"}


def crossroads(rng: np.random.Generator) -> PathSet:
    """Paths learned from 12 tracks along each way through a crossroads (lanes ±1.75 m, pavements at ±9 m)."""
    ways: list[tuple[str, np.ndarray]] = []
    for angle in (0.0, 90.0, 180.0, 270.0):
        c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
        rot = np.array([[c, -s], [s, c]])
        ways.append(("vehicle", np.array([[-60.0, -1.75], [60.0, -1.75]]) @ rot.T))  # straight on
        turn = np.array([[-60.0, -1.75], [-8.0, -1.75], [-1.75, -8.0], [-1.75, -60.0]])  # a right turn
        ways.append(("vehicle", turn @ rot.T))
        ways.append(("cyclist", np.array([[-60.0, -4.0], [60.0, -4.0]]) @ rot.T))
        ways.append(("pedestrian", np.array([[-40.0, -9.0], [40.0, -9.0]]) @ rot.T))
    learner = PathLearner()
    for group, line in ways:
        points = resample(line, 0.5)
        for _ in range(12):
            noisy = points + rng.normal(0.0, 0.15, points.shape)
            learner.add(Trace(group, noisy, np.full(len(points), SPEEDS[group])))  # type: ignore[arg-type]
    return learner.paths()


def placed(paths: PathSet, count: int, rng: np.random.Generator) -> list[Track]:
    tracks = []
    for k in range(count):
        path = paths.paths[k % len(paths.paths)]
        i = int(rng.integers(0, len(path.centre_m) - 1))
        d = path.centre_m[i + 1] - path.centre_m[i]
        d = d / max(float(np.hypot(*d)), 1e-9)
        p = path.centre_m[i] + rng.normal(0.0, 0.3, 2)
        v = d * path.speed_mps[i]
        tracks.append(
            Track(
                track_id=k, state="confirmed", object_class=CLASSES[path.group], class_confidence=0.9,
                position_m=(*p, 0.8), velocity_mps=(*v, 0.0), covariance=np.eye(6) * 0.05,
                box=Box(center_m=(*p, 0.8), size_m=(4.5, 1.8, 1.5), yaw_rad=float(np.arctan2(v[1], v[0]))),
                age_s=2.0, hits=10, misses=0,
            )
        )  # fmt: skip
    return tracks


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench hazards", description=__doc__)
    parser.add_argument("--headsets", type=int, default=20)
    parser.add_argument("--targets", type=int, default=40)
    parser.add_argument("--updates", type=int, default=2000, help="updates per stage (after 50 of warm-up)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(1)
    paths = crossroads(rng)
    tracks = placed(paths, args.targets, rng)
    quality = TransformQuality(rmse_m=0.05, samples=100, path_length_m=10, mode="4dof")
    stages = {"paths": HazardStage(), "straight": HazardStage()}
    for name, stage in stages.items():
        for h in range(args.headsets):
            stage.on_transform(
                FrameTransform(stamp_s=0.0, frame_id=f"h{h}", headset_id=f"h{h}", source_frame="site",
                               status="calibrated", quality=quality)
            )  # fmt: skip
        if name == "paths":
            stage.on_paths(paths)
    walkers = rng.uniform(-35.0, 35.0, args.headsets)
    times: dict[str, list[float]] = {name: [] for name in stages}
    for rep in range(args.updates + 50):
        t = 1000.0 + rep * 0.1
        update = TrackList(stamp_s=t, frame_id="site", tracks=tracks)
        for name in ("paths", "straight") if rep % 2 else ("straight", "paths"):  # interleaved
            stage = stages[name]
            for h in range(args.headsets):
                x = (walkers[h] + 1.2 * rep * 0.1 + 35.0) % 70.0 - 35.0
                stage.place(f"h{h}", t, (x, -9.0, 1.6), (1.2, 0.0, 0.0), 0.0)
            started = time.perf_counter()
            stage.update(update, t)
            if rep >= 50:
                times[name].append((time.perf_counter() - started) * 1e3)
    result: dict[str, object] = {
        "headsets": args.headsets,
        "targets": args.targets,
        "paths": len(paths.paths),
        "p50_ms": round(float(np.percentile(times["paths"], 50)), 3),
        "p90_ms": round(float(np.percentile(times["paths"], 90)), 3),
        "straight_p50_ms": round(float(np.percentile(times["straight"], 50)), 3),
        "straight_p90_ms": round(float(np.percentile(times["straight"], 90)), 3),
    }
    result["ratio_p50"] = round(float(result["p50_ms"]) / float(result["straight_p50_ms"]), 2)  # type: ignore[arg-type]
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"hazards update, {args.headsets} headsets × {args.targets} targets, {result['paths']} paths: "
            f"p50 {result['p50_ms']} ms, p90 {result['p90_ms']} ms; without the paths p50 "
            f"{result['straight_p50_ms']} ms, p90 {result['straight_p90_ms']} ms (×{result['ratio_p50']})"
        )
    return 0
