"""``arcas eval-calibration --advio DIR``: the calibration core against real AR tracking (ADVIO).

For each ``advio-NN/``: the phone's ARKit poses (and, as a second device, ARCore's) play a headset's
poses in its own SLAM frame; the ground truth plays the LiDAR track of the wearer (10 Hz, σ = 5 cm, in
a random gravity-aligned site frame), with three other walkers' tracks as distractors (other stretches
of the same ground truth, shifted a few metres). The calibration core runs through the whole sequence,
message by message in time order, as it does live.

What is measured is what the wearer would see: the **placement error**, the headset's position mapped
into the site frame with the transform in force, against where it truly was, at every pose (20 Hz),
split by the state the core reports. Beside it, on the same poses:

- the **oracle**: the best 4-DoF fit of the true pairs over the 10 s ending at that pose (the limit of
  the data: ARKit and the truth are not rigidly related even over seconds);
- **calibrate once** (the paper's procedure): one 4-DoF fit on the first 10 s of walking after tracking
  starts, kept for the whole sequence.

Conventions, checked against the files (``tests/test_advio.py``): y is up in all three; quaternions are
stored w first; the ground truth is a mirror image of ARKit/ARCore (a left-handed frame: x negated
makes it right-handed; a 4-DoF fit over 8 s leaves 0.27 m rms with it, 0.47 m without, on advio-02);
ARKit reports exactly (0, 0, 0) before tracking starts. Everything here is converted to the project's
frames: right-handed, z up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from services.calibration.core import CalibrationConfig, CalibrationCore
from shared.alignment import RigidTransform
from shared.errors import DataFileError
from shared.schemas import Box, FrameTransform, HeadsetPose, Track, TrackList

TRACK_HZ = 10.0
TRACK_SIGMA_M = 0.05
SAMPLE_HZ = 20.0  # poses at which the placement is measured
ORACLE_WINDOW_S = 10.0
ONCE_WALK_S = 10.0
WARMUP_S = 20.0  # calibrated_share counts after this
FEASIBLE_ORACLE_P50_M = 0.5
WRONG_M = 0.5
TRUSTED_M = 0.25
DEVICES = {"arkit": "iphone/arkit.csv", "arcore": "pixel/arcore.csv"}
BOX_HEIGHT_M = 1.75
DISTRACTORS = 3
# y up (ARKit, ARCore) to z up, right-handed: a quarter turn about x
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_MIRROR_X = np.diag([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class PoseTrack:
    """Timed poses in a right-handed z-up frame: ``t`` (N,), ``p`` (N, 3), ``q`` (N, 4) xyzw."""

    t: np.ndarray
    p: np.ndarray
    q: np.ndarray

    def position(self, t: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(t, self.t, self.p[:, k]) for k in range(3)], axis=1)


def read_poses(path: Path, mirrored: bool = False) -> PoseTrack:
    """An ADVIO pose file (``t, x, y, z, qw, qx, qy, qz``, y up) in z-up right-handed coordinates;
    ``mirrored``: the ground truth's left-handed frame, x negated first."""
    try:
        raw = np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise DataFileError(
            path, None, f"not an ADVIO pose file (t, x, y, z, qw, qx, qy, qz): {exc}"
        ) from exc
    if raw.shape[1] != 8 or not len(raw):
        raise DataFileError(path, None, f"{raw.shape[1]} columns, an ADVIO pose file has 8")
    order = np.argsort(raw[:, 0], kind="stable")
    raw = raw[order]
    convert = _Y_UP_TO_Z_UP @ (_MIRROR_X if mirrored else np.eye(3))
    rotation = Rotation.from_quat(raw[:, [5, 6, 7, 4]])  # stored w first
    # a change of frame C: positions C p, orientations C R C⁻¹ (proper even for the mirror: det C² = 1)
    matrices = convert @ rotation.as_matrix() @ np.linalg.inv(convert)
    return PoseTrack(raw[:, 0], raw[:, 1:4] @ convert.T, Rotation.from_matrix(matrices).as_quat())


def fit_4dof(a: np.ndarray, b: np.ndarray) -> RigidTransform:
    """The yaw + translation that best maps points ``a`` onto ``b`` (N, 3), least squares."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    da, db = a[:, :2] - ca[:2], b[:, :2] - cb[:2]
    s = float(np.sum(da[:, 0] * db[:, 1] - da[:, 1] * db[:, 0]))
    c = float(np.sum(da[:, 0] * db[:, 0] + da[:, 1] * db[:, 1]))
    yaw = np.arctan2(s, c)
    rotation = RigidTransform.from_yaw(yaw, [0.0, 0.0, 0.0]).rotation
    return RigidTransform(rotation, cb - rotation @ ca)


def _track(track_id: int, point: np.ndarray) -> Track:
    centre = point.copy()
    centre[2] += CalibrationConfig().eye_below_top_m - BOX_HEIGHT_M / 2  # the eye is below the box top
    return Track.model_construct(
        track_id=track_id,
        state="confirmed",
        object_class="pedestrian",
        class_confidence=0.9,
        score=1.0,
        position_m=tuple(centre.tolist()),
        velocity_mps=(0.0, 0.0, 0.0),
        covariance=np.eye(6) * TRACK_SIGMA_M**2,
        box=Box.model_construct(
            center_m=tuple(centre.tolist()), size_m=(0.5, 0.5, BOX_HEIGHT_M), yaw_rad=0.0
        ),
        age_s=10.0,
        hits=100,
        misses=0,
    )


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


@dataclass
class _Samples:
    """Per measured pose: time, state, placement error, reported uncertainty, oracle and once errors."""

    t: list[float]
    state: list[str]
    error: list[float]
    reported: list[float]
    oracle: list[float]
    once: list[float]
    tilt_deg: float = 0.0
    first_calibrated_s: float | None = None
    recalibrations: int = 0
    final_state: str = "uncalibrated"
    wearer_track_id: int = -1  # the LiDAR track id the wearer has in this run
    ego_track_ids: set[int] = field(default_factory=set)  # every track the core took for the wearer
    # why the core was not calibrated: the reason of every refusing message (about one per attempt,
    # each second), by its kind (the text before the first colon)
    refusals: dict[str, int] = field(default_factory=dict)


def run_device(sequence: Path, device: str, seed: int, config: CalibrationConfig | None = None) -> _Samples:
    """One device of one sequence through the calibration core."""
    truth = read_poses(sequence / "ground-truth" / "pose.csv", mirrored=True)
    phone = read_poses(sequence / DEVICES[device])
    rng = np.random.default_rng([seed, int(sequence.name.split("-")[-1]), list(DEVICES).index(device)])
    site_from_truth = RigidTransform.from_yaw(rng.uniform(-np.pi, np.pi), [*rng.uniform(-30, 30, 2), 0.0])
    start = max(truth.t[0], phone.t[0])
    end = min(truth.t[-1], phone.t[-1])
    tracking = phone.t[np.any(phone.p != 0, axis=1)]
    tracking_from = float(tracking[0]) if len(tracking) else end

    # the LiDAR side: the wearer and three distractors (the same walk, other times, a few metres aside)
    track_t = np.arange(start, end, 1.0 / TRACK_HZ)
    wearer = site_from_truth.apply(truth.position(track_t))
    others = []
    duration = end - start
    for k in range(DISTRACTORS):
        shift_s = duration * (k + 1) / (DISTRACTORS + 1)
        shifted_t = start + (track_t - start + shift_s) % duration
        aside = np.r_[
            rng.uniform(2.0, 5.0) * np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a)]), 0
        ]
        others.append(site_from_truth.apply(truth.position(shifted_t)) + aside)
    events: list[tuple[float, HeadsetPose | TrackList]] = []
    ids = rng.permutation(DISTRACTORS + 1)  # the wearer is not always track 1
    for i, t in enumerate(track_t):
        points = [wearer[i], *(o[i] for o in others)]
        noisy = [p + rng.normal(0.0, TRACK_SIGMA_M, 3) for p in points]
        tracks = [_track(int(ids[j]) + 1, noisy[j]) for j in range(len(points))]
        events.append(
            (
                float(t),
                TrackList.model_construct(stamp_s=float(t), frame_id="site", tracks=tracks, sensors=[]),
            )
        )
    keep = (phone.t >= start) & (phone.t <= end)
    for t, p, q in zip(phone.t[keep].tolist(), phone.p[keep], phone.q[keep], strict=True):
        events.append(
            (
                t,
                HeadsetPose.model_construct(
                    stamp_s=t,
                    frame_id="hs",
                    headset_id="hs",
                    position_m=tuple(p.tolist()),
                    orientation_xyzw=tuple(q.tolist()),
                    tracking_state="tracking",
                    slam_session_id="s1",
                    device_stamp_s=t,
                    fov_deg=106.0,
                ),
            )
        )
    events.sort(key=lambda e: e[0])

    # calibrate once: the first ONCE_WALK_S of tracking
    once_t = np.arange(tracking_from + 1.0, min(tracking_from + 1.0 + ONCE_WALK_S, end), 0.1)
    once = (
        fit_4dof(phone.position(once_t), site_from_truth.apply(truth.position(once_t)))
        if len(once_t) > 2
        else None
    )

    core = CalibrationCore(config or CalibrationConfig())
    out = _Samples([], [], [], [], [], [], wearer_track_id=int(ids[0]) + 1)
    status = "uncalibrated"
    current: FrameTransform | None = None  # the latest transform with a quality: what hazards would hold
    inverse: RigidTransform | None = None
    next_sample = start
    for t, message in events:
        outputs = core.on_pose(message) if isinstance(message, HeadsetPose) else core.on_tracks(message)
        for transform in outputs:
            if transform.status == "calibrated" and status != "calibrated":
                out.recalibrations += 1
                if out.first_calibrated_s is None:
                    out.first_calibrated_s = t - start
            status = transform.status
            if transform.failure_reason and transform.status != "calibrated":
                kind = transform.failure_reason.split(":")[0]
                out.refusals[kind] = out.refusals.get(kind, 0) + 1
            if transform.quality is not None:
                current = transform
                if transform.quality.ego_track_id is not None:
                    out.ego_track_ids.add(transform.quality.ego_track_id)
                headset_from_site = RigidTransform.from_quaternion(
                    transform.rotation_xyzw, transform.translation_m
                )
                inverse = headset_from_site.inverse()
                z = headset_from_site.rotation[:, 2]
                out.tilt_deg = max(out.tilt_deg, float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0)))))
        if not isinstance(message, HeadsetPose) or t < next_sample:
            continue
        next_sample = t + 1.0 / SAMPLE_HZ
        true_site = site_from_truth.apply(truth.position(np.array([t])))[0]
        device_p = np.asarray(message.position_m)
        out.t.append(t - start)
        out.state.append(status)
        out.error.append(
            float(np.linalg.norm(inverse.apply(device_p) - true_site)) if inverse else float("nan")
        )
        quality = current.quality if current is not None else None
        if quality is None:
            out.reported.append(float("nan"))
        else:  # the uncertainty the core reports; a core without one (before FrameTransform v2): its residual
            uncertainty = getattr(quality, "uncertainty_m", None)
            out.reported.append(uncertainty if uncertainty is not None else quality.rmse_m)
        window = np.arange(max(tracking_from, t - ORACLE_WINDOW_S), t, 0.1)
        if len(window) >= 20:
            oracle = fit_4dof(phone.position(window), site_from_truth.apply(truth.position(window)))
            out.oracle.append(float(np.linalg.norm(oracle.apply(device_p) - true_site)))
        else:
            out.oracle.append(float("nan"))
        out.once.append(float(np.linalg.norm(once.apply(device_p) - true_site)) if once else float("nan"))
    out.final_state = status
    return out


def _summary(samples: list[_Samples]) -> dict[str, float]:
    err, oracle, once, reported, state, t = [], [], [], [], [], []
    for s in samples:
        err += s.error
        oracle += s.oracle
        once += s.once
        reported += s.reported
        state += s.state
        t += s.t
    e, o, n, r = (np.array(v) for v in (err, oracle, once, reported))
    calibrated = np.array(state) == "calibrated"
    after = np.array(t) >= WARMUP_S
    ok_o = np.isfinite(o)
    cal = calibrated & np.isfinite(e)
    covers = cal & (e <= r)
    wrong = cal & (e > WRONG_M) & (r < TRUSTED_M)
    return {
        "placement_p50_m": _percentile(e[cal].tolist(), 50),
        "placement_p95_m": _percentile(e[cal].tolist(), 95),
        "oracle_p50_m": _percentile(o[ok_o].tolist(), 50),
        "oracle_p95_m": _percentile(o[ok_o].tolist(), 95),
        "once_placement_p95_m": _percentile(n[np.isfinite(n)].tolist(), 95),
        "calibrated_share": float(calibrated[after].mean()) if after.any() else 0.0,
        "uncertainty_covers_share": float(covers.sum() / cal.sum()) if cal.any() else float("nan"),
        "wrong_trusted_share": float(wrong.sum() / cal.sum()) if cal.any() else float("nan"),
        "max_tilt_deg": max(s.tilt_deg for s in samples),
    }


def _merged(counts: list[dict[str, int]]) -> dict[str, int]:
    merged: dict[str, int] = {}
    for c in counts:
        for kind, n in c.items():
            merged[kind] = merged.get(kind, 0) + n
    return dict(sorted(merged.items(), key=lambda item: -item[1]))


def evaluate_advio(
    folder: Path,
    seed: int = 1,
    devices: tuple[str, ...] = tuple(DEVICES),
    config: CalibrationConfig | None = None,
    tick: Callable[[], object] = lambda: None,
) -> dict[str, object]:
    """Every sequence of ``folder`` with each of ``devices``; ``tick`` is called after each run."""
    sequences = sorted(p for p in folder.glob("advio-*") if p.is_dir())
    if not sequences:
        raise DataFileError(folder, None, "no advio-NN folders")
    per_sequence: dict[str, dict[str, object]] = {}
    everything: list[_Samples] = []
    feasible: list[_Samples] = []
    for seq in sequences:
        runs = []
        for device in devices:
            if (seq / DEVICES[device]).is_file():
                runs.append(run_device(seq, device, seed, config))
                tick()
        summary: dict[str, object] = dict(_summary(runs))
        summary["first_calibrated_s"] = min(
            (r.first_calibrated_s for r in runs if r.first_calibrated_s is not None), default=None
        )
        summary["recalibrations"] = sum(r.recalibrations for r in runs)
        summary["final_state"] = {device: r.final_state for device, r in zip(devices, runs, strict=False)}
        summary["refusals"] = _merged([r.refusals for r in runs])
        per_sequence[seq.name] = summary
        everything += runs
        if float(summary["oracle_p50_m"]) < FEASIBLE_ORACLE_P50_M:  # type: ignore[arg-type]
            feasible += runs
    total: dict[str, object] = dict(_summary(everything))
    total["refusals"] = _merged([r.refusals for r in everything])
    total["calibrated_share_feasible"] = _summary(feasible)["calibrated_share"] if feasible else float("nan")
    return {"sequences": per_sequence, "total": total}
