"""Detector time per revolution: a VLP-16 cloud (about 28,800 points) with 12 moving objects.

Ours: background subtraction on the range image, ground removal, clustering of what is left, boxes.
Baseline, in the same run on the same clouds: the naive chain that clusters every non-ground point
(no background model), with the same clustering and box code.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import numpy as np

from services.detector.boxes import fit_box
from services.detector.clustering import cluster
from services.detector.core import Detector, rotation
from services.lidar_ingest.pipeline import SensorPipeline, scan_to_cloud
from shared.schemas import PointCloud
from shared.velodyne import MODELS
from simulator.bus_sink import sensor_pose
from simulator.lidar import SimulatedLidar
from simulator.motion import trial
from simulator.scene import Scene


def twelve_movers() -> Scene:
    agents = []
    for k in range(12):
        angle = 2 * np.pi * k / 12
        radius = 6 + 3 * k  # 6 to 39 m from the sensor
        kind = "car" if k % 3 == 0 else "pedestrian"
        start = [radius * np.cos(angle), radius * np.sin(angle)]
        end = [start[0] - 8 * np.sin(angle), start[1] + 8 * np.cos(angle)]
        agents.append(
            {
                "id": f"a{k}",
                "kind": kind,
                "path_m": [start, end],
                "speed_mps": {"mean": 6.0 if kind == "car" else 1.3},
            }
        )
    return Scene.model_validate(
        {
            "name": "twelve_movers",
            "sensors": [{"position_m": [0, 0, 2.0]}],
            "agents": agents,
            # tall walls all round, so every beam returns: a full 28,800-point revolution
            "static": [
                {"center_m": [0, 45, 15], "size_m": [92, 1, 30]},
                {"center_m": [0, -45, 15], "size_m": [92, 1, 30]},
                {"center_m": [45, 0, 15], "size_m": [1, 92, 30]},
                {"center_m": [-45, 0, 15], "size_m": [1, 92, 30]},
            ],
        }
    )


def clouds(seconds: float) -> list[PointCloud]:
    scene = twelve_movers()
    spec = scene.sensors[0]
    lidar = SimulatedLidar(scene, spec, trial(scene, 1), seed=1)
    pipeline = SensorPipeline(spec.id, MODELS[spec.model], lambda reason, detail: None)
    out = []
    for chunk in lidar.stream(0.0, seconds):
        for payload, stamp in zip(chunk.payloads, chunk.times_s, strict=True):
            for scan in pipeline.feed(payload, float(stamp)).scans:
                if scan.complete:
                    out.append(scan_to_cloud(scan, spec.id, MODELS[spec.model], sensor_pose(spec)))
    return out


def naive(detector: Detector, cloud: PointCloud) -> int:
    state = detector.sensors[cloud.sensor_id]
    pts = cloud.points
    xyz = np.column_stack([pts["x"], pts["y"], pts["z"]]).astype(np.float64) @ rotation(cloud.sensor_pose).T
    xyz += np.asarray(cloud.sensor_pose.position_m)
    above = xyz[state.ground.above_ground(xyz)]
    labels = cluster(above[:, :2], np.linalg.norm(above[:, :2], axis=1))
    for label in range(labels.max() + 1 if len(labels) else 0):
        fit_box(above[labels == label], 0.0, np.zeros(2))
    return int(labels.max() + 1) if len(labels) else 0


def run(seconds: float = 8.0) -> dict[str, object]:
    frames = clouds(seconds)
    detector = Detector()
    learning = [c for c in frames if c.stamp_s < detector.settings.background.learn_s + 0.2]
    measured = frames[len(learning) :]
    for cloud in learning:
        detector.detect(cloud)
    ours, base = [], []
    for cloud in measured:  # alternate, so machine noise falls on both alike
        started = time.perf_counter()
        detector.detect(cloud)
        ours.append((time.perf_counter() - started) * 1e3)
        started = time.perf_counter()
        naive(detector, cloud)
        base.append((time.perf_counter() - started) * 1e3)
    return {
        "points_per_cloud": int(np.median([len(c.points) for c in measured])),
        "moving_objects": 12,
        "clouds": len(measured),
        "p50_ms": round(float(np.percentile(ours, 50)), 3),
        "p90_ms": round(float(np.percentile(ours, 90)), 3),
        "naive_p50_ms": round(float(np.percentile(base, 50)), 3),
        "naive_p90_ms": round(float(np.percentile(base, 90)), 3),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench detector", description=__doc__)
    parser.add_argument("--seconds", type=float, default=8.0, help="seconds of simulated clouds")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = run(args.seconds)
    print(
        json.dumps(result)
        if args.json
        else f"p50 {result['p50_ms']} ms, p90 {result['p90_ms']} ms; naive {result['naive_p50_ms']} ms"
    )
    return 0
