"""Tracking quality on simulated scenes: simulator -> decoder -> detector -> tracker, in one process.

MOTA, MOTP and ID switches come from ``motmetrics`` (CLEAR MOT), per revolution: ground truth is every
agent that returned at least ``min_visible`` points within ``max_range_m``, hypotheses are the
confirmed and coasting tracks within the same range, matched within ``match_m`` (2D). Position and
velocity RMSE are over those matches; the confirmation delay is the number of revolutions from an
agent's first eligible revolution to the first one in which a confirmed track matches it (agents
already tracked when scoring starts, after ``settle_s``, count as 0). Agents present but not eligible
(hidden, beyond the range, or inside another agent: the scenes do not steer a car round a pedestrian)
are "don't care": a track on one is neither a hit nor a false positive. ``matches``, if given, gets one
record per scored match (seed, agent, its kind, time, track, position and velocity error) for breakdowns.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from evaluation.perception import Perception
from services.detector.core import Detector
from services.lidar_ingest.pipeline import SensorPipeline, scan_to_cloud
from services.tracker.core import Tracker, TrackerSettingsCore
from shared.velodyne import MODELS
from simulator.bus_sink import sensor_pose
from simulator.lidar import SimulatedLidar, visible_hits
from simulator.motion import AgentMotion, agents_of, colliding
from simulator.scene import Scene

# A recorded agent leaves the scene where it is (its recording ends): for this long after, a track
# coasting on where it was going is don't care, not a false positive (a real one would still be there).
GONE_GRACE_S = 2.0


def evaluate(
    scene: Scene,
    seeds: list[int],
    duration_s: float = 20.0,
    max_range_m: float = 40.0,
    min_visible: int = 5,
    match_m: float = 1.0,
    settle_s: float = 3.5,
    settings: TrackerSettingsCore | None = None,
    matches: list[dict[str, object]] | None = None,
    unmatched: list[dict[str, object]] | None = None,
    tick: Callable[[], object] = lambda: None,
) -> dict[str, object]:
    import motmetrics as mm

    acc = mm.MOTAccumulator(auto_id=True)
    pos_err, vel_err, delays = [], [], []
    gt_tracks = 0
    # recorded agents (simulator.recorded) name a subset: each gets its own CLEAR MOT accumulator, in
    # which the other subsets' agents are don't care; its errors are those of the overall matches
    by_subset: dict[str, SubsetScore] = {}
    outside: list[dict[str, object]] = []  # truths and tracks with nothing in their gate
    by_kind: dict[str, list[tuple[float, float]]] = {}
    for seed in seeds:
        spec = scene.sensors[0]
        model = MODELS[spec.model]
        trajectories = agents_of(scene, seed)
        lidar = SimulatedLidar(scene, spec, trajectories, seed, epoch_s=0.0)
        pipeline = SensorPipeline(spec.id, model, lambda reason, detail: None)
        tracker = Tracker(settings)
        perception = Perception(Detector(), tracker)
        offsets = lidar.model.firing_offsets_s(lidar.dual)
        first_eligible: dict[int, int] = {}
        first_confirmed: dict[int, int] = {}
        revolution = 0
        buffer_t, buffer_h = [], []
        for chunk in lidar.stream(0.0, duration_s):
            buffer_t.append((chunk.times_s[:, None, None] + offsets[None]).reshape(-1))
            buffer_h.append(visible_hits(chunk, scene.ground))  # returns above the road
            for payload, stamp in zip(chunk.payloads, chunk.times_s, strict=True):
                for scan in pipeline.feed(payload, float(stamp)).scans:
                    _, tracks = perception(scan_to_cloud(scan, spec.id, model, sensor_pose(spec)))
                    if scan.start_s < settle_s or not scan.complete:
                        continue
                    times, hits = np.concatenate(buffer_t), np.concatenate(buffer_h)
                    window = (times >= scan.start_s) & (times <= scan.end_s)
                    visible = np.bincount(hits[window & (hits >= 0)], minlength=len(trajectories))
                    buffer_t, buffer_h = (
                        [times[times >= scan.start_s - 0.05]],
                        [hits[times >= scan.start_s - 0.05]],
                    )
                    t = tracker.now_s
                    gt_ids, gt_pos, gt_vel, ignored_pos = [], [], [], []
                    inside_another = colliding(trajectories, t, scene.ground)
                    for k, traj in enumerate(trajectories):
                        if not traj.present(np.array([t]))[0]:
                            gone = getattr(traj, "gone_for", None)
                            if gone is not None and 0.0 <= gone(np.array([t]))[0] <= GONE_GRACE_S:
                                ignored_pos.append(traj.where_it_went(np.array([t]))[0])  # type: ignore[attr-defined]
                            continue
                        centre, velocity, _ = traj.state(np.array([t]), scene.ground)
                        if (
                            not inside_another[k]
                            and visible[k] >= min_visible
                            and traj.scored(np.array([t]))[0]
                            and np.hypot(*(centre[0, :2] - spec.position_m[:2])) <= max_range_m
                        ):
                            gt_ids.append(k)
                            gt_pos.append(centre[0, :2])
                            gt_vel.append(velocity[0, :2])
                            first_eligible.setdefault(k, revolution)
                        else:
                            ignored_pos.append(centre[0, :2])
                    # hypotheses are scored over the same disc as the truth
                    hyp = [
                        tr
                        for tr in tracks.tracks
                        if tr.state != "tentative"
                        and np.hypot(
                            tr.position_m[0] - spec.position_m[0], tr.position_m[1] - spec.position_m[1]
                        )
                        <= max_range_m
                    ]
                    hyp_pos = [tracker.predict(tr.track_id, t)[:2] for tr in hyp]
                    keep = _not_on_ignored(gt_pos, ignored_pos, hyp_pos, match_m)
                    hyp = [h for h, k in zip(hyp, keep, strict=True) if k]
                    hyp_pos = [h for h, k in zip(hyp_pos, keep, strict=True) if k]
                    dist = mm.distances.norm2squared_matrix(
                        np.array(gt_pos).reshape(-1, 2), np.array(hyp_pos).reshape(-1, 2), max_d2=match_m**2
                    )
                    acc.update(
                        [seed * 1000 + k for k in gt_ids], [seed * 100_000 + tr.track_id for tr in hyp], dist
                    )
                    records = _unmatched(seed, t, gt_ids, gt_pos, hyp, hyp_pos, dist, trajectories)
                    outside += records
                    if unmatched is not None:
                        unmatched += records
                    subsets = [trajectories[k].subset for k in gt_ids]
                    for name in {x for x in subsets if x is not None} | set(by_subset):
                        score = by_subset.setdefault(name, SubsetScore(mm.MOTAccumulator(auto_id=True)))
                        mine = [i for i, x in enumerate(subsets) if x == name]
                        others = [gt_pos[i] for i, x in enumerate(subsets) if x != name]
                        keep_s = _not_on_ignored(
                            [gt_pos[i] for i in mine], ignored_pos + others, hyp_pos, match_m
                        )
                        cols = [j for j, kept in enumerate(keep_s) if kept]
                        score.acc.update(
                            [seed * 1000 + gt_ids[i] for i in mine],
                            [seed * 100_000 + hyp[j].track_id for j in cols],
                            mm.distances.norm2squared_matrix(
                                np.array([gt_pos[i] for i in mine]).reshape(-1, 2),
                                np.array([hyp_pos[j] for j in cols]).reshape(-1, 2),
                                max_d2=match_m**2,
                            ),
                        )
                        score.agents.update((seed, gt_ids[i]) for i in mine)
                    if len(gt_ids) and len(hyp):
                        for gi, hj in zip(*np.where(np.isfinite(dist)), strict=True):
                            if dist[gi, hj] == np.nanmin(dist[gi]):
                                pos_err.append(float(np.sqrt(dist[gi, hj])))
                                vel_err.append(
                                    float(np.linalg.norm(np.asarray(hyp[hj].velocity_mps[:2]) - gt_vel[gi]))
                                )
                                if subsets[gi] is not None:
                                    by_subset[subsets[gi]].errors.append((pos_err[-1], vel_err[-1]))
                                kind = trajectories[gt_ids[gi]].agent.kind
                                by_kind.setdefault(kind, []).append((pos_err[-1], vel_err[-1]))
                                first_confirmed.setdefault(gt_ids[gi], revolution)
                                if matches is not None:
                                    matches.append(
                                        {
                                            "seed": seed, "agent": trajectories[gt_ids[gi]].agent.id,
                                            "kind": trajectories[gt_ids[gi]].agent.kind, "t": t,
                                            "track_id": hyp[hj].track_id, "age_s": hyp[hj].age_s,
                                            "pos_err_m": pos_err[-1], "vel_err_mps": vel_err[-1],
                                            "speed_mps": float(np.linalg.norm(gt_vel[gi])),
                                            "velocity_mps": [float(v) for v in hyp[hj].velocity_mps[:2]],
                                            "true_velocity_mps": [float(v) for v in gt_vel[gi]],
                                        }
                                    )  # fmt: skip
                    revolution += 1
        gt_tracks += len(first_eligible)
        tick()
        delays += [first_confirmed[k] - first_eligible[k] for k in first_confirmed]
    summary = mm.metrics.create().compute(
        acc,
        metrics=["mota", "motp", "num_switches", "num_false_positives", "num_misses", "num_objects"],
        name="all",
    )
    out: dict[str, object] = {
        "scene": scene.name,
        "seeds": seeds,
        "mota": round(float(summary["mota"].iloc[0]), 4),
        "motp": round(float(np.sqrt(summary["motp"].iloc[0])), 4),
        "id_switches": int(summary["num_switches"].iloc[0]),
        "gt_tracks": gt_tracks,
        "false_positives": int(summary["num_false_positives"].iloc[0]),
        "misses": int(summary["num_misses"].iloc[0]),
        "gt_objects": int(summary["num_objects"].iloc[0]),
        "pos_rmse_m": round(float(np.sqrt(np.mean(np.square(pos_err)))), 4) if pos_err else None,
        "vel_rmse_mps": round(float(np.sqrt(np.mean(np.square(vel_err)))), 4) if vel_err else None,
        "confirm_delay_revs_p90": float(np.percentile(delays, 90)) if delays else None,
    }
    out["kinds"] = {
        kind: {"matches": len(e), **_rmse(np.array(e).reshape(-1, 2))} for kind, e in sorted(by_kind.items())
    }
    if by_subset:
        out["subsets"] = {name: by_subset[name].summary(mm) for name in sorted(by_subset)}
    fps = [r for r in outside if r["what"] == "false_positive"]
    per_track = Counter((r["seed"], r["track_id"]) for r in fps)
    out["outside_gates"] = {  # what no pairing could have saved: where the misses and false positives are
        "misses": sum(r["what"] == "miss" for r in outside),
        "misses_by": dict(Counter(f"{r['kind']}/{r['subset']}" for r in outside if r["what"] == "miss")),
        "false_positives": len(fps),
        "false_positive_tracks": len(per_track),
        "false_positives_of_the_5_worst_tracks": sum(n for _, n in per_track.most_common(5)),
    }
    return out


def _rmse(errors: np.ndarray) -> dict[str, float | None]:
    """Position and velocity RMSE of (N, 2) (position, velocity) errors."""
    if not len(errors):
        return {"pos_rmse_m": None, "vel_rmse_mps": None}
    pos, vel = np.sqrt(np.mean(errors**2, axis=0))
    return {"pos_rmse_m": round(float(pos), 4), "vel_rmse_mps": round(float(vel), 4)}


@dataclass
class SubsetScore:
    """One subset's CLEAR MOT accumulator, its agents, and the (position, velocity) errors of its matches."""

    acc: Any
    agents: set[tuple[int, int]] = field(default_factory=set)
    errors: list[tuple[float, float]] = field(default_factory=list)

    def summary(self, mm: Any) -> dict[str, object]:
        s = mm.metrics.create().compute(
            self.acc, metrics=["mota", "num_switches", "num_false_positives", "num_misses", "num_objects"]
        )
        return {
            "mota": round(float(s["mota"].iloc[0]), 4),
            "id_switches": int(s["num_switches"].iloc[0]),
            "gt_tracks": len(self.agents),
            "false_positives": int(s["num_false_positives"].iloc[0]),
            "misses": int(s["num_misses"].iloc[0]),
            "gt_objects": int(s["num_objects"].iloc[0]),
            **_rmse(np.array(self.errors).reshape(-1, 2)),
        }


def _unmatched(
    seed: int,
    t: float,
    gt_ids: list[int],
    gt_pos: list[np.ndarray],
    hyp: list[Any],
    hyp_pos: list[np.ndarray],
    dist: np.ndarray,
    agents: Sequence[AgentMotion],
) -> list[dict[str, object]]:
    """One record per scored truth without a hypothesis in its gate and per hypothesis without a truth in
    its gate (what becomes a miss or a false positive, before the one-to-one matching), with the nearest
    agent of the other kind: where a breakdown of the errors starts."""
    out: list[dict[str, object]] = []
    gate = (
        np.isfinite(dist)
        if dist.shape == (len(gt_ids), len(hyp))
        else np.zeros((len(gt_ids), len(hyp)), bool)
    )

    def nearest(point: np.ndarray, others: list[np.ndarray]) -> float | None:
        return min((float(np.hypot(*(q - point))) for q in others), default=None)

    for i, k in enumerate(gt_ids):
        if not gate[i].any():
            agent = agents[k]
            out.append(
                {"seed": seed, "t": t, "what": "miss", "agent": agent.agent.id, "kind": agent.agent.kind,
                 "subset": agent.subset, "nearest_track_m": nearest(gt_pos[i], hyp_pos)}
            )  # fmt: skip
    for j, tr in enumerate(hyp):
        if not gate[:, j].any():
            out.append(
                {"seed": seed, "t": t, "what": "false_positive", "track_id": tr.track_id,
                 "class": tr.object_class, "age_s": tr.age_s,
                 "speed_mps": float(np.hypot(*tr.velocity_mps[:2])),
                 "nearest_agent_m": nearest(hyp_pos[j], gt_pos), "x": float(hyp_pos[j][0]),
                 "y": float(hyp_pos[j][1])}
            )  # fmt: skip
    return out


def _not_on_ignored(
    gt_pos: list[np.ndarray], ignored_pos: list[np.ndarray], hyp_pos: list[np.ndarray], match_m: float
) -> list[bool]:
    """Which hypotheses to score. Agents that are too hidden (or too far) to count are "don't care", as
    MOTChallenge treats its ignored boxes: a track that matches one of them (one-to-one, over all agents)
    is left out, neither a hit nor a false positive — coasting on a hidden road user is right."""
    if not hyp_pos or not ignored_pos:
        return [True] * len(hyp_pos)
    agents = np.array(gt_pos + ignored_pos).reshape(-1, 2)
    d = np.linalg.norm(np.array(hyp_pos)[:, None, :] - agents[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(np.where(d <= match_m, d, 1e6))
    keep = [True] * len(hyp_pos)
    for r, c in zip(rows, cols, strict=True):
        if d[r, c] <= match_m and c >= len(gt_pos):
            keep[r] = False
    return keep
