"""The tracker's pure core: detection lists in (any sensor, any order of arrival), one fused track set out.

Each detection list is applied at its own time: every track is predicted to it, detections are
associated (Mahalanobis gate + Hungarian), matched tracks are updated, new detections start tentative
tracks. Because tracks are predicted to each list's time, sensors whose revolutions are not synchronised
update one track set without duplicates. A track's state follows from its history in time (so the
number of sensors does not matter): tentative until ``confirm_hits`` hits within ``confirm_window_s``,
confirmed, coasting when not seen for ``coast_after_s``, deleted after ``max_coast_s``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.tracker import kalman
from services.tracker.association import associate
from shared.schemas import Box, Detection, DetectionList, Track, TrackList

CLASSES = ("pedestrian", "cyclist", "car", "unknown")


@dataclass(frozen=True)
class NoiseSettings:
    """The paper's λ (position), μ (velocity) per 0.1 s revolution, σ (measurement), in metres and m/s."""

    lam_m: float
    mu_mps: float
    sigma_m: float


# μ per 0.1 s is acceleration × 0.1 s: about 1 m/s² for a pedestrian, 2 for a cyclist, 4.5 for a car (a
# 10 m radius turn at 6.5 m/s is 4.2 m/s² sideways). σ is the detector's accuracy (the paper: "determined
# by the accuracy of the positioning sensor"): `arcas eval-detection` centre errors are 0.05 m at the
# median; a car's box, completed from one or two faces, is off more often than a pedestrian's.
DEFAULT_NOISE = {
    "pedestrian": NoiseSettings(0.02, 0.1, 0.12),
    "cyclist": NoiseSettings(0.03, 0.2, 0.15),
    "car": NoiseSettings(0.05, 0.45, 0.15),
    "unknown": NoiseSettings(0.05, 0.3, 0.2),
}


@dataclass(frozen=True)
class TrackerSettingsCore:
    confirm_hits: int = 2
    confirm_window_s: float = 0.35
    coast_after_s: float = 0.15
    max_coast_s: float = 1.5
    coast_per_hit_s: float = 0.15  # a track seen k times coasts at most k × this (and max_coast_s)
    reacquire_m: float = 0.8  # a confirmed track outside every gate still takes a free detection this near
    tentative_timeout_s: float = 0.25
    initial_velocity_sd_mps: float = 3.0
    noise: dict[str, NoiseSettings] = field(default_factory=lambda: dict(DEFAULT_NOISE))


@dataclass
class _Track:
    track_id: int
    x: np.ndarray  # (6,)
    p: np.ndarray  # (6, 6)
    t: float  # time of x, p
    born_s: float
    last_hit_s: float
    hits: int = 1
    misses: int = 0
    confirmed: bool = False
    hit_times: list[float] = field(default_factory=list)
    class_votes: np.ndarray = field(default_factory=lambda: np.zeros(len(CLASSES)))
    size: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    class_index: int = len(CLASSES) - 1  # argmax of class_votes, kept as the votes change

    @property
    def object_class(self) -> str:
        return CLASSES[self.class_index]


class Tracker:
    def __init__(self, settings: TrackerSettingsCore | None = None) -> None:
        self.settings = settings or TrackerSettingsCore()
        self.tracks: list[_Track] = []
        self._next_id = 1
        self.now_s = 0.0

    def _noise(self, tracks: list[_Track]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = [self.settings.noise[t.object_class] for t in tracks]
        return (
            np.array([a.lam_m for a in n]),
            np.array([a.mu_mps for a in n]),
            np.array([a.sigma_m for a in n]),
        )

    def update(self, detections: DetectionList) -> TrackList:
        """Apply one detection list and return all tracks, stamped at the detections' mean firing time.

        Each detection is applied at its own time (the list's stamp plus its ``time_offset_s``): one
        revolution takes 0.1 s, so a car at 10 m/s seen at the start of the turn and one seen at the end
        are 0.5 m apart in time-shift alone. Association compares each detection with every track
        predicted to that detection's time."""
        dets = detections.detections
        t_det = detections.stamp_s + np.array([d.time_offset_s for d in dets], np.float64)
        t_ref = float(t_det.mean()) if dets else detections.stamp_s + 0.05
        self.now_s = max(self.now_s, t_ref)
        live = self.tracks
        z = np.array([d.box.center_m for d in dets], np.float64).reshape(-1, 3)
        if live and dets:
            x0 = np.stack([t.x for t in live])
            p0 = np.stack([t.p for t in live])
            t0 = np.array([t.t for t in live])
            lam, mu, sigma = self._noise(live)
            x, p = kalman.predict(x0, p0, t_ref - t0, lam, mu)
            s = kalman.innovation(x, p, sigma)
            # each detection is compared at its own time, up to half a revolution from t_ref: the gate
            # widens by the velocity's uncertainty over that (a new track's velocity is barely known)
            s = s + float(np.max(np.abs(t_det - t_ref))) ** 2 * p[:, 3:, 3:]
            pairs, unmatched_tracks, unmatched_dets = associate(x[:, :3], s, z, x[:, 3:], t_det - t_ref)
            if unmatched_tracks and unmatched_dets:
                more = self._reacquire(live, unmatched_tracks, unmatched_dets, x, z, t_det - t_ref)
                pairs += more
                unmatched_tracks = [i for i in unmatched_tracks if i not in {a for a, _ in more}]
                unmatched_dets = [j for j in unmatched_dets if j not in {b for _, b in more}]
        else:
            pairs, unmatched_tracks, unmatched_dets = [], list(range(len(live))), list(range(len(dets)))
        if pairs:
            idx_t = np.array([i for i, _ in pairs])
            idx_d = np.array([j for _, j in pairs])
            xp, pp = kalman.predict(x0[idx_t], p0[idx_t], t_det[idx_d] - t0[idx_t], lam[idx_t], mu[idx_t])
            xu, pu = kalman.update(xp, pp, z[idx_d], sigma[idx_t])
            for i, j, xi, pi in zip(idx_t, idx_d, xu, pu, strict=True):
                self._hit(live[i], dets[j], xi, pi, float(t_det[j]))
        for i in unmatched_tracks:
            live[i].misses += 1
        for j in unmatched_dets:
            self._birth(dets[j], z[j], float(t_det[j]))
        self._prune(t_ref)
        return self.track_list(t_ref, [detections.sensor_id])

    def _reacquire(
        self,
        live: list[_Track],
        tracks: list[int],
        dets: list[int],
        x: np.ndarray,
        z: np.ndarray,
        dt: np.ndarray,
    ) -> list[tuple[int, int]]:
        """Second chance for confirmed tracks the gate left alone: an object coming out from behind
        something was seen in part before (its centre, then its velocity, pulled aside), and its track
        coasts a few decimetres off with a covariance that grew too little to gate it. Within
        ``reacquire_m`` in the ground plane, and only detections no other track took."""
        confirmed = [i for i in tracks if live[i].confirmed]
        if not confirmed:
            return []
        predicted = x[confirmed][:, None, :2] + x[confirmed][:, None, 3:5] * dt[dets][None, :, None]
        d = np.linalg.norm(z[dets][None, :, :2] - predicted, axis=2)
        reach = self.settings.reacquire_m
        rows, cols = linear_sum_assignment(np.where(d <= reach, d, 1e6))
        return [(confirmed[r], dets[c]) for r, c in zip(rows, cols, strict=True) if d[r, c] <= reach]

    def _hit(self, track: _Track, det: Detection, x: np.ndarray, p: np.ndarray, t: float) -> None:
        track.x, track.p, track.t = x, p, t
        track.hits += 1
        track.misses = 0
        track.last_hit_s = t
        track.hit_times = [h for h in track.hit_times if t - h <= self.settings.confirm_window_s] + [t]
        if len(track.hit_times) >= self.settings.confirm_hits:
            track.confirmed = True
        track.class_votes = 0.9 * track.class_votes
        track.class_votes[CLASSES.index(det.object_class)] += max(det.class_confidence, 0.05)
        track.class_index = int(track.class_votes.argmax())
        track.size = 0.8 * track.size + 0.2 * np.asarray(det.box.size_m)
        track.yaw = det.box.yaw_rad

    def _birth(self, det: Detection, z: np.ndarray, t: float) -> None:
        noise = self.settings.noise[det.object_class]
        p = np.diag([noise.sigma_m**2] * 3 + [self.settings.initial_velocity_sd_mps**2] * 3)
        track = _Track(
            self._next_id,
            np.concatenate([z, np.zeros(3)]),
            p,
            t,
            born_s=t,
            last_hit_s=t,
            hit_times=[t],
            size=np.asarray(det.box.size_m, np.float64),
            yaw=det.box.yaw_rad,
        )
        track.class_index = CLASSES.index(det.object_class)
        track.class_votes[track.class_index] = max(det.class_confidence, 0.05)
        self._next_id += 1
        self.tracks.append(track)

    def _prune(self, now: float) -> None:
        s = self.settings
        self.tracks = [
            t
            for t in self.tracks
            if not (
                (not t.confirmed and now - t.last_hit_s > s.tentative_timeout_s)
                or (t.confirmed and now - t.last_hit_s > min(s.max_coast_s, s.coast_per_hit_s * t.hits))
            )
        ]

    def state_of(self, track: _Track) -> str:
        if not track.confirmed:
            return "tentative"
        return "coasting" if self.now_s - track.last_hit_s > self.settings.coast_after_s else "confirmed"

    def predict(self, track_id: int, t: float) -> np.ndarray:
        """A track's position at time ``t`` (latency compensation): x + v (t − t_k)."""
        for track in self.tracks:
            if track.track_id == track_id:
                return track.x[:3] + track.x[3:] * (t - track.t)
        raise KeyError(f"no track {track_id}")

    def track_list(self, stamp_s: float, sensors: list[str]) -> TrackList:
        """Every track as a message. Built unvalidated (``model_construct``): each field is made here,
        of the declared type, from validated detections — validating 50 tracks cost 1 ms per update,
        more than the filter; ``tests/test_tracker.py`` checks the output validates."""
        out = []
        if self.tracks:  # every state moved on to the list's stamp (each was last updated at its own time)
            lam, mu, _ = self._noise(self.tracks)
            xs, ps = kalman.predict(
                np.stack([t.x for t in self.tracks]),
                np.stack([t.p for t in self.tracks]),
                stamp_s - np.array([t.t for t in self.tracks]),
                lam,
                mu,
            )
        for t, x_arr, cov in zip(
            self.tracks, xs if self.tracks else [], ps if self.tracks else [], strict=True
        ):
            x = x_arr.tolist()
            speed = float(np.hypot(x[3], x[4]))
            yaw = float(np.arctan2(x[4], x[3])) if speed > 0.5 else t.yaw
            votes = t.class_votes
            total = float(votes.sum())
            best = t.class_index
            position = (x[0], x[1], x[2])
            out.append(
                Track.model_construct(
                    track_id=t.track_id,
                    state=self.state_of(t),
                    object_class=CLASSES[best],
                    class_confidence=float(votes[best]) / total if total else 0.0,
                    position_m=position,
                    velocity_mps=(x[3], x[4], x[5]),
                    covariance=cov,
                    box=Box.model_construct(center_m=position, size_m=tuple(t.size.tolist()), yaw_rad=yaw),
                    age_s=max(0.0, self.now_s - t.born_s),
                    hits=t.hits,
                    misses=t.misses,
                )
            )
        return TrackList.model_construct(stamp_s=stamp_s, frame_id="site", tracks=out, sensors=sensors)
