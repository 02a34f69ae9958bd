"""Automatic LiDAR-to-headset calibration, pure: headset poses and track lists in, transforms out.

While a wearer walks, every candidate track is aligned with the headset's path (``shared.alignment``)
and the one with the clearly lowest residual is the wearer's own track (the paper assumed the first
target; at a real crossing it is rarely so). The LiDAR-side point of the wearer is the track's box top
less ``eye_below_top_m``, so the transform maps site coordinates to the headset's eye frame without a
height bias. After calibration the wearer is re-identified in every track list by the transformed
headset position; the residual is watched for drift, the pairs refine the transform, and a SLAM reset
(new session id or a jump in poses) starts a new walk. After a jump within one SLAM session the old
transform is held aside and checked against the LiDAR: if the transformed headset lands on one track
and stays on it for a second, the wearer moved and the frame did not (a SLAM relocalisation moves
the frame and fails the check), so it is used again; the walk goes on otherwise. Hazards are never
computed with it while it is being checked. Time is the messages' own stamps, so the same
core runs in the service and, faster than real time, in ``arcas eval-calibration``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from services.calibration.store import TransformStore
from shared.alignment import (
    Alignment,
    AlignmentLimits,
    AlignmentRefused,
    ModeChoice,
    RigidTransform,
    align_streams,
    interpolate,
    is_straight,
    msac_cost,
    path_length,
    robust_fit,
)
from shared.schemas import CalibrationCommand, FrameTransform, HeadsetPose, TrackList, TransformQuality
from shared.schemas.headset import EYE_BELOW_TOP_M, CalibrationStatus


@dataclass(frozen=True)
class CalibrationConfig:
    auto_start: bool = True  # a headset without a stored transform starts collecting on its first pose
    mode: ModeChoice = "auto"
    history_s: float = 40.0
    min_walk_s: float = 8.0
    max_collect_s: float = 90.0
    attempt_every_s: float = 1.0
    max_rmse_m: float = 0.4  # over the inliers; every pair's RMS becomes the reported uncertainty
    # the runner-up's identity cost (below) must be this many times the best's: with 2, ADVIO's advio-03
    # (ARCore) took a distractor (a stretch of the same walk, aside) where the phone's drift was larger
    # than the two stretches' difference
    ego_margin: float = 3.0
    min_track_overlap: float = 0.7
    eye_below_top_m: float = EYE_BELOW_TOP_M
    reid_gate_m: float = 0.6
    drift_threshold_m: float = 0.35
    drift_hold_s: float = 3.0
    jump_m: float = 1.0
    jump_within_s: float = 0.5
    verify_gate_m: float = 0.2  # after a jump: the median distance to the one matching track
    verify_for_s: float = 1.0
    verify_within_s: float = 4.0  # the held transform is given up after this
    # A track list this far in time from the newest headset pose is ignored: a walk is matched in time,
    # and a mis-stamped revolution (a poisoned sensor clock) must not be matched against it.
    max_track_age_s: float = 1.0
    max_headsets: int = 64  # headsets followed at once; a pose from one more is refused
    forget_after_s: float = 600.0  # a headset silent this long leaves the table (its transform stays stored)
    refine_every_s: float = 1.0  # a drifting frame moves the right transform by decimetres a second
    refine_pairs: int = 600
    # An AR headset's SLAM frame drifts (real ARKit: metres over a few hundred metres walked), so no one
    # rigid transform fits a long walk: a walk is solved over its latest ``solve_window_s``, and once
    # calibrated, when the pairs gathered no longer fit within ``rigid_rmse_m``, the transform is refitted
    # over the latest ``refine_window_s`` of the wearer's track
    solve_window_s: float = 12.0
    refine_window_s: float = 12.0
    rigid_rmse_m: float = 0.1  # every pair since calibration fits one transform this well: the frame is rigid
    min_inlier_share: float = 0.6  # fewer of the pairs within the inlier threshold: no consensus
    uncertainty_factor: float = 3.0  # uncertainty_m = this × the RMS residual (below)
    # ...over every pair, or over the pairs of the fit's last this many seconds if those are worse: a
    # drifting frame's window fit places the newest poses, the ones hazards are drawn at, worst
    uncertainty_recent_s: float = 1.0
    # A fit has consensus when ``min_inlier_share`` of its pairs are within ``consensus_m``: over a 12 s
    # window a real AR frame's drift leaves a third of the pairs of the right fit beyond the 0.4 m inlier
    # threshold (ADVIO), so the share is counted at twice it; the inliers still make the fit
    consensus_m: float = 0.8
    # a transform more uncertain than this places nothing (a hazard box a lane's width off, or worse, is
    # no hazard): the headset is told it is collecting instead
    max_uncertainty_m: float = 4.0
    min_uncertainty_m: float = 0.05
    # both frames are gravity aligned (a headset's SLAM frame is): a transform tilted more than this is
    # a wrong one, whatever its residual
    max_tilt_deg: float = 2.0
    # among several walkers, a straight stretch fits any other straight stretch walked at that pace (ADVIO:
    # transforms 50 m off, the ego taken from a distractor): while the window has not turned (horizontal
    # spread across / along under ``ego_turn_ratio``) the runner-up must cost ``straight_ego_margin`` times
    # the best, not ``ego_margin`` (a scooter beside a walker still differs by far more: its pace)
    ego_identity_m: float = 1.5  # the identity cost's cap: a person's scale, under a distractor's offset
    ego_turn_ratio: float = 0.15
    straight_ego_margin: float = 10.0
    full_refines: int = 3  # refinements after a calibration that redo the whole solve
    # a real AR frame's fit over a walk leaves 0.3-0.9 m (ADVIO, ARKit and ARCore against the truth): an
    # inlier is within 0.4 m, and what that costs in placement is reported as the uncertainty
    limits: AlignmentLimits = field(default_factory=lambda: AlignmentLimits(inlier_threshold_m=0.4))


@dataclass
class HeadsetCalibration:
    headset_id: str
    slam_session_id: str
    status: CalibrationStatus = "uncalibrated"
    poses: deque[tuple[float, np.ndarray]] = field(default_factory=deque)
    collect_start_s: float | None = None
    last_attempt_s: float = -np.inf
    progress: float = 0.0
    transform: RigidTransform | None = None
    quality: TransformQuality | None = None
    time_offset_s: float = 0.0
    failure_reason: str | None = None
    residuals: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=256))
    pairs: deque[tuple[np.ndarray, np.ndarray]] = field(default_factory=deque)  # (site eye point, headset)
    last_refine_s: float = -np.inf
    full_refines_left: int = 0
    last_pose: tuple[float, np.ndarray] | None = None
    pending: deque[tuple[float, dict[int, np.ndarray]]] = field(default_factory=lambda: deque(maxlen=64))
    # After a pose jump: (transform, quality, clock offset, since when) being checked, and the checks.
    held: tuple[RigidTransform, TransformQuality, float, float] | None = None
    held_checks: list[tuple[float, float]] = field(default_factory=list)


def eye_point(
    track_position: tuple[float, float, float], box_height_m: float, centre_z: float, eye_below_top_m: float
) -> np.ndarray:
    x, y, _ = track_position
    return np.array([x, y, centre_z + box_height_m / 2.0 - eye_below_top_m])


def site_transform_message(
    headset_id: str,
    transform: RigidTransform,
    *,
    stamp_s: float,
    slam_session_id: str | None,
    status: CalibrationStatus = "calibrated",
    progress: float = 1.0,
    quality: TransformQuality | None = None,
    failure_reason: str | None = None,
) -> FrameTransform:
    """The site -> headset transform as calibration publishes it on ``headsets/<id>/transform``."""
    return FrameTransform(
        stamp_s=stamp_s,
        frame_id=headset_id,
        headset_id=headset_id,
        source_frame="site",
        slam_session_id=slam_session_id,
        status=status,
        progress=min(max(progress, 0.0), 1.0),
        rotation_xyzw=transform.quaternion_xyzw(),
        translation_m=transform.translation_tuple(),
        quality=quality,
        failure_reason=failure_reason,
    )


class CalibrationCore:
    def __init__(self, config: CalibrationConfig | None = None, store: TransformStore | None = None) -> None:
        self.config = config or CalibrationConfig()
        self.store = store
        self.headsets: dict[str, HeadsetCalibration] = {}
        self.track_history: dict[int, deque[tuple[float, np.ndarray]]] = {}
        self.counters: dict[str, int] = {}
        self.newest_pose_s: float | None = None

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    # --- inputs -------------------------------------------------------------------------------------

    def on_pose(self, pose: HeadsetPose) -> list[FrameTransform]:
        out: list[FrameTransform] = []
        st = self.headsets.get(pose.headset_id)
        position = np.asarray(pose.position_m, dtype=np.float64)
        if st is None and len(self.headsets) >= self.config.max_headsets:
            self._forget_silent(pose.stamp_s)
            if len(self.headsets) >= self.config.max_headsets:
                self._count("headsets_refused")
                return out
        if st is None:
            st = self.headsets[pose.headset_id] = HeadsetCalibration(pose.headset_id, pose.slam_session_id)
            if not self._restore(st) and self.config.auto_start:
                self._start(st, pose.stamp_s)
            out.append(self.message(st, pose.stamp_s))
        elif pose.slam_session_id != st.slam_session_id:
            self._count("slam_resets")
            st.slam_session_id = pose.slam_session_id
            self._reset(st, pose.stamp_s, "slam_reset: a new SLAM session id")
            out.append(self.message(st, pose.stamp_s))
        elif st.last_pose is not None:
            dt = pose.stamp_s - st.last_pose[0]
            if (
                0 <= dt <= self.config.jump_within_s
                and np.linalg.norm(position - st.last_pose[1]) > self.config.jump_m
            ):
                self._count("pose_jumps")
                held = (
                    (st.transform, st.quality, st.time_offset_s, pose.stamp_s)
                    if st.transform is not None and st.quality is not None and st.status == "calibrated"
                    else None
                )
                self._reset(st, pose.stamp_s, "pose_jump: the headset jumped, its SLAM frame moved")
                if st.status == "collecting":
                    st.held, st.held_checks = held, []
                out.append(self.message(st, pose.stamp_s))
        if st.last_pose is not None and pose.stamp_s < st.last_pose[0]:
            self._count("poses_out_of_order")
            return out
        self.newest_pose_s = max(pose.stamp_s, self.newest_pose_s or pose.stamp_s)
        st.last_pose = (pose.stamp_s, position)
        if pose.tracking_state != "lost":
            st.poses.append((pose.stamp_s, position))
            while st.poses and st.poses[0][0] < pose.stamp_s - self.config.history_s:
                st.poses.popleft()
        return out

    def on_tracks(self, tracks: TrackList) -> list[FrameTransform]:
        now = tracks.stamp_s
        if self.newest_pose_s is not None and abs(now - self.newest_pose_s) > self.config.max_track_age_s:
            self._count("stale_tracks")
            return []
        current: dict[int, np.ndarray] = {}
        for track in tracks.tracks:
            if track.state == "tentative":
                continue
            point = eye_point(
                track.position_m, track.box.size_m[2], track.box.center_m[2], self.config.eye_below_top_m
            )
            current[track.track_id] = point
            self.track_history.setdefault(track.track_id, deque()).append((now, point))
        for tid in list(self.track_history):
            hist = self.track_history[tid]
            while hist and hist[0][0] < now - self.config.history_s:
                hist.popleft()
            if not hist:
                del self.track_history[tid]
        out: list[FrameTransform] = []
        for st in self.headsets.values():
            if st.held is not None and st.status == "collecting":
                out.extend(self._verify_held(st, now, current))
            if st.transform is not None and st.status in ("calibrated", "drifting"):
                out.extend(self._follow_ego(st, now, current))
            if (
                st.status in ("collecting", "drifting")
                and now - st.last_attempt_s >= self.config.attempt_every_s
            ):
                st.last_attempt_s = now
                out.extend(self._attempt(st, now))
        return out

    def on_command(self, command: CalibrationCommand) -> list[FrameTransform]:
        st = self.headsets.get(command.headset_id)
        if st is None:
            return []  # it has sent no pose yet; its first pose starts it
        now = command.stamp_s
        if command.action == "start":
            self._start(st, now)
        elif command.action == "cancel":
            st.collect_start_s = None
            st.status = "calibrated" if st.transform is not None else "uncalibrated"
        elif command.action == "reset":
            if self.store is not None:
                self.store.forget(st.headset_id)
            st.transform, st.quality = None, None
            self._start(st, now)
        return [self.message(st, now)]

    def snapshot(self, now: float) -> list[FrameTransform]:
        """The current state of every headset (republished periodically for late subscribers)."""
        if self.newest_pose_s is not None:  # silence is measured on the poses' clock, not this one
            self._forget_silent(self.newest_pose_s)
        return [self.message(st, now) for st in self.headsets.values()]

    def _forget_silent(self, now: float) -> None:
        for hid in [h for h, st in self.headsets.items() if self._silent(st, now)]:
            del self.headsets[hid]
            self._count("headsets_forgotten")

    def _silent(self, st: HeadsetCalibration, now: float) -> bool:
        return st.last_pose is not None and now - st.last_pose[0] > self.config.forget_after_s

    # --- lifecycle ----------------------------------------------------------------------------------

    def _restore(self, st: HeadsetCalibration) -> bool:
        if self.store is None:
            return False
        stored = self.store.load(st.headset_id, st.slam_session_id)
        if stored is None or stored.quality is None:
            return False
        st.transform = RigidTransform.from_quaternion(stored.rotation_xyzw, stored.translation_m)
        st.quality = stored.quality
        st.status, st.progress, st.failure_reason = "calibrated", 1.0, None
        self._count("restored")
        return True

    def _verify_held(
        self, st: HeadsetCalibration, now: float, current: dict[int, np.ndarray]
    ) -> list[FrameTransform]:
        """Use the transform held since a pose jump again once the LiDAR confirms it (module doc)."""
        assert st.held is not None
        cfg = self.config
        transform, quality, offset, since = st.held
        if now + offset - since > cfg.verify_within_s:  # since: a pose stamp, on the headset clock
            self._count("jump_refuted")
            st.held = None
            st.pending.clear()
            return []
        # as in _follow_ego: a track list is checked once the poses around its time are in
        st.pending.append((now, current))
        while st.poses and st.pending and st.pending[0][0] + offset <= st.poses[-1][0]:
            stamp, tracks = st.pending.popleft()
            distance = self._held_distance(st, transform, offset, stamp, tracks)
            if distance is not None:
                st.held_checks.append((stamp, distance))
        window = [(t, d) for t, d in st.held_checks if t >= now - cfg.verify_for_s * 1.5]
        if (
            len(window) >= 5
            and window[-1][0] - window[0][0] >= cfg.verify_for_s
            and all(np.isfinite(d) for _, d in window)
            and float(np.median([d for _, d in window])) <= cfg.verify_gate_m
        ):
            self._count("jump_verified")
            st.transform, st.quality, st.time_offset_s = transform, quality, offset
            st.status, st.progress, st.failure_reason = "calibrated", 1.0, None
            st.collect_start_s, st.held, st.held_checks = None, None, []
            st.residuals.clear()
            st.pending.clear()
            return [self.message(st, now)]
        return []

    def _headset_at(self, st: HeadsetCalibration, t: float) -> np.ndarray | None:
        """The headset position at headset time ``t``, between its poses (None: no pose near)."""
        recent = [(tp, p) for tp, p in list(st.poses)[-128:] if abs(tp - t) <= 1.0]
        if len(recent) < 2:
            return None
        values, valid = interpolate(
            np.array([tp for tp, _ in recent]),
            np.array([p for _, p in recent]),
            np.array([t]),
            self.config.limits.max_pair_gap_s,
        )
        return values[0] if valid[0] else None

    def _held_distance(
        self,
        st: HeadsetCalibration,
        transform: RigidTransform,
        offset: float,
        stamp: float,
        current: dict[int, np.ndarray],
    ) -> float | None:
        """Distance from the held transform's headset position to the one track near it (inf: none or
        several within reach)."""
        headset_point = self._headset_at(st, stamp + offset)
        if headset_point is None or not current:
            return None
        in_site = transform.inverse().apply(headset_point)
        dists = np.sort(np.linalg.norm(np.array(list(current.values())) - in_site, axis=1))
        unique = len(dists) == 1 or dists[1] > 2 * self.config.reid_gate_m
        return float(dists[0]) if unique else float("inf")

    def _start(self, st: HeadsetCalibration, now: float) -> None:
        st.held = None
        st.status = "collecting"
        st.collect_start_s = now
        st.progress = 0.0
        st.last_attempt_s = -np.inf
        st.poses.clear()

    def _reset(self, st: HeadsetCalibration, now: float, reason: str) -> None:
        st.transform, st.quality, st.pairs = None, None, deque()
        st.residuals.clear()
        st.pending.clear()
        st.last_pose = None
        if self._restore(st):
            return
        self._start(st, now)
        st.failure_reason = reason

    # --- collecting ---------------------------------------------------------------------------------

    def _attempt(self, st: HeadsetCalibration, now: float) -> list[FrameTransform]:
        cfg, limits = self.config, self.config.limits
        start = st.collect_start_s if st.collect_start_s is not None else now
        start = max(start, now - cfg.solve_window_s)
        walk = [(t, p) for t, p in st.poses if t >= start]
        if len(walk) < 2:
            return [self.message(st, now)]
        times = np.array([t for t, _ in walk])
        points = np.array([p for _, p in walk])
        duration = times[-1] - times[0]
        walked = path_length(points)
        st.progress = 0.95 * min(1.0, duration / cfg.min_walk_s, walked / limits.min_path_m)
        if duration < cfg.min_walk_s or walked < limits.min_path_m:
            return self._maybe_fail(st, now, "keep walking")
        candidates: list[tuple[int, np.ndarray, np.ndarray]] = []
        for tid, hist in self.track_history.items():
            ts = np.array([t for t, _ in hist])
            inside = (ts >= times[0]) & (ts <= times[-1])
            if inside.sum() < limits.min_samples:
                continue
            covered = ts[inside][-1] - ts[inside][0]
            if covered < cfg.min_track_overlap * duration:
                continue
            candidates.append(
                (tid, ts[inside], np.array([p for (_, p), ok in zip(hist, inside, strict=True) if ok]))
            )
        if not candidates:
            return self._maybe_fail(st, now, "no_ego_track: no track followed the walk")
        # Drifting, the wearer's track is known from the calibration before: identity is a property of
        # the whole walk, not of the last seconds the transform is solved over (ADVIO: a distractor's
        # stretch fitted a drifted window better than the wearer's own track, and the transform went
        # 50 m off). While that track is still seen, only it is solved on.
        known = st.quality.ego_track_id if st.status == "drifting" and st.quality is not None else None
        if any(tid == known for tid, _, _ in candidates):
            candidates = [c for c in candidates if c[0] == known]
        else:
            known = None
        straight = is_straight(points, replace(limits, straight_line_ratio=cfg.ego_turn_ratio))
        # Screen every candidate at zero clock offset, then search the offset for the best two only.
        screened: list[tuple[float, int, np.ndarray, np.ndarray]] = []
        identity: dict[int, float] = {}  # each candidate's identity cost (below), at zero offset
        refusal: AlignmentRefused | None = None
        for tid, ts, pts in candidates:
            try:
                result = align_streams(ts, pts, times, points, cfg.mode, limits, search_offset=False)
            except AlignmentRefused as exc:
                refusal = refusal or exc
                continue
            screened.append((msac_cost(result, limits), tid, ts, pts))
            identity[tid] = self._identity_cost(result)
        if not screened:
            assert refusal is not None
            return self._maybe_fail(st, now, str(refusal))
        screened.sort(key=lambda item: item[0])
        finals: list[tuple[float, int, Alignment]] = []
        for _, tid, ts, pts in screened[:2]:
            try:
                result = align_streams(ts, pts, times, points, cfg.mode, limits)
            except AlignmentRefused as exc:
                refusal = refusal or exc
                continue
            finals.append((msac_cost(result, limits), tid, result))
        if not finals:
            assert refusal is not None
            return self._maybe_fail(st, now, str(refusal))
        finals.sort(key=lambda item: item[0])
        _, ego_id, best = finals[0]
        # who the wearer is, by the identity cost: real AR drift leaves most pairs of a 12 s fit beyond the
        # inlier threshold, where every candidate's MSAC cost saturates alike (ADVIO: the best and the
        # runner-up within 5 %, so every walk was "ambiguous")
        for _, tid, result in finals:
            identity[tid] = self._identity_cost(result)
        best_cost = identity[ego_id]
        runner_up = min((c for tid, c in identity.items() if tid != ego_id), default=None)
        if best.rmse_m > cfg.max_rmse_m:
            return self._maybe_fail(
                st, now, f"residual_too_high: best track {ego_id} rmse {best.rmse_m:.3f} m"
            )
        refused = self._refuse(best)
        if refused is not None:
            return self._maybe_fail(st, now, refused)
        margin = cfg.straight_ego_margin if straight else cfg.ego_margin
        if known is not None and not self._places_recent(st, best, ego_id, now):
            return self._maybe_fail(st, now, "drifting: no transform places the wearer of the last seconds")
        if runner_up is not None and runner_up < margin * best_cost and known is None:
            why = " (a straight walk: turn once)" if straight else ""
            return self._maybe_fail(st, now, f"ambiguous_ego: two tracks fit the walk about as well{why}")
        st.transform = best.transform
        st.time_offset_s = best.time_offset_s
        st.quality = TransformQuality(
            rmse_m=best.rmse_m,
            samples=best.samples,
            path_length_m=best.path_length_m,
            mode=best.mode,
            ego_track_id=ego_id,
            singular_values=best.singular_values,
            uncertainty_m=self._uncertainty(best),
        )
        st.status, st.progress, st.failure_reason = "calibrated", 1.0, None
        st.collect_start_s = None
        st.residuals.clear()
        st.last_refine_s = now
        st.pairs = deque(best.pairs, maxlen=self.config.refine_pairs)
        st.full_refines_left = self.config.full_refines
        self._count("calibrations")
        message = self.message(st, now)
        if self.store is not None:
            self.store.save(message)
        return [message]

    def _refuse(self, result: Alignment) -> str | None:
        """Why a fit with an acceptable residual is still wrong, or None: no consensus, tilted, or too
        uncertain to place anything."""
        cfg = self.config
        if len(result.src):
            share = float(np.mean(self._residuals(result) <= cfg.consensus_m))
        else:
            share = result.inliers / max(result.samples, 1)
        if share < cfg.min_inlier_share:
            return f"no_consensus: {share:.0%} of the pairs within {cfg.consensus_m} m"
        tilt = float(np.degrees(np.arccos(np.clip(result.transform.rotation[2, 2], -1.0, 1.0))))
        if tilt > cfg.max_tilt_deg:
            return f"tilted: {tilt:.1f}° between two gravity-aligned frames"
        uncertainty = self._uncertainty(result)
        if uncertainty > cfg.max_uncertainty_m:
            return f"imprecise: uncertainty {uncertainty:.2f} m over {cfg.max_uncertainty_m} m"
        return None

    def _identity_cost(self, result: Alignment) -> float:
        """Mean squared residual over every pair, each capped at ``ego_identity_m``: a wearer whose AR
        frame drifts stays within a metre or so where a walker a few metres aside does not."""
        if not len(result.src):
            return result.rmse_m**2
        return float(np.mean(np.minimum(self._residuals(result), self.config.ego_identity_m) ** 2))

    def _uncertainty(self, result: Alignment) -> float:
        """``uncertainty_factor`` × the RMS residual over every pair of the fit, outliers included, or
        over its pairs of the last ``uncertainty_recent_s`` if that is larger."""
        cfg = self.config
        if not len(result.src):
            return max(cfg.min_uncertainty_m, cfg.uncertainty_factor * result.rmse_m)
        residual = self._residuals(result)
        rms = float(np.sqrt(np.mean(residual**2)))
        if len(result.times) == len(residual):
            recent = residual[result.times >= result.times[-1] - cfg.uncertainty_recent_s]
            rms = max(rms, float(np.sqrt(np.mean(recent**2))))
        return max(cfg.min_uncertainty_m, cfg.uncertainty_factor * rms)

    @staticmethod
    def _residuals(result: Alignment) -> np.ndarray:
        """Every pair's distance after the fit, outliers included."""
        return np.asarray(np.linalg.norm(result.transform.apply(result.src) - result.dst, axis=1))

    def _rms(self, result: Alignment) -> float:
        """The RMS residual over every pair of the fit (the inliers' RMSE when it kept no pairs)."""
        return float(np.sqrt(np.mean(self._residuals(result) ** 2))) if len(result.src) else result.rmse_m

    def _maybe_fail(self, st: HeadsetCalibration, now: float, reason: str) -> list[FrameTransform]:
        start = st.collect_start_s if st.collect_start_s is not None else now
        if now - start <= self.config.max_collect_s:
            st.failure_reason = None if reason == "keep walking" else reason
            return [self.message(st, now)]
        self._count("calibration_failures")
        failed = self.message(st, now)
        failed.status, failed.failure_reason = "failed", reason
        self._start(st, now)  # keep trying with a fresh walk
        return [failed]

    # --- calibrated ---------------------------------------------------------------------------------

    def _follow_ego(
        self, st: HeadsetCalibration, now: float, current: dict[int, np.ndarray]
    ) -> list[FrameTransform]:
        assert st.transform is not None and st.quality is not None
        # A track list is paired once the headset poses around its time (plus the clock offset) are in.
        st.pending.append((now, current))
        out: list[FrameTransform] = []
        if not st.poses:
            return out
        latest = st.poses[-1][0]
        while st.pending and st.pending[0][0] + st.time_offset_s <= latest:
            stamp, tracks = st.pending.popleft()
            out += self._follow_one(st, stamp, tracks)
            if st.status != "calibrated":
                break
        return out

    def _follow_one(
        self, st: HeadsetCalibration, now: float, current: dict[int, np.ndarray]
    ) -> list[FrameTransform]:
        assert st.transform is not None and st.quality is not None
        cfg = self.config
        headset_point = self._headset_at(st, now + st.time_offset_s)
        if headset_point is None or not current:
            return []
        in_site = st.transform.inverse().apply(headset_point)
        ids = list(current)
        dists = np.linalg.norm(np.array([current[i] for i in ids]) - in_site, axis=1)
        nearest = int(np.argmin(dists))
        out: list[FrameTransform] = []
        if dists[nearest] <= cfg.reid_gate_m:
            ego = ids[nearest]
            st.pairs.append((current[ego], headset_point))
            if ego != st.quality.ego_track_id:
                self._count("ego_reidentified")
                st.quality = st.quality.model_copy(update={"ego_track_id": ego})
                out.append(self.message(st, now))
        st.residuals.append((now, float(dists[nearest])))
        held = [r for t, r in st.residuals if t >= now - cfg.drift_hold_s]
        span = now - next(t for t, _ in st.residuals if t >= now - cfg.drift_hold_s)
        settling = st.full_refines_left > 0  # the first refinements may still move the transform
        if st.status == "calibrated" and not settling and len(held) >= 5 and span >= 0.8 * cfg.drift_hold_s:
            median = float(np.median(held))
            # beyond what the transform itself claims (its uncertainty): a real AR frame's fit is never
            # better than a few decimetres, and a fixed threshold under that flagged every good fit
            if median > max(cfg.drift_threshold_m, st.quality.uncertainty_m or 0.0):
                refitted = self._refit_on_ego(st, now)
                if refitted:  # the frame moved, the wearer is known: a transform over the latest walk
                    return out + refitted
                self._count("drift_detected")
                st.status = "drifting"
                st.failure_reason = (
                    f"drift: the wearer is {median:.2f} m from the transformed headset position"
                )
                # the walk so far is the wearer's (its track is known): solving starts from it, not anew
                st.collect_start_s, st.last_attempt_s, st.progress = now - cfg.solve_window_s, -np.inf, 0.0
                st.pairs.clear()
                out.append(self.message(st, now))
                return out
        every = cfg.attempt_every_s if settling else cfg.refine_every_s
        if (
            st.status == "calibrated"
            and now - st.last_refine_s >= every
            and len(st.pairs) >= 2 * cfg.limits.min_samples
        ):
            st.last_refine_s = now
            out.extend(self._refine(st, now))
        return out

    def _refine(self, st: HeadsetCalibration, now: float) -> list[FrameTransform]:
        """Refit. While the frame is rigid, on every pair gathered since calibration (the first few times
        the whole solve again, clock offset included, over the ego track's history: a walk that was
        straight at first has turned since). When those no longer fit one rigid transform (their RMS over
        ``rigid_rmse_m``: a real AR frame drifts), over the last ``refine_window_s`` of the wearer's own
        track, by its id: those pairs do not depend on re-identifying the wearer by position, which fails
        once the frame has drifted by the re-identification gate."""
        assert st.quality is not None
        cfg = self.config
        result: Alignment | None = None
        ego = st.quality.ego_track_id
        history = self.track_history.get(ego) if ego is not None else None
        if st.full_refines_left > 0 and history:
            st.full_refines_left -= 1
            try:
                result = align_streams(
                    np.array([t for t, _ in history]),
                    np.array([p for _, p in history]),
                    np.array([t for t, _ in st.poses]),
                    np.array([p for _, p in st.poses]),
                    st.quality.mode,
                    cfg.limits,
                )
                st.time_offset_s = result.time_offset_s
                st.pairs = deque(result.pairs, maxlen=cfg.refine_pairs)
            except AlignmentRefused:
                result = None
        if result is None and len(st.pairs) >= 2 * cfg.limits.min_samples:
            try:
                src = np.array([a for a, _ in st.pairs])
                dst = np.array([b for _, b in st.pairs])
                result = robust_fit(src, dst, st.quality.mode, cfg.limits)
            except AlignmentRefused:
                result = None
        if (result is None or result.rmse_m > cfg.rigid_rmse_m) and history:
            windowed = self._windowed_fit(st, history, now)
            if windowed is not None and (result is None or windowed.rmse_m < result.rmse_m):
                result = windowed
        if result is None:
            return []
        if result.rmse_m > cfg.max_rmse_m or self._refuse(result) is not None:
            return []
        return self._take(st, result, now, "refinements")

    def _take(
        self, st: HeadsetCalibration, result: Alignment, now: float, counter: str
    ) -> list[FrameTransform]:
        """A refitted transform in force (the wearer's id, mode and clock offset stay), stored, said."""
        assert st.quality is not None
        st.transform = result.transform
        st.quality = st.quality.model_copy(
            update={
                "rmse_m": result.rmse_m,
                "samples": result.samples,
                "singular_values": result.singular_values,
                "uncertainty_m": self._uncertainty(result),
            }
        )
        self._count(counter)
        message = self.message(st, now)
        if self.store is not None:
            self.store.save(message)
        return [message]

    def _refit_on_ego(self, st: HeadsetCalibration, now: float) -> list[FrameTransform]:
        """The transform refitted over the last ``refine_window_s`` of the known ego track, if that fit
        is acceptable (residual, consensus, tilt) and places the wearer of the last ``drift_hold_s``
        within ``drift_threshold_m`` of the track (a fit that mostly explains the seconds before the
        drift, with an uncertainty grown to cover the rest, would hide it): its message, else nothing."""
        assert st.quality is not None
        cfg = self.config
        ego = st.quality.ego_track_id
        history = self.track_history.get(ego) if ego is not None else None
        result = self._windowed_fit(st, history, now) if history else None
        if result is None or result.rmse_m > cfg.max_rmse_m or self._refuse(result) is not None:
            return []
        assert history is not None and ego is not None
        if not self._places_recent(st, result, ego, now):
            return []
        st.residuals.clear()
        st.pairs = deque(result.pairs, maxlen=self.config.refine_pairs)
        return self._take(st, result, now, "drift_refits")

    def _places_recent(self, st: HeadsetCalibration, result: Alignment, track_id: int, now: float) -> bool:
        """Whether the fit puts the headset of the last ``drift_hold_s`` within ``drift_threshold_m``, or
        its own RMS if larger (median), of ``track_id``: what a fit must do to end a drift, not only fit
        the window before it."""
        cfg = self.config
        history = self.track_history.get(track_id, ())
        to_site = result.transform.inverse()
        recent = [
            float(np.linalg.norm(to_site.apply(h) - p))
            for t, p in history
            if t >= now - cfg.drift_hold_s and (h := self._headset_at(st, t + st.time_offset_s)) is not None
        ]
        # a drifting frame's fit is never better than its RMS over the window (ADVIO: 0.3-0.9 m): the wearer
        # of the last seconds placed as well as the window is the fit of a frame that stopped drifting
        gate = max(cfg.drift_threshold_m, self._rms(result))
        return bool(recent) and float(np.median(recent)) <= gate

    def _windowed_fit(
        self, st: HeadsetCalibration, history: deque[tuple[float, np.ndarray]], now: float
    ) -> Alignment | None:
        """The ego track against the headset over the last ``refine_window_s``, at the known clock offset."""
        assert st.quality is not None
        since = now - self.config.refine_window_s
        track = [(t, p) for t, p in history if t >= since]
        poses = [(t - st.time_offset_s, p) for t, p in st.poses if t >= since + st.time_offset_s]
        if len(track) < self.config.limits.min_samples or len(poses) < 2:
            return None
        try:
            result = align_streams(
                np.array([t for t, _ in track]),
                np.array([p for _, p in track]),
                np.array([t for t, _ in poses]),
                np.array([p for _, p in poses]),
                st.quality.mode,
                self.config.limits,
                search_offset=False,
            )
        except AlignmentRefused:
            return None
        return replace(result, time_offset_s=st.time_offset_s)

    def message(self, st: HeadsetCalibration, now: float) -> FrameTransform:
        return site_transform_message(
            st.headset_id,
            st.transform or RigidTransform.identity(),
            stamp_s=now,
            slam_session_id=st.slam_session_id,
            status=st.status,
            progress=st.progress,
            quality=st.quality,
            failure_reason=st.failure_reason,
        )
