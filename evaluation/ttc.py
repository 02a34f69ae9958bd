"""The paper's TTC experiment (Table I) in simulation: two scenarios × three conditions × seeded trials.

Per trial, the two conflicting agents move along their scene paths at speeds drawn per seed (the
paper's means and SDs). Each party becomes **aware** of the other:

- (A) unaided eye: at the first unoccluded line of sight between them (the scene's buildings, walls
  and parked cars occlude) with the other inside the party's human field of view;
- (B) AR + LiDAR, pedestrian: at the first hazards item for the counterpart that the headset renders
  as an alert — a cue (a box in view or an arrow; cue ``none`` is not shown) with a risk above
  ``low`` (closest approach within 3 m in 6 s: a far box in view does not draw attention) — from the real
  pipeline — simulated VLP-16 packets → lidar_ingest's decoder and assembler → detector → tracker →
  the hazards stage's core (``services/hazards/core.py``, as the live stage runs it) — plus the
  end-to-end latency; the counterpart as in (A);
- (C) AR + multi-headset sharing, both parties: at the first such alert the hazards stage's core
  builds from the other's shared pose (its teammate path), with no LiDAR.

After awareness and a perception–reaction time, a party yields: it decelerates to stop short of the
expected intersection point. TTC = d_EIP / v for each party at its own awareness, the EIP from the
linear extrapolation of both parties' positions and velocities, as the paper defines it (the path
crossing when one of them stands). Everything runs in simulated time, deterministic per seed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from evaluation.perception import Perception
from services.hazards.core import HazardStage
from services.lidar_ingest.pipeline import SensorPipeline, scan_to_cloud
from services.paths.core import PathLearner
from shared.schemas import (
    FrameTransform,
    GroupCommand,
    PathSet,
    SharedPose,
    SiteHazards,
    TrackList,
    TransformQuality,
    headset_rows,
)
from shared.schemas.hazards import CUES, RISKS
from shared.velodyne import MODELS
from simulator.bus_sink import sensor_pose
from simulator.lidar import SimulatedLidar
from simulator.motion import Trajectory, trial
from simulator.scene import Scene, StaticBox

CONDITIONS = ("A", "B", "C")
RESUME_ACCEL_MPS2 = 1.0  # a party that yielded sets off again gently

# Table I of the paper (means over 30 trials; the paper gives no SDs).
PAPER_TABLE_I = {
    "ped_scooter": {"A": (2.753, 0.694), "B": (5.512, 2.863), "C": (5.434, 2.876)},
    "ped_vehicle": {"A": (5.081, 0.855), "B": (6.421, 1.984), "C": (6.285, 1.889)},
}


@dataclass(frozen=True)
class ExperimentSettings:
    # Perception-reaction time: 1.5 s, the value commonly used for pedestrians and cyclists in
    # crossing studies (e.g. AASHTO's 2.5 s is for drivers' design braking; simple pedestrian
    # reactions measure 1-1.5 s). One setting for every party, changeable on the command line.
    perception_reaction_s: float = 1.5
    human_fov_deg: float = 120.0  # binocular field in which an approaching party is noticed
    # What makes a wearer aware of a hazard item: "alert" — it is shown (a box in view or an arrow)
    # at a risk above low; "shown" — it is shown at all, the "first hazard received" read
    # literally (a far box in view counts).
    awareness: Literal["alert", "shown"] = "alert"
    stop_short_m: float = 1.0
    max_decel_mps2: float = 3.0  # pedestrians and riders; cars brake harder
    car_decel_mps2: float = 6.0
    pipeline_latency_s: float = 0.011  # `arcas bench e2e --rate 10` p50
    dt_s: float = 0.02
    duration_s: float = 22.0
    headset_fov_deg: float = 106.0


def alerts(settings: ExperimentSettings, cue: str, risk: str) -> bool:
    """Whether a hazard item with this cue and risk makes its wearer aware (``settings.awareness``)."""
    return cue != "none" and (settings.awareness == "shown" or risk != "low")


def _segment_hits_box(p: np.ndarray, q: np.ndarray, box: StaticBox) -> bool:
    """Whether the segment p-q crosses the box's footprint (slab test in the box frame)."""
    c = np.asarray(box.center_m[:2])
    yaw = np.radians(box.yaw_deg)
    rot = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
    a, b = rot @ (p - c), rot @ (q - c)
    half = np.asarray(box.size_m[:2]) / 2
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in range(2):
        if abs(d[k]) < 1e-12:
            if abs(a[k]) > half[k]:
                return False
            continue
        lo, hi = (-half[k] - a[k]) / d[k], (half[k] - a[k]) / d[k]
        lo, hi = min(lo, hi), max(lo, hi)
        t0, t1 = max(t0, lo), min(t1, hi)
        if t0 > t1:
            return False
    return True


@dataclass(frozen=True)
class TrialResult:
    """One trial: each party's TTC, and when and where it became aware (None: never, or standing)."""

    pedestrian_ttc_s: float | None
    other_ttc_s: float | None
    pedestrian_aware: tuple[float, np.ndarray] | None  # (trial time, position)
    other_aware: tuple[float, np.ndarray] | None
    crossing_m: np.ndarray
    # a conflict (``conflicting``) of which the pedestrian was not aware before it entered the conflict
    # area, or never
    missed: bool = False
    pet_s: float | None = None  # post-encroachment time (None: one of them never passed in the trial)
    pedestrian_drac_mps2: float | None = None  # deceleration to avoid the crash, at awareness
    other_drac_mps2: float | None = None


class Party:
    """One agent moving along its path; after ``react_at`` it brakes to stop short of ``stop_at_m``."""

    def __init__(self, trajectory: Trajectory, max_decel: float) -> None:
        self.trajectory = trajectory
        self.max_decel = max_decel
        self.s = 0.0
        self.v = 0.0
        self.react_at: float | None = None
        self.decel = 0.0
        self.aware_at: float | None = None
        self.aware_where: np.ndarray | None = None
        self.ttc: float | None = None
        self.drac: float | None = None
        self.resumed_at: float | None = None  # it went on again after yielding
        self.entered_at: float | None = None  # its front reached the conflict area
        self.left_at: float | None = None  # its back left it

    def step(self, t: float, dt: float, stop_at_m: float) -> None:
        if self.resumed_at is not None:  # back up to its speed at its kind's ramp, then on along the path
            cruise = self.trajectory.speed_mps
            self.v = min(cruise, self.v + RESUME_ACCEL_MPS2 * dt)
        elif self.react_at is not None and t >= self.react_at:
            if self.decel == 0.0:
                room = stop_at_m - self.s
                self.decel = self.max_decel if room <= 0.05 else min(self.max_decel, self.v**2 / (2 * room))
            self.v = max(0.0, self.v - self.decel * dt)
        else:
            self.v = float(self.trajectory.speed(np.array([t]))[0])
        self.s = min(self.s + self.v * dt, self.trajectory.length_m)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position (2,) and unit heading (2,) at the current arc length."""
        tr = self.trajectory
        seg = int(
            np.clip(np.searchsorted(tr.cumulative_m, self.s, side="right") - 1, 0, len(tr.vertices) - 2)
        )
        p0, p1 = tr.vertices[seg], tr.vertices[seg + 1]
        unit = (p1 - p0) / max(float(np.linalg.norm(p1 - p0)), 1e-9)
        return p0 + unit * (self.s - tr.cumulative_m[seg]), unit


def path_crossing(a: Trajectory, b: Trajectory) -> tuple[np.ndarray, float, float] | None:
    """First crossing of two polylines: the point and its arc length along each."""
    for i in range(len(a.vertices) - 1):
        p, r = a.vertices[i], a.vertices[i + 1] - a.vertices[i]
        for j in range(len(b.vertices) - 1):
            q, s = b.vertices[j], b.vertices[j + 1] - b.vertices[j]
            den = r[0] * s[1] - r[1] * s[0]
            if abs(den) < 1e-12:
                continue
            t = ((q - p)[0] * s[1] - (q - p)[1] * s[0]) / den
            u = ((q - p)[0] * r[1] - (q - p)[1] * r[0]) / den
            if 0 <= t <= 1 and 0 <= u <= 1:
                point = p + t * r
                return (
                    point,
                    a.cumulative_m[i] + t * np.linalg.norm(r),
                    b.cumulative_m[j] + u * np.linalg.norm(s),
                )
    return None


def ttc_pair(
    p: np.ndarray, vp: np.ndarray, q: np.ndarray, vq: np.ndarray, crossing: np.ndarray
) -> tuple[float | None, float | None]:
    """TTC = d_EIP / v of each party; the EIP by linear extrapolation, the path crossing if one stands."""
    sp, sq = float(np.hypot(*vp)), float(np.hypot(*vq))
    eip = crossing
    if sp > 0.2 and sq > 0.2:
        det = -vp[0] * vq[1] + vp[1] * vq[0]
        if abs(det) > 1e-9:
            rel = q - p
            s = (-rel[0] * vq[1] + rel[1] * vq[0]) / det
            u = (vp[0] * rel[1] - vp[1] * rel[0]) / det
            if s >= 0 and u >= 0:
                eip = p + s * vp
    ttc_p = float(np.hypot(*(eip - p))) / sp if sp > 0.2 else None
    ttc_q = float(np.hypot(*(eip - q))) / sq if sq > 0.2 else None
    return ttc_p, ttc_q


def pipeline_tracks(
    scene: Scene, seed: int, duration_s: float
) -> Iterator[tuple[TrackList, list[Trajectory]]]:
    """Every track list of one seeded trial through the real pipeline (simulated packets → decoder and
    assembler → detector → tracker), with the trial's trajectories; nobody reacts."""
    spec = scene.sensors[0]
    model = MODELS[spec.model]
    trajectories = trial(scene, seed)
    lidar = SimulatedLidar(scene, spec, trajectories, seed, epoch_s=0.0)
    pipeline = SensorPipeline(spec.id, model, lambda reason, detail: None)
    perception = Perception()
    for chunk in lidar.stream(0.0, duration_s):
        for payload, stamp in zip(chunk.payloads, chunk.times_s, strict=True):
            for scan in pipeline.feed(payload, float(stamp)).scans:
                _, tracks = perception(scan_to_cloud(scan, spec.id, model, sensor_pose(spec)))
                yield tracks, trajectories


def path_learner(
    scene: Scene,
    seeds: Sequence[int],
    settings: ExperimentSettings,
    tick: Callable[[], object] = lambda: None,
) -> PathLearner:
    """The paths service's learner after the confirmed tracks of ``seeds``' trials through the real
    pipeline (seeds apart from the evaluated ones)."""
    learner = PathLearner()
    for seed in seeds:
        for tracks, _ in pipeline_tracks(scene, seed, settings.duration_s):
            learner.on_tracks(tracks)
        for track_id in list(learner.open):
            learner.finish(track_id)  # the trial is over: each of its tracks ended
        tick()
    return learner


def learn_paths(
    scene: Scene,
    seeds: Sequence[int],
    settings: ExperimentSettings,
    tick: Callable[[], object] = lambda: None,
) -> PathSet:
    """The site's paths as the paths service learns them from ``seeds``' trials (``path_learner``)."""
    return path_learner(scene, seeds, settings, tick).paths()


def lidar_first_cue(
    scene: Scene,
    seed: int,
    ped: int,
    other: int,
    settings: ExperimentSettings,
    paths: PathSet | None = None,
) -> float | None:
    """(B): when the pedestrian's headset first renders the counterpart, through the real pipeline."""
    stage = HazardStage()
    stage.on_transform(_calibrated(WEARER, "site"))  # the wearer's SLAM frame is the site frame here
    if paths is not None:
        stage.on_paths(paths)
    for tracks, trajectories in pipeline_tracks(scene, seed, settings.duration_s):
        t = tracks.stamp_s
        ped_c, ped_v, ped_h = trajectories[ped].state(np.array([t]), scene.ground)
        oth_c, _, _ = trajectories[other].state(np.array([t]), scene.ground)
        confirmed = [tr for tr in tracks.tracks if tr.state != "tentative"]
        if not confirmed:
            continue
        eye = ped_c[0] + np.array([0.0, 0.0, 0.7])
        stage.place(WEARER, t, tuple(eye), tuple(ped_v[0]), float(ped_h[0]), settings.headset_fov_deg)
        hazards = stage.update(tracks, t)
        positions = np.array([tr.position_m for tr in confirmed])
        near_other = np.hypot(*(positions[:, :2] - oth_c[0, :2]).T)
        k = int(np.argmin(near_other))
        if near_other[k] > 2.0 or hazards is None:
            continue
        rows = headset_rows(hazards, WEARER)
        mine = [r for r in rows if hazards.targets[int(r["target"])].id == confirmed[k].track_id]
        if mine and alerts(settings, CUES[mine[0]["cue"]], RISKS[mine[0]["risk"]]):
            return t + settings.pipeline_latency_s
    return None


WEARER = "wearer"


def _calibrated(headset: str, frame: str) -> FrameTransform:
    quality = TransformQuality(rmse_m=0.0, samples=0, path_length_m=0.0, mode="4dof")
    return FrameTransform(
        stamp_s=0.0,
        frame_id=frame,
        headset_id=headset,
        source_frame="site",
        status="calibrated",
        quality=quality,
    )


def run_trial(
    scene: Scene, seed: int, condition: str, settings: ExperimentSettings
) -> tuple[float | None, float | None]:
    """(pedestrian TTC, other party TTC) at each one's awareness, for one seeded trial."""
    result = trial_result(scene, seed, condition, settings)
    return result.pedestrian_ttc_s, result.other_ttc_s


def trial_result(
    scene: Scene, seed: int, condition: str, settings: ExperimentSettings, paths: PathSet | None = None
) -> TrialResult:
    """One seeded trial of one condition, with where each party became aware; ``paths``: the site's
    learned paths, for the hazards of condition B."""
    ped_id, other_id = scene.conflicts[0]
    ids = [a.id for a in scene.agents]
    ped_i, other_i = ids.index(ped_id), ids.index(other_id)
    trajectories = trial(scene, seed)
    crossing = path_crossing(trajectories[ped_i], trajectories[other_i])
    if crossing is None:
        raise ValueError(f"the paths of {ped_id} and {other_id} in {scene.name} do not cross")
    point, ped_stop, other_stop = crossing
    other_kind = trajectories[other_i].agent.kind
    ped = Party(trajectories[ped_i], settings.max_decel_mps2)
    other = Party(
        trajectories[other_i], settings.car_decel_mps2 if other_kind == "car" else settings.max_decel_mps2
    )
    boxes = [s for s in scene.static if isinstance(s, StaticBox)]
    b_aware = lidar_first_cue(scene, seed, ped_i, other_i, settings, paths) if condition == "B" else None
    half_fov = np.radians(settings.human_fov_deg) / 2

    def sees(p: Party, q: Party) -> bool:
        pp, hp = p.pose()
        qp, _ = q.pose()
        rel = qp - pp
        angle = abs(np.arctan2(hp[0] * rel[1] - hp[1] * rel[0], hp @ rel))
        return bool(angle <= half_fov and not any(_segment_hits_box(pp, qp, b) for b in boxes))

    # (C): both parties wear headsets in one group whose frame is the site; the stage's teammate path.
    stage = HazardStage()
    names = {id(ped): "ped", id(other): "other"}
    for name in names.values():
        stage.on_group_command(
            GroupCommand(stamp_s=0.0, frame_id="g", group_id="g", headset_id=name, action="join")
        )
        stage.on_group_transform(_calibrated(name, "site").model_copy(update={"group_id": "g"}))

    def share(t: float) -> None:
        """Both parties' shared poses and headsets at ``t``, then the stage's hazards of that moment."""
        for p in (ped, other):
            pp, hp = p.pose()
            velocity = (*(hp * p.v), 0.0)
            name = names[id(p)]
            stage.on_shared_pose(
                SharedPose(
                    stamp_s=t, frame_id="site", group_id="g", headset_id=name,
                    position_m=(*pp, 1.0), orientation_xyzw=(0.0, 0.0, 0.0, 1.0), velocity_mps=velocity,
                )
            )  # fmt: skip
            stage.place(
                name, t, (*pp, 1.6), velocity, float(np.arctan2(hp[1], hp[0])), settings.headset_fov_deg
            )

    def rendered(p: Party, hazards: SiteHazards | None) -> bool:
        if hazards is None:
            return False
        rows = headset_rows(hazards, names[id(p)])
        return any(alerts(settings, CUES[r["cue"]], RISKS[r["risk"]]) for r in rows)

    def become_aware(p: Party, q: Party, t: float) -> None:
        pp, hp = p.pose()
        qp, hq = q.pose()
        ttc_p, _ = ttc_pair(pp, hp * p.v, qp, hq * q.v, point)
        p.aware_at, p.aware_where, p.ttc = t, pp, ttc_p
        # DRAC = v² / (2 d_EIP), d_EIP = TTC · v: the braking that would just stop it at the EIP
        p.drac = p.v / (2.0 * ttc_p) if ttc_p is not None and ttc_p > 0 else None
        p.react_at = t + settings.perception_reaction_s

    # The conflict area: the crossing, as far out along each path as half the party's own length and
    # half the other's width (where their bodies can touch); PET is from the first one's back leaving
    # it to the second one's front entering it.
    ped_size, other_size = trajectories[ped_i].agent.size, trajectories[other_i].agent.size
    reach = {
        id(ped): (ped_stop, ped_size[0] / 2 + other_size[1] / 2),
        id(other): (other_stop, other_size[0] / 2 + ped_size[1] / 2),
    }

    def passage(p: Party, t: float) -> None:
        at, margin = reach[id(p)]
        if p.entered_at is None and p.s >= at - margin:
            p.entered_at = t
        if p.left_at is None and p.s >= at + margin:
            p.left_at = t

    def resume(p: Party, q: Party, t: float) -> None:
        """A party that stopped to yield goes on once the other has left the conflict area, or once both
        have stood a second: the one standing in the area first (it blocks it), else the pedestrian (the
        car yields to it)."""
        if p.resumed_at is not None or p.react_at is None or p.v > 0.0 or t < p.react_at:
            return
        inside = {id(x): x.entered_at is not None and x.left_at is None for x in (p, q)}
        both_stand = q.v == 0.0 and q.react_at is not None and t - p.react_at > 1.0
        first = inside[id(p)] or (p is ped and not inside[id(q)])
        if q.left_at is not None or (both_stand and first):
            p.resumed_at = t

    t = 0.0
    while t < settings.duration_s:
        # a party that yields stops short of the conflict area, its front stop_short_m before it
        ped.step(t, settings.dt_s, ped_stop - reach[id(ped)][1] - settings.stop_short_m)
        other.step(t, settings.dt_s, other_stop - reach[id(other)][1] - settings.stop_short_m)
        t += settings.dt_s
        for p, q in ((ped, other), (other, ped)):
            passage(p, t)
            resume(p, q, t)
        hazards = None
        if condition == "C":
            share(t)
            hazards = stage.update(None, t, idle=True)
        for p, q, is_ped in ((ped, other, True), (other, ped, False)):
            if p.aware_at is not None or p.entered_at is not None:
                continue  # aware already, or in the conflict area: too late to be warned of it
            if condition == "A" or (condition == "B" and not is_ped):
                aware = sees(p, q)
            elif condition == "B":
                aware = b_aware is not None and t >= b_aware
            else:
                aware = rendered(p, hazards)
            if aware:
                become_aware(p, q, t)

    def awareness(p: Party) -> tuple[float, np.ndarray] | None:
        return None if p.aware_at is None or p.aware_where is None else (p.aware_at, p.aware_where)

    first, second = sorted((ped, other), key=lambda p: np.inf if p.left_at is None else p.left_at)
    # 0 when the second entered before the first had left: both in the area at once (a collision here)
    pet = (
        max(0.0, second.entered_at - first.left_at)
        if first.left_at is not None and second.entered_at is not None
        else None
    )
    missed = ped.aware_at is None and conflicting(trajectories[ped_i], trajectories[other_i], scene, settings)
    return TrialResult(
        ped.ttc, other.ttc, awareness(ped), awareness(other), point, missed, pet, ped.drac, other.drac
    )


CONFLICT_M = 3.0  # the parties of a trial are in conflict when, nobody reacting, they come this close


def conflicting(a: Trajectory, b: Trajectory, scene: Scene, settings: ExperimentSettings) -> bool:
    """Whether the two would come within ``CONFLICT_M`` of each other if neither reacted (a seed's
    speeds can have one pass well before the other arrives: no conflict to miss)."""
    times = np.arange(0.0, settings.duration_s, settings.dt_s)
    pa, _, _ = a.state(times, scene.ground)
    pb, _, _ = b.state(times, scene.ground)
    return bool(np.hypot(*(pa[:, :2] - pb[:, :2]).T).min() <= CONFLICT_M)


def evaluate(
    scenes: dict[str, Scene],
    trials: int,
    seed: int,
    settings: ExperimentSettings,
    details: dict[str, dict[str, list[TrialResult]]] | None = None,
    tick: Callable[[], object] = lambda: None,
    paths: dict[str, PathSet] | None = None,
) -> dict[str, object]:
    """Table I per scene; ``details`` (if given) receives every trial's result, for plotting; ``tick`` is
    called after each trial (a progress bar's step); ``paths``: each scene's learned paths, for B."""
    report: dict[str, object] = {}
    for name, scene in scenes.items():
        rows: dict[str, dict[str, object]] = {}
        per_condition: dict[str, list[tuple[float | None, float | None]]] = {}
        for condition in CONDITIONS:
            full = []
            scene_paths = (paths or {}).get(name)
            for k in range(trials):
                full.append(trial_result(scene, seed + k, condition, settings, scene_paths))
                tick()
            if details is not None:
                details.setdefault(name, {})[condition] = full
            results = [(r.pedestrian_ttc_s, r.other_ttc_s) for r in full]
            per_condition[condition] = results
            ped = np.array([r[0] for r in results if r[0] is not None])
            oth = np.array([r[1] for r in results if r[1] is not None])
            paper = PAPER_TABLE_I.get(name, {}).get(condition)
            rows[condition] = {
                "pedestrian_ttc_mean_s": round(float(ped.mean()), 3) if len(ped) else None,
                "pedestrian_ttc_sd_s": round(float(ped.std(ddof=1)), 3) if len(ped) > 1 else None,
                "other_ttc_mean_s": round(float(oth.mean()), 3) if len(oth) else None,
                "other_ttc_sd_s": round(float(oth.std(ddof=1)), 3) if len(oth) > 1 else None,
                "trials_with_pedestrian_ttc": len(ped),
                "trials_with_other_ttc": len(oth),
                "paper_pedestrian_ttc_mean_s": paper[0] if paper else None,
                "paper_other_ttc_mean_s": paper[1] if paper else None,
                "missed_conflicts": sum(r.missed for r in full),
                "pet_mean_s": _mean([r.pet_s for r in full]),
                "pet_trials": sum(r.pet_s is not None for r in full),
                "collisions": sum(r.pet_s == 0.0 for r in full),
                "drac_mean_mps2": _mean([r.pedestrian_drac_mps2 for r in full]),
                "other_drac_mean_mps2": _mean([r.other_drac_mps2 for r in full]),
            }
        for condition in ("B", "C"):
            gains_p = [
                c[0] - a[0]
                for a, c in zip(per_condition["A"], per_condition[condition], strict=True)
                if a[0] is not None and c[0] is not None
            ]
            gains_o = [
                c[1] - a[1]
                for a, c in zip(per_condition["A"], per_condition[condition], strict=True)
                if a[1] is not None and c[1] is not None
            ]
            rows[condition]["pedestrian_lead_gained_s"] = (
                round(float(np.mean(gains_p)), 3) if gains_p else None
            )
            rows[condition]["other_lead_gained_s"] = round(float(np.mean(gains_o)), 3) if gains_o else None
        report[name] = rows
    return report


def _mean(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return round(float(np.mean(known)), 3) if known else None
