"""Run a scene: packets to sinks (pcap, UDP), ground truth per revolution."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from shared.schemas import PointCloud
from simulator.lidar import SimulatedLidar
from simulator.motion import agents_of
from simulator.scene import Scene
from simulator.truth import TruthWriter, expected_intersection


class Sink(Protocol):
    def write(self, payload: bytes, stamp_s: float) -> None: ...

    def close(self) -> None: ...


@dataclass
class Summary:
    packets: int = 0
    revolutions: int = 0
    visible_points: dict[str, int] = field(default_factory=dict)
    min_ttc_s: dict[tuple[str, str], float] = field(default_factory=dict)


def sensor_clouds(
    scene: Scene, seed: int, duration_s: float, sensor_id: str | None = None, start_s: float = 0.0
) -> Iterator[PointCloud]:
    """The revolutions one sensor of ``scene`` sees, decoded as lidar_ingest decodes them, in the sensor's
    own frame (no pose: what a survey or a registration starts from)."""
    from services.lidar_ingest.pipeline import SensorPipeline, scan_to_cloud
    from shared.schemas import Pose
    from shared.velodyne import MODELS

    spec = next((s for s in scene.sensors if s.id == sensor_id), None) if sensor_id else scene.sensors[0]
    if spec is None:
        raise ValueError(f"scene {scene.name} has no sensor {sensor_id!r}")
    model = MODELS[spec.model]
    lidar = SimulatedLidar(scene, spec, agents_of(scene, seed), seed, epoch_s=start_s)
    pipeline = SensorPipeline(spec.id, model, lambda reason, detail: None)
    for chunk in lidar.stream(start_s, duration_s):
        for payload, stamp in zip(chunk.payloads, chunk.times_s, strict=True):
            for scan in pipeline.feed(payload, float(stamp)).scans:
                yield scan_to_cloud(scan, spec.id, model, Pose())


def simulate(
    scene: Scene,
    seed: int,
    duration_s: float,
    start_s: float,
    sinks: list[Sink],
    truth: TruthWriter | None = None,
    sensor_id: str | None = None,
    tick: Callable[[float], object] = lambda seconds: None,
) -> Summary:
    """Play ``duration_s`` of ``scene`` into ``sinks``; ``tick`` hears of each chunk's simulated seconds."""
    spec = next((s for s in scene.sensors if s.id == sensor_id), None) if sensor_id else scene.sensors[0]
    if spec is None:
        raise ValueError(f"scene {scene.name} has no sensor {sensor_id!r}")
    trajectories = agents_of(scene, seed)
    lidar = SimulatedLidar(scene, spec, trajectories, seed, epoch_s=start_s)
    period = 60.0 / spec.rpm
    summary = Summary(visible_points={t.agent.id: 0 for t in trajectories})
    n_agents = len(trajectories)
    visible = np.zeros((int(duration_s / period) + 2, max(n_agents, 1)), np.int64)
    for chunk in lidar.stream(start_s, duration_s):
        for payload, stamp in zip(chunk.payloads, chunk.times_s, strict=True):
            for sink in sinks:
                sink.write(payload, float(stamp))
        summary.packets += len(chunk.payloads)
        tick(len(chunk.payloads) * lidar.packet_period_s)
        if n_agents:
            revolution = ((chunk.times_s - start_s) / period).astype(np.int64)
            hits = chunk.hit.reshape(len(chunk.times_s), -1)
            for k in range(n_agents):
                np.add.at(visible[:, k], revolution, (hits == k).sum(axis=1))
    summary.revolutions = int(duration_s / period)
    for k, traj in enumerate(trajectories):
        summary.visible_points[traj.agent.id] = int(visible[:, k].sum())
    rev_times = start_s + np.arange(summary.revolutions) * period
    states = {t.agent.id: t.state(rev_times - start_s, scene.ground) for t in trajectories}
    present = {t.agent.id: t.present(rev_times - start_s) for t in trajectories}
    for r, t in enumerate(rev_times):
        rows, pairs = [], []
        here = [traj for traj in trajectories if present[traj.agent.id][r]]  # recorded agents come and go
        for k, traj in enumerate(trajectories):
            if not present[traj.agent.id][r]:
                continue
            centre, velocity, heading = (a[r] for a in states[traj.agent.id])
            length, width, height = traj.agent.size
            rows.append(
                {
                    "time_s": round(float(t), 6),
                    "revolution": r,
                    "agent": traj.agent.id,
                    "kind": traj.agent.kind,
                    "x": centre[0],
                    "y": centre[1],
                    "z": centre[2],
                    "vx": velocity[0],
                    "vy": velocity[1],
                    "vz": velocity[2],
                    "yaw_rad": heading,
                    "length_m": length,
                    "width_m": width,
                    "height_m": height,
                    "visible_points": int(visible[r, k]),
                }
            )
        for a, b in itertools.combinations(here, 2):
            ca, va, _ = (x[r] for x in states[a.agent.id])
            cb, vb, _ = (x[r] for x in states[b.agent.id])
            conflict = expected_intersection(ca, va, cb, vb)
            if conflict is None:
                continue
            key = (a.agent.id, b.agent.id)
            summary.min_ttc_s[key] = min(
                summary.min_ttc_s.get(key, np.inf), max(conflict.ttc_a_s, conflict.ttc_b_s)
            )
            pairs.append(
                {
                    "time_s": round(float(t), 6),
                    "revolution": r,
                    "agent_a": a.agent.id,
                    "agent_b": b.agent.id,
                    "eip_x": conflict.eip[0],
                    "eip_y": conflict.eip[1],
                    "ttc_a_s": conflict.ttc_a_s,
                    "ttc_b_s": conflict.ttc_b_s,
                    "d_eip_a_m": conflict.distance_a_m,
                    "d_eip_b_m": conflict.distance_b_m,
                }
            )
        if truth is not None:
            truth.write(rows, pairs)
    return summary
