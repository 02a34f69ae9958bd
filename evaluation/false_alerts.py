"""False alerts in ordinary traffic: the ``no_conflict`` scene, in which nobody's path comes within 3 m of
the wearer's, played trial after trial.

An **alert** is a hazard item for the wearer that makes it aware (``evaluation.ttc.alerts``: shown, at a
risk above low). One target alerting again within ``hold_s`` of its last alert is the same alert (a
risk that flickers between medium and low is one warning to the wearer, not ten). An alert is
**false** when its target never came within 3 m of the wearer in the trial: the target is the road
user nearest the track (within ``match_m``) when the alert began, or nobody (a phantom track), which is
false too.

- (B) AR + LiDAR: the real pipeline as in ``evaluation.ttc`` — simulated packets → decoder → detector →
  tracker → the hazards stage's core — run once per trial, its tracks fed to two stages: one with the
  site's learned paths, one without (the straight-line and constant-turn prediction alone).
- (C) AR + multi-headset sharing: the wearer's group holds the road users of the scene that wear
  headsets; their shared poses (true position and velocity) are the stage's teammates.
- (A) unaided eye raises no alerts: none to count.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from evaluation.ttc import CONFLICT_M, WEARER, ExperimentSettings, _calibrated, alerts, pipeline_tracks
from services.hazards.core import HazardStage
from shared.schemas import GroupCommand, PathSet, SharedPose, SiteHazards, headset_rows
from shared.schemas.hazards import CUES, RISKS
from simulator.motion import AgentMotion, trial
from simulator.scene import Scene


@dataclass
class AlertCount:
    alerts: int = 0
    false: int = 0
    phantom: int = 0  # false alerts for a track of nobody
    by_kind: dict[str, int] = field(default_factory=dict)  # false alerts by the target's kind

    def add(self, other: AlertCount) -> None:
        self.alerts += other.alerts
        self.false += other.false
        self.phantom += other.phantom
        for kind, n in other.by_kind.items():
            self.by_kind[kind] = self.by_kind.get(kind, 0) + n


class Onsets:
    """Each target's alerts, one per episode (``hold_s`` without an alert ends an episode)."""

    def __init__(self, hold_s: float) -> None:
        self.hold_s = hold_s
        self.last: dict[object, float] = {}

    def new(self, ids: list[object], t: float) -> list[object]:
        out = [i for i in ids if t - self.last.get(i, -np.inf) > self.hold_s]
        for i in ids:
            self.last[i] = t
        return out


def _wearer_index(scene: Scene) -> int:
    for k, agent in enumerate(scene.agents):
        if agent.wears_headset:
            return k
    raise ValueError(f"scene {scene.name} has no agent wearing a headset")


def closest_to(motions: list[AgentMotion], wearer: int, ground: object, duration_s: float) -> np.ndarray:
    """Each agent's closest distance to the wearer over the trial (inf: never present with it)."""
    times = np.arange(0.0, duration_s, 0.05)
    w, _, _ = motions[wearer].state(times, ground)  # type: ignore[arg-type]
    out = np.full(len(motions), np.inf)
    for k, motion in enumerate(motions):
        here = motion.present(times)
        if k == wearer or not here.any():
            continue
        c, _, _ = motion.state(times[here], ground)  # type: ignore[arg-type]
        out[k] = float(np.hypot(*(c[:, :2] - w[here, :2]).T).min())
    return out


def _alerting(hazards: SiteHazards | None, settings: ExperimentSettings) -> list[object]:
    if hazards is None:
        return []
    rows = headset_rows(hazards, WEARER)
    return [
        hazards.targets[int(r["target"])].id
        for r in rows
        if alerts(settings, CUES[int(r["cue"])], RISKS[int(r["risk"])])
    ]


def lidar_trial(
    scene: Scene, seed: int, settings: ExperimentSettings, paths: PathSet | None, duration_s: float,
    hold_s: float = 2.0, match_m: float = 2.5,
) -> dict[str, AlertCount]:  # fmt: skip
    """(B) on one trial: the alerts with the site's paths (``"paths"``, when given) and without
    (``"no_paths"``)."""
    motions: list[AgentMotion] = list(trial(scene, seed))
    wearer = _wearer_index(scene)
    nearest = closest_to(motions, wearer, scene.ground, duration_s)
    stages = {"no_paths": HazardStage()}
    if paths is not None:
        stages["paths"] = HazardStage()
        stages["paths"].on_paths(paths)
    for stage in stages.values():
        stage.on_transform(_calibrated(WEARER, "site"))
    onsets = {mode: Onsets(hold_s) for mode in stages}
    counts = {mode: AlertCount() for mode in stages}
    for tracks, _ in pipeline_tracks(scene, seed, duration_s):
        t = tracks.stamp_s
        at = np.array([t])
        c, v, h = motions[wearer].state(at, scene.ground)
        eye = c[0] + np.array([0.0, 0.0, 0.7])
        by_id = {tr.track_id: tr for tr in tracks.tracks}
        for mode, stage in stages.items():
            stage.place(WEARER, t, tuple(eye), tuple(v[0]), float(h[0]), settings.headset_fov_deg)
            for track_id in onsets[mode].new(_alerting(stage.update(tracks, t), settings), t):
                track = by_id[int(track_id)]  # type: ignore[call-overload]
                who = _nearest_agent(motions, wearer, t, np.asarray(track.position_m[:2]), scene, match_m)
                _count(counts[mode], who, nearest, motions)
    return counts


def _nearest_agent(
    motions: list[AgentMotion], wearer: int, t: float, xy: np.ndarray, scene: Scene, match_m: float
) -> int | None:
    best, best_d = None, match_m
    at = np.array([t])
    for k, motion in enumerate(motions):
        if k == wearer or not motion.present(at)[0]:
            continue
        c, _, _ = motion.state(at, scene.ground)
        d = float(np.hypot(*(c[0, :2] - xy)))
        if d < best_d:
            best, best_d = k, d
    return best


def _count(count: AlertCount, who: int | None, nearest: np.ndarray, motions: list[AgentMotion]) -> None:
    count.alerts += 1
    if who is not None and nearest[who] <= CONFLICT_M:
        return
    count.false += 1
    kind = "phantom" if who is None else motions[who].agent.kind
    count.phantom += who is None
    count.by_kind[kind] = count.by_kind.get(kind, 0) + 1


def sharing_trial(
    scene: Scene, seed: int, settings: ExperimentSettings, duration_s: float, hold_s: float = 2.0
) -> AlertCount:
    """(C) on one trial: the wearer's alerts from the shared poses of the scene's other headsets."""
    motions: list[AgentMotion] = list(trial(scene, seed))
    wearer = _wearer_index(scene)
    nearest = closest_to(motions, wearer, scene.ground, duration_s)
    mates = [k for k, m in enumerate(motions) if m.agent.wears_headset and k != wearer]
    stage = HazardStage()
    for name in [WEARER] + [motions[k].agent.id for k in mates]:
        stage.on_group_command(
            GroupCommand(stamp_s=0.0, frame_id="g", group_id="g", headset_id=name, action="join")
        )
        stage.on_group_transform(_calibrated(name, "site").model_copy(update={"group_id": "g"}))
    onsets, count = Onsets(hold_s), AlertCount()
    index = {motions[k].agent.id: k for k in mates}
    for t in np.arange(settings.dt_s, duration_s, 0.1):
        at = np.array([t])
        for k in mates:
            if not motions[k].present(at)[0]:
                continue
            c, v, _ = motions[k].state(at, scene.ground)
            stage.on_shared_pose(
                SharedPose(
                    stamp_s=float(t), frame_id="site", group_id="g", headset_id=motions[k].agent.id,
                    position_m=tuple(c[0]), orientation_xyzw=(0.0, 0.0, 0.0, 1.0), velocity_mps=tuple(v[0]),
                )
            )  # fmt: skip
        c, v, h = motions[wearer].state(at, scene.ground)
        eye = c[0] + np.array([0.0, 0.0, 0.7])
        stage.place(WEARER, float(t), tuple(eye), tuple(v[0]), float(h[0]), settings.headset_fov_deg)
        for hid in onsets.new(_alerting(stage.update(None, float(t), idle=True), settings), float(t)):
            _count(count, index.get(str(hid)), nearest, motions)
    return count


def evaluate_no_conflict(
    scene: Scene,
    trials: int,
    seed: int,
    settings: ExperimentSettings,
    paths: PathSet | None,
    duration_s: float = 60.0,
    tick: Callable[[], object] = lambda: None,
) -> dict[str, dict[str, object]]:
    """False alerts per hour per condition over ``trials`` trials of ``duration_s``: B with the paths
    (and, beside it, without), or without them only when ``paths`` is None."""
    lidar: dict[str, AlertCount] = {}
    shared = AlertCount()
    for k in range(trials):
        for mode, count in lidar_trial(scene, seed + k, settings, paths, duration_s).items():
            lidar.setdefault(mode, AlertCount()).add(count)
        shared.add(sharing_trial(scene, seed + k, settings, duration_s))
        tick()
    hours = trials * duration_s / 3600.0

    def row(count: AlertCount) -> dict[str, object]:
        return {
            "false_alerts_per_hour": round(count.false / hours, 2),
            "false_alerts": count.false,
            "alerts": count.alerts,
            "phantom_false_alerts": count.phantom,
            "false_alerts_by_kind": dict(sorted(count.by_kind.items())),
        }

    b = row(lidar["paths"] if "paths" in lidar else lidar["no_paths"])
    if "paths" in lidar:
        b["without_paths"] = row(lidar["no_paths"])
    return {
        "A": {"false_alerts_per_hour": None, "hours": round(hours, 3)},
        "B": {**b, "hours": round(hours, 3)},
        "C": {**row(shared), "hours": round(hours, 3)},
    }
