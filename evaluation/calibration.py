"""``arcas eval-calibration``: the calibration and group-sync cores on seeded walks with known transforms.

Each seed draws a gravity-aligned SLAM frame (random yaw, translation within ±20 m, floor offset within
±0.3 m), a wearer height and eye depth below the head top, and a 15 s walk (L-shaped or an S-curve,
1.1-1.6 m/s with a varying pace). Tracks are the walk at 10 Hz with σ = 3 cm (box height σ = 2 cm),
headset poses the wearer's eye in the SLAM frame at 72 Hz with σ = 1 cm. The cases change one thing
each: ``outliers`` (10 % of track samples off by 0.5-2 m), ``clock_offset`` (headset stamps 200 ms
late), ``five_walkers`` (four more walkers nearby), and ``multi_headset`` (two headsets anchored at a
reference point, moved together for 11 s, then apart; the error is the member's frame error at its own
positions, the part of a shared pose the alignment is responsible for). Messages go through the same
cores the services run, in time order, as fast as they compute.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from services.calibration.core import CalibrationConfig, CalibrationCore
from services.multi_headset_sync.core import MultiHeadsetCore, SyncConfig
from shared.alignment import RigidTransform, rotation_angle_deg
from shared.schemas import Box, FrameTransform, GroupCommand, HeadsetPose, Track, TrackList

CASES = ("clean", "outliers", "clock_offset", "five_walkers", "multi_headset")
WALK_S = 15.0
POSE_HZ = 72.0
TRACK_HZ = 10.0
TRACK_SIGMA_M = 0.03
SLAM_SIGMA_M = 0.01


@dataclass(frozen=True)
class Walk:
    times: np.ndarray
    xy: np.ndarray
    heading: np.ndarray

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.clip(t, self.times[0], self.times[-1])
        x = np.interp(t, self.times, self.xy[:, 0])
        y = np.interp(t, self.times, self.xy[:, 1])
        return np.c_[x, y], np.interp(t, self.times, np.unwrap(self.heading))


def random_walk(
    rng: np.random.Generator, start: np.ndarray, duration: float, kind: str | None = None
) -> Walk:
    """An L-shaped walk (a turn of 70-110° part way) or an S-curve, at a varying pace."""
    kind = kind or str(rng.choice(["L", "S"]))
    dt = 1.0 / 720.0
    times = np.arange(0.0, duration + dt, dt)
    speed = rng.uniform(1.1, 1.6) * (1.0 + 0.12 * np.sin(2 * np.pi * times / rng.uniform(2.0, 4.0)))
    h0 = rng.uniform(-np.pi, np.pi)
    if kind == "L":
        turn_at = rng.uniform(0.35, 0.6) * duration
        turn = np.radians(rng.uniform(70, 110)) * rng.choice([-1, 1])
        # A turn over 1.5 s, as people walk an L, not a sharp corner.
        heading = h0 + turn * np.clip((times - turn_at) / 1.5, 0.0, 1.0)
    else:
        heading = h0 + np.radians(rng.uniform(35, 60)) * np.sin(2 * np.pi * times / rng.uniform(8.0, 12.0))
    steps = np.c_[np.cos(heading), np.sin(heading)] * (speed * dt)[:, None]
    xy = start + np.vstack([np.zeros(2), np.cumsum(steps[:-1], axis=0)])
    return Walk(times, xy, heading)


def random_slam_frame(rng: np.random.Generator) -> RigidTransform:
    """Site -> SLAM frame of a gravity-aligned headset: yaw, horizontal translation, a floor offset."""
    return RigidTransform.from_yaw(
        rng.uniform(-np.pi, np.pi), [*rng.uniform(-20, 20, 2), rng.uniform(-0.3, 0.3)]
    )


def _track(track_id: int, position: np.ndarray, height: float) -> Track:
    return Track(
        track_id=track_id,
        state="confirmed",
        object_class="pedestrian",
        class_confidence=0.9,
        position_m=tuple(position.tolist()),
        velocity_mps=(0.0, 0.0, 0.0),
        covariance=np.eye(6) * 0.01,
        box=Box(center_m=tuple(position.tolist()), size_m=(0.5, 0.5, height), yaw_rad=0.0),
        age_s=1.0,
        hits=10,
        misses=0,
    )


def _pose(
    headset_id: str, stamp: float, position: np.ndarray, yaw: float, session: str = "s1"
) -> HeadsetPose:
    x, y, z, w = Rotation.from_euler("z", yaw).as_quat()
    return HeadsetPose(
        stamp_s=stamp,
        frame_id=headset_id,
        headset_id=headset_id,
        position_m=tuple(position.tolist()),
        orientation_xyzw=(float(x), float(y), float(z), float(w)),
        slam_session_id=session,
        device_stamp_s=stamp,
    )


Event = tuple[float, HeadsetPose | TrackList]


def calibration_walk(case: str, seed: int, headset_id: str = "hs1") -> tuple[RigidTransform, list[Event]]:
    """The true site -> headset transform and the case's messages in time order (the ego is track 0)."""
    rng = np.random.default_rng([seed, CASES.index(case)])
    truth = random_slam_frame(rng)
    yaw_of_frame = float(np.arctan2(truth.rotation[1, 0], truth.rotation[0, 0]))
    height = rng.uniform(1.55, 1.95)
    eye_below_top = rng.uniform(0.09, 0.13)
    ego = random_walk(rng, rng.uniform(-8, 8, 2), WALK_S)
    walkers = [ego]
    if case == "five_walkers":
        walkers += [random_walk(rng, ego.xy[0] + rng.uniform(-6, 6, 2), WALK_S) for _ in range(4)]
    heights = [height] + [rng.uniform(1.5, 1.95) for _ in walkers[1:]]
    clock_offset = 0.2 if case == "clock_offset" else 0.0
    outlier_rate = 0.1 if case == "outliers" else 0.0

    events: list[Event] = []
    pose_t = np.arange(0.0, WALK_S, 1.0 / POSE_HZ)
    xy, hd = ego.at(pose_t)
    eye_site = np.c_[xy, np.full(len(xy), height - eye_below_top)]
    eye_slam = truth.apply(eye_site) + rng.normal(0.0, SLAM_SIGMA_M, eye_site.shape)
    for t, p, h in zip(pose_t, eye_slam, hd, strict=True):
        events.append((t + clock_offset, _pose(headset_id, t + clock_offset, p, h + yaw_of_frame)))
    track_t = np.arange(rng.uniform(0, 0.1), WALK_S, 1.0 / TRACK_HZ)
    positions = []
    for walk, h in zip(walkers, heights, strict=True):
        wxy, _ = walk.at(track_t)
        centre = np.c_[wxy, np.full(len(wxy), h / 2)] + rng.normal(0.0, TRACK_SIGMA_M, (len(wxy), 3))
        positions.append(centre)
    for k, t in enumerate(track_t):
        tracks = []
        for tid, (centre, h) in enumerate(zip(positions, heights, strict=True)):
            p = centre[k].copy()
            if rng.random() < outlier_rate:
                direction = rng.normal(size=3)
                direction[2] *= 0.2
                p += direction / np.linalg.norm(direction) * rng.uniform(0.5, 2.0)
            tracks.append(_track(tid, p, h + rng.normal(0.0, 0.02)))
        events.append((t, TrackList(stamp_s=t, frame_id="site", tracks=tracks)))
    events.sort(key=lambda e: e[0])
    return truth, events


def calibration_trial(case: str, seed: int) -> dict[str, float | bool]:
    truth, events = calibration_walk(case, seed)
    core = CalibrationCore(CalibrationConfig())
    last: FrameTransform | None = None
    first_calibrated_s: float | None = None
    for _, message in events:
        outputs = core.on_pose(message) if isinstance(message, HeadsetPose) else core.on_tracks(message)
        for out in outputs:
            if out.status == "calibrated":
                last = out
                first_calibrated_s = first_calibrated_s if first_calibrated_s is not None else out.stamp_s
    if last is None or last.quality is None:
        return {"ok": False}
    got = RigidTransform.from_quaternion(last.rotation_xyzw, last.translation_m)
    return {
        "ok": last.quality.ego_track_id == 0,
        "rot_err_deg": rotation_angle_deg(got.rotation, truth.rotation),
        "trans_err_m": float(np.linalg.norm(got.translation - truth.translation)),
        "calibrated_after_s": float(first_calibrated_s or 0.0),
        "rmse_m": last.quality.rmse_m,
    }


def multi_headset_trial(seed: int) -> dict[str, float | bool]:
    rng = np.random.default_rng([seed, CASES.index("multi_headset")])
    frames = {"p": random_slam_frame(rng), "j": random_slam_frame(rng)}
    yaws = {k: float(np.arctan2(f.rotation[1, 0], f.rotation[0, 0])) for k, f in frames.items()}
    eye = 1.65
    start = rng.uniform(-5, 5, 2)
    stand_s, together_s, apart_s = 1.0, 11.0, 10.0
    together = random_walk(rng, start, together_s)
    end_xy = together.xy[-1]
    apart = {
        "p": random_walk(rng, end_xy, apart_s),
        "j": random_walk(rng, end_xy + rng.uniform(-1, 1, 2), apart_s),
    }
    facing = {"p": together.heading[0], "j": together.heading[0] + np.radians(rng.uniform(-10, 10))}
    offset_at_anchor = {"p": np.zeros(2), "j": rng.uniform(-0.2, 0.2, 2)}

    def site_pose(who: str, t: float) -> tuple[np.ndarray, float]:
        if t < stand_s:
            return start + offset_at_anchor[who], facing[who]
        if t < stand_s + together_s:
            xy, hd = together.at(np.array([t - stand_s]))
            return xy[0], float(hd[0])
        xy, hd = apart[who].at(np.array([t - stand_s - together_s]))
        return xy[0], float(hd[0])

    core = MultiHeadsetCore(SyncConfig(groups={"team": ("p", "j")}))
    truth_j_to_p = frames["p"].compose(frames["j"].inverse())
    current: RigidTransform | None = None
    calibrated = False
    errors: list[float] = []
    anchored = False
    for t in np.arange(0.0, stand_s + together_s + apart_s, 1.0 / POSE_HZ):
        if not anchored and t >= stand_s - 0.2:
            core.on_command(
                GroupCommand(stamp_s=t, frame_id="team", group_id="team", headset_id="p", action="anchor")
            )
            anchored = True
        for who in ("p", "j"):
            xy, hd = site_pose(who, float(t))
            true_slam = frames[who].apply(np.array([xy[0], xy[1], eye]))
            noisy = true_slam + rng.normal(0.0, SLAM_SIGMA_M, 3)
            for out in core.on_pose(_pose(who, float(t), noisy, hd + yaws[who])):
                if isinstance(out, FrameTransform) and out.headset_id == "j":
                    current = RigidTransform.from_quaternion(out.rotation_xyzw, out.translation_m)
                    calibrated = out.status == "calibrated"
            if who == "j" and calibrated and current is not None:
                errors.append(float(np.linalg.norm(current.apply(true_slam) - truth_j_to_p.apply(true_slam))))
    if not errors:
        return {"ok": False}
    assert current is not None
    return {
        "ok": True,
        "pose_err_m": max(errors),
        "rot_err_deg": rotation_angle_deg(current.rotation, truth_j_to_p.rotation),
    }


def evaluate(
    seeds: list[int], tick: Callable[[], object] = lambda: None
) -> dict[str, dict[str, float | int]]:
    """Every case over ``seeds``; ``tick`` is called after each trial (a progress bar's step)."""
    report: dict[str, dict[str, float | int]] = {}
    for case in CASES:
        trials = []
        for s in seeds:
            trials.append(multi_headset_trial(s) if case == "multi_headset" else calibration_trial(case, s))
            tick()
        good = [t for t in trials if t["ok"]]
        entry: dict[str, float | int] = {"seeds": len(seeds), "failures": len(trials) - len(good)}
        if case == "multi_headset":
            entry["pose_err_m_max"] = round(
                max((float(t["pose_err_m"]) for t in good), default=float("nan")), 4
            )
        else:
            entry["rot_err_deg_max"] = round(
                max((float(t["rot_err_deg"]) for t in good), default=float("nan")), 4
            )
            entry["trans_err_m_max"] = round(
                max((float(t["trans_err_m"]) for t in good), default=float("nan")), 4
            )
            entry["calibrated_after_s_p50"] = round(
                float(np.median([float(t["calibrated_after_s"]) for t in good])) if good else float("nan"), 2
            )
        report[case] = entry
    return report
