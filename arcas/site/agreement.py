"""``python -m arcas.site.agreement [--site-file F] [--duration 30] --json``: how well two registered
sensors agree on one road user, live. Starts ``arcas up --site-file`` (default: the simulated two-sensor
corner), then pairs each sensor's pedestrian detections with the other's nearest in time (≤ 60 ms apart,
≤ 1 m apart; each detection at its own time, the mean firing time of its points), moves one by the
pedestrian track's velocity over the time between them, and reports the distances (p50, p90) and, for
each pair, how many confirmed pedestrian tracks lie within 1 m of it (one walker seen by both sensors
must be one track).

``--offline SCENE --seed N``: the same pairing without processes, each sensor's revolutions through the
detector in this process with the scene's true poses, and each detection also against the truth."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from arcas.loopback import free_port
from arcas.paths import REPO_ROOT


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m arcas.site.agreement", description=__doc__)
    parser.add_argument("--site-file", type=Path, default=REPO_ROOT / "config" / "sites" / "two_sensors.yaml")
    parser.add_argument("--duration", type=float, default=30.0, help="seconds measured, after a 25 s start")
    parser.add_argument("--offline", metavar="SCENE", help="in this process, on a simulated scene's sensors")
    parser.add_argument("--seed", type=int, default=2, help="with --offline: the trial")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.offline:
        result = offline(args.offline, args.seed, args.duration)
        print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
        return 0
    from arcas.site.sitefile import load
    from shared.bus import BusSettings, Inbox, open_bus
    from shared.schemas import DetectionList, TrackList, decode
    from shared.topics import Topics

    site = load(args.site_file)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    state = Path(os.environ.get("TMPDIR", "/tmp")) / f"arcas-agreement-{os.getpid()}"
    launcher = subprocess.Popen(
        [
            *(sys.executable, "-m", "arcas", "up", "--site-file", str(args.site_file), "--listen", endpoint),
            *("--state-dir", str(state), "--gateway-port", str(free_port()), "--no-foxglove", "--no-web"),
            *("--view", "lines"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    detections: dict[str, list[tuple[float, np.ndarray]]] = {s.id: [] for s in site.sensors}  # pedestrians
    tracks: list[tuple[float, list[tuple[str, str, np.ndarray, np.ndarray]]]] = []
    try:
        topics = Topics(site.site)
        inbox = Inbox()
        with open_bus(BusSettings(site=site.site, connect=[endpoint])) as bus:
            bus.subscribe(topics.detections("*"), inbox, name="detections", depth=256)
            bus.subscribe(topics.tracks(), inbox, name="tracks", depth=256)
            start = time.monotonic()
            while time.monotonic() - start < 25.0 + args.duration:
                sample = inbox.get(0.1)
                if sample is None or time.monotonic() - start < 25.0:
                    continue
                if sample.subscription == "detections":
                    d = decode(sample.payload, DetectionList)
                    for x in d.detections:
                        if x.object_class == "pedestrian":
                            seen = (d.stamp_s + x.time_offset_s, np.array(x.box.center_m[:2]))
                            detections.setdefault(d.sensor_id, []).append(seen)
                else:
                    t = decode(sample.payload, TrackList)
                    rows = [
                        (
                            str(x.object_class),
                            str(x.state),
                            np.array(x.position_m[:2]),
                            np.array(x.velocity_mps[:2]),
                        )
                        for x in t.tracks
                    ]
                    tracks.append((t.stamp_s, rows))
    finally:
        os.killpg(launcher.pid, signal.SIGINT)
        try:
            launcher.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(launcher.pid, signal.SIGKILL)
    result = measure(detections, tracks)
    print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
    return 0


def offline(scene_name: str, seed: int, duration_s: float) -> dict[str, object]:
    from evaluation.perception import Perception
    from services.detector.core import Detector
    from services.lidar_ingest.pipeline import SensorPipeline, scan_to_cloud
    from shared.velodyne import MODELS
    from simulator.bus_sink import sensor_pose
    from simulator.lidar import SimulatedLidar
    from simulator.motion import agents_of
    from simulator.scene import load_scene

    scene = load_scene(scene_name)
    trajectories = agents_of(scene, seed)
    walker = next(t for t in trajectories if t.agent.kind == "pedestrian")
    detections: dict[str, list[tuple[float, np.ndarray]]] = {}
    errors: dict[str, list[float]] = {}
    for spec in scene.sensors:
        model = MODELS[spec.model]
        lidar = SimulatedLidar(scene, spec, trajectories, seed, epoch_s=0.0)
        pipeline = SensorPipeline(spec.id, model, lambda reason, detail: None)
        perception = Perception(Detector())
        pose = sensor_pose(spec)
        seen, off = detections.setdefault(spec.id, []), errors.setdefault(spec.id, [])
        for chunk in lidar.stream(0.0, duration_s):
            for payload, stamp in zip(chunk.payloads, chunk.times_s, strict=True):
                for scan in pipeline.feed(payload, float(stamp)).scans:
                    found, _ = perception(scan_to_cloud(scan, spec.id, model, pose))
                    for d in found.detections:
                        when = found.stamp_s + d.time_offset_s
                        centre = walker.state(np.array([when]), scene.ground)[0][0][:2]
                        error = np.array(d.box.center_m[:2]) - centre
                        if d.object_class == "pedestrian" and np.linalg.norm(error) < 1.0:
                            seen.append((when, error))  # against the truth: motion needs no compensating
                            off.append(float(np.linalg.norm(error)))
    no_motion = [("pedestrian", "confirmed", np.zeros(2), np.zeros(2))]
    result = measure(detections, [(0.0, no_motion)])
    result.pop("pairs_on_one_track")
    result.pop("pairs_on_two_tracks_or_more")
    for sensor, values in errors.items():
        result[f"{sensor}_detections"] = len(values)
        result[f"{sensor}_error_p50_m"] = round(float(np.median(values)), 4) if values else None
    return result


def measure(
    detections: dict[str, list[tuple[float, np.ndarray]]],
    tracks: list[tuple[float, list[tuple[str, str, np.ndarray, np.ndarray]]]],
) -> dict[str, object]:
    first, second = list(detections)[:2]
    times = np.array([t for t, _ in detections[first]])
    track_stamps = np.array([s for s, _ in tracks])
    gaps: list[float] = []
    around: list[int] = []  # confirmed pedestrian tracks within 1 m of each pair
    for when, centre in detections[second]:
        if not len(times) or not len(track_stamps):
            break
        near = np.flatnonzero(np.abs(times - when) <= 0.06)
        if not len(near):
            continue
        k = int(near[np.argmin([np.linalg.norm(detections[first][j][1] - centre) for j in near])])
        other_when, other = detections[first][k]
        if np.linalg.norm(centre - other) > 1.0:
            continue
        walkers = [r for r in tracks[int(np.argmin(np.abs(track_stamps - when)))][1] if r[0] == "pedestrian"]
        velocity = min(walkers, key=lambda r: float(np.linalg.norm(r[2] - centre)))[3] if walkers else 0.0
        gaps.append(float(np.linalg.norm(centre - other - velocity * (when - other_when))))
        around.append(sum(1 for r in walkers if r[1] == "confirmed" and np.linalg.norm(r[2] - centre) < 1.0))
    return {
        "sensors": [first, second],
        "pairs": len(gaps),
        "agreement_p50_m": round(float(np.percentile(gaps, 50)), 4) if gaps else None,
        "agreement_p90_m": round(float(np.percentile(gaps, 90)), 4) if gaps else None,
        "pairs_on_one_track": sum(1 for n in around if n == 1),
        "pairs_on_two_tracks_or_more": sum(1 for n in around if n > 1),
    }


if __name__ == "__main__":
    raise SystemExit(main())
