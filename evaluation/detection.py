"""Detection quality on simulated scenes: simulator -> decoder -> detector, in one process, against truth.

An agent counts (for recall) in a revolution where it returned at least ``min_visible`` points more than
0.2 m above the ground (lower ones are the road to any detector: feet, tyres) and is within
``max_range_m`` of the sensor. Each detection is compared with the agents' true positions at its own
time (the mean firing time of its points: agents move up to 0.6 m during one revolution) and matched
one-to-one within ``gate_m``; a detection within ``max_range_m`` that matches no agent at all is a false
positive (recall and precision are scored over the same disc around the sensor). Agents whose footprints
intersect (the scenes do not steer a car round a pedestrian) are not scored while they do. The detector
runs as it does in the system: with the tracker's established tracks fed back (``priors``).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from evaluation.perception import Perception
from services.detector.core import Detector, DetectorSettingsCore
from services.lidar_ingest.pipeline import SensorPipeline, scan_to_cloud
from shared.schemas import DetectionList
from shared.velodyne import MODELS
from simulator.bus_sink import sensor_pose
from simulator.lidar import SimulatedLidar, visible_hits
from simulator.motion import AgentMotion, agents_of, colliding
from simulator.scene import Scene

EXPECTED_CLASS = {"pedestrian": "pedestrian", "scooter": "cyclist", "cyclist": "cyclist", "car": "car"}


@dataclass
class DetectionScore:
    eligible: int = 0
    found: int = 0
    detections: int = 0
    false_positives: int = 0
    collided: int = 0  # agent-revolutions not scored: inside another agent (a collision in the simulation)
    centre_errors: list[float] = field(default_factory=list)
    class_hits: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))

    def merge(self, other: DetectionScore) -> None:
        self.eligible += other.eligible
        self.found += other.found
        self.detections += other.detections
        self.false_positives += other.false_positives
        self.collided += other.collided
        self.centre_errors += other.centre_errors
        for kind, hits in other.class_hits.items():
            self.class_hits[kind] += hits

    def summary(self) -> dict[str, object]:
        return {
            "recall": round(self.found / self.eligible, 4) if self.eligible else None,
            "precision": round(1 - self.false_positives / self.detections, 4) if self.detections else None,
            "center_error_m": round(float(np.mean(self.centre_errors)), 4) if self.centre_errors else None,
            "class_accuracy": {k: round(float(np.mean(v)), 4) for k, v in sorted(self.class_hits.items())},
            "eligible": self.eligible,
            "detections": self.detections,
            "false_positives": self.false_positives,
            "collided": self.collided,
        }


def evaluate_seed(
    scene: Scene,
    seed: int,
    duration_s: float = 20.0,
    max_range_m: float = 40.0,
    min_visible: int = 5,
    gate_m: float = 1.5,
    settle_s: float = 1.0,
    settings: DetectorSettingsCore | None = None,
) -> DetectionScore:
    spec = scene.sensors[0]
    model = MODELS[spec.model]
    trajectories = agents_of(scene, seed)
    lidar = SimulatedLidar(scene, spec, trajectories, seed, epoch_s=0.0)
    pipeline = SensorPipeline(spec.id, model, lambda reason, detail: None)
    detector = Detector(settings)
    perception = Perception(detector)
    pose = sensor_pose(spec)
    offsets = lidar.model.firing_offsets_s(lidar.dual)
    score = DetectionScore()
    ray_times: list[np.ndarray] = []
    ray_hits: list[np.ndarray] = []
    learn_s = detector.settings.background.learn_s
    for chunk in lidar.stream(0.0, duration_s):
        ray_times.append((chunk.times_s[:, None, None] + offsets[None]).reshape(-1))
        ray_hits.append(visible_hits(chunk, scene.ground))
        for payload, stamp in zip(chunk.payloads, chunk.times_s, strict=True):
            for scan in pipeline.feed(payload, float(stamp)).scans:
                cloud = scan_to_cloud(scan, spec.id, model, pose)
                detections, _ = perception(cloud)
                if scan.start_s < learn_s + settle_s or not scan.complete:
                    continue
                times, hits = np.concatenate(ray_times), np.concatenate(ray_hits)
                window = (times >= scan.start_s) & (times <= scan.end_s)
                visible = np.bincount(hits[window & (hits >= 0)], minlength=len(trajectories))
                keep_from = times >= scan.start_s - 0.05
                ray_times, ray_hits = [times[keep_from]], [hits[keep_from]]
                score.merge(
                    _score_revolution(
                        detections,
                        trajectories,
                        scene,
                        visible,
                        spec.position_m,
                        max_range_m,
                        min_visible,
                        gate_m,
                    )
                )
    return score


def _score_revolution(
    detections: DetectionList,
    trajectories: Sequence[AgentMotion],
    scene: Scene,
    visible: np.ndarray,
    sensor_position: tuple[float, float, float],
    max_range_m: float,
    min_visible: int,
    gate_m: float,
) -> DetectionScore:
    score = DetectionScore()
    dets = [
        d
        for d in detections.detections
        if np.hypot(d.box.center_m[0] - sensor_position[0], d.box.center_m[1] - sensor_position[1])
        <= max_range_m
    ]
    score.detections = len(dets)
    n = len(trajectories)
    cost = np.full((len(dets), n), 1e6)
    for i, det in enumerate(dets):
        t = detections.stamp_s + det.time_offset_s
        for k, traj in enumerate(trajectories):
            centre, _, _ = traj.state(np.array([t]), scene.ground)
            cost[i, k] = float(np.hypot(*(np.asarray(det.box.center_m[:2]) - centre[0, :2])))
    mid = detections.stamp_s + 0.05
    eligible = set()
    inside_another = colliding(trajectories, mid, scene.ground)
    for k, traj in enumerate(trajectories):
        centre, _, _ = traj.state(np.array([mid]), scene.ground)
        distance = float(np.hypot(*(centre[0, :2] - np.asarray(sensor_position[:2]))))
        if visible[k] >= min_visible and distance <= max_range_m and traj.scored(np.array([mid]))[0]:
            if inside_another[k]:
                score.collided += 1
            else:
                eligible.add(k)
    matched: dict[int, int] = {}
    if len(dets) and n:
        rows, cols = linear_sum_assignment(cost)
        matched = {int(r): int(c) for r, c in zip(rows, cols, strict=True) if cost[r, c] <= gate_m}
    score.false_positives = len(dets) - len(matched)
    score.eligible = len(eligible)
    for i, k in matched.items():
        if k not in eligible:
            continue
        score.found += 1
        score.centre_errors.append(cost[i, k])
        kind = trajectories[k].agent.kind
        score.class_hits[EXPECTED_CLASS[kind]].append(dets[i].object_class == EXPECTED_CLASS[kind])
    return score


def evaluate(
    scene: Scene, seeds: list[int], duration_s: float = 20.0, tick: Callable[[], object] = lambda: None
) -> dict[str, object]:
    """Detection quality over ``seeds``; ``tick`` is called after each (a progress bar's step)."""
    total = DetectionScore()
    for seed in seeds:
        total.merge(evaluate_seed(scene, seed, duration_s))
        tick()
    return {"scene": scene.name, "seeds": seeds, **total.summary()}
