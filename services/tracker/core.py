"""The tracker's pure core: detection lists in (any sensor, any order of arrival), one fused track set out.

Each detection is applied at its own firing time: detections are associated with the tracks predicted
to their times (Mahalanobis gate + Hungarian; a confirmed track outside every gate may still take a
free detection within ``reacquire_m``), matched tracks are updated, new detections start tentative
tracks (which take detections of their own class only). Because tracks are predicted to each
detection's time, sensors whose revolutions are not synchronised update one track set without
duplicates. A track's state follows from its history in time (so the number of sensors does not
matter): tentative until ``confirm_hits`` hits within ``confirm_window_s`` (then, if a confirmed track
went unseen within ``stitch_m``, it continues that one), confirmed, coasting when not seen for
``coast_after_s``, deleted after ``max_coast_s`` (a young one sooner: ``coast_per_hit_s``).

The track set is held as arrays, one row per track (state, covariance, times, hits, class votes, box),
so that an update is a handful of batched operations whatever the number of tracks (numpy, and one
compiled loop over all tracks for each filter step and for the gate: ``kalman``, ``association``); only
the published message is built per track.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.tracker import kalman
from services.tracker.association import associate
from shared.schemas import Box, DetectionList, Track, TrackList, construct_all
from shared.schemas.arrays import stack_to_wire

CLASSES = ("pedestrian", "cyclist", "car", "unknown")
# what an unconfirmed track may take, by class: a road user on foot or on two wheels (a scooter rider seen
# end-on is classed a pedestrian one revolution and a cyclist the next: taking its own class only, each
# half of its detections started a track of its own and neither was confirmed for 0.5 s), a car, or
# anything ("unknown")
_ANY_KIND = -1
_KIND = np.array([{"pedestrian": 0, "cyclist": 0, "car": 1}.get(c, _ANY_KIND) for c in CLASSES])


def _same_kind(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len a, len b): whether classes a[i] and b[j] may be one object (of one kind, or either unknown)."""
    ka, kb = _KIND[a][:, None], _KIND[b][None, :]
    return np.asarray((ka == kb) | (ka == _ANY_KIND) | (kb == _ANY_KIND))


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
    confirm_hits: int = (
        3  # with 2, one-off fragments were confirmed (busy, 10 seeds: 159 false positives; 116)
    )
    confirm_window_s: float = 0.35
    # per class, where a detector's precision differs by class (KITTI's cars: 2); {} is confirm_hits for all
    confirm_hits_by_class: dict[str, int] = field(default_factory=dict)
    coast_after_s: float = 0.15
    max_coast_s: float = 2.0  # a pedestrian behind a passing car (busy, seed 7) is hidden longer than 1.5 s
    coast_per_hit_s: float = 0.15  # a track seen k times coasts at most k × this (and max_coast_s)
    reacquire_m: float = 0.8  # a confirmed track outside every gate still takes a free detection this near
    stitch_m: float = 1.5  # a newly confirmed track this near an unseen confirmed one continues it
    # a confirmed track deleted (unseen for max_coast_s: a walker behind a parked van, a cyclist behind a
    # bus) is remembered this long: a track confirmed within stitch_m + recall_mps × the time since of
    # where it was or where it was going, of its kind, takes back its id (0: never)
    recall_s: float = 6.0
    recall_mps: float = 0.5
    tentative_timeout_s: float = 0.25
    # a new track's velocity is unknown: its prior spread is wider for cars (one at 8 m/s is 2.7 σ out on
    # a 3 m/s prior and took 0.6 s to get its velocity right; 8 m/s let young car tracks take detections
    # of the cyclist beside them); until it is confirmed a track only takes detections of its kind (_KIND)
    initial_velocity_sd_mps: dict[str, float] = field(
        default_factory=lambda: {"pedestrian": 3.0, "cyclist": 3.0, "car": 5.0, "unknown": 3.0}
    )
    noise: dict[str, NoiseSettings] = field(default_factory=lambda: dict(DEFAULT_NOISE))
    # an object first seen in pieces (a car coming out from behind something: a face, then the whole car)
    # has a young track whose velocity came from centres that moved as more of it showed. When its box's
    # length changes by more than ``regrow_m`` in its first ``regrow_max_hits`` hits, that velocity is
    # taken as unknown again (the class's initial spread); its id stays
    regrow_m: float = 1.0
    regrow_max_hits: int = 10
    # a road user braking or turning leaves a run of innovations of one sign, each small beside σ (the
    # constant-velocity velocity lags while the position stays close): their fading average, normalised
    # (χ², 3 degrees of freedom), above ``manoeuvre_chi2`` multiplies the track's μ by
    # ``manoeuvre_gain`` until it falls back; gain 1 is the paper's filter
    manoeuvre_memory: float = 0.9
    manoeuvre_chi2: float = 6.0
    manoeuvre_gain: float = 3.0
    # classes whose velocity follows their box's heading (``kalman.constrain_heading``), with the box yaw's
    # error: the L-shape fit's yaw is within a few degrees; {} is the paper's filter alone
    heading_sd_rad: dict[str, float] = field(default_factory=lambda: {"car": 0.05})
    heading_min_speed_mps: float = 1.5  # slower, the course is too uncertain to pick the box's axis by
    heading_max_gap_rad: float = 0.45  # the box axis nearest the course must be this near it
    heading_gate_chi2: float = 6.63  # 99 % of χ² with one degree of freedom: beyond, a bad box, not a turn
    # a published box's yaw is the course of a track moving faster than this, else its last detection's
    # (a fixed sensor sees true motion; from a moving one the course is relative and says nothing of the
    # body's heading: KITTI sets it infinite)
    course_heading_min_speed_mps: float = 0.5

    def paper_filter(self) -> TrackerSettingsCore:
        """These settings with the paper's constant-velocity filter alone (neither addition)."""
        return replace(self, heading_sd_rad={}, manoeuvre_gain=1.0)


@dataclass(frozen=True)
class TrackView:
    """One track as the core holds it (a copy): for status, tests and tools."""

    track_id: int
    x: np.ndarray  # (6,) at time t
    p: np.ndarray  # (6, 6)
    t: float
    born_s: float
    last_hit_s: float
    hits: int
    misses: int
    confirmed: bool
    object_class: str


_NO_TIME = -np.inf


@dataclass
class _Lost:
    """Confirmed tracks deleted lately, one row each: what a track that takes back the id needs."""

    ids: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    x: np.ndarray = field(default_factory=lambda: np.empty((0, 6)))
    t: np.ndarray = field(default_factory=lambda: np.empty(0))  # time of x
    cls: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    born_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    votes: np.ndarray = field(default_factory=lambda: np.empty((0, len(CLASSES))))

    FIELDS = ("ids", "x", "t", "cls", "born_s", "votes")  # each the tracker's array of that name

    def add(self, tracker: Tracker, rows: np.ndarray) -> None:
        for name in self.FIELDS:
            setattr(self, name, np.concatenate([getattr(self, name), getattr(tracker, name)[rows]]))

    def keep(self, rows: np.ndarray) -> None:
        for name in self.FIELDS:
            setattr(self, name, getattr(self, name)[rows])


@dataclass(frozen=True)
class _Measured:
    """What a detection list says besides the centres, one row per detection."""

    cls: np.ndarray  # class index
    weight: np.ndarray  # its class vote
    size: np.ndarray  # (D, 3) box size
    yaw: np.ndarray
    score: np.ndarray  # the detector's score
    yaw_measured: np.ndarray  # whether its yaw says anything of the heading (not taken from a track)

    def take(self, rows: np.ndarray) -> _Measured:
        return _Measured(
            self.cls[rows],
            self.weight[rows],
            self.size[rows],
            self.yaw[rows],
            self.score[rows],
            self.yaw_measured[rows],
        )


class Tracker:
    def __init__(self, settings: TrackerSettingsCore | None = None) -> None:
        self.settings = settings or TrackerSettingsCore()
        s = self.settings
        noise = [s.noise[c] for c in CLASSES]
        self._lam = np.array([n.lam_m for n in noise])  # per class index
        self._mu = np.array([n.mu_mps for n in noise])
        self._sigma = np.array([n.sigma_m for n in noise])
        self._class_index = {c: i for i, c in enumerate(CLASSES)}
        self._velocity_sd = np.array([s.initial_velocity_sd_mps[c] for c in CLASSES])
        self._heading_sd = np.array([s.heading_sd_rad.get(c, np.nan) for c in CLASSES])
        self._confirm_hits = np.array(
            [max(1, s.confirm_hits_by_class.get(c, s.confirm_hits)) for c in CLASSES]
        )
        k = int(self._confirm_hits.max())
        # one row per track
        self.ids = np.empty(0, np.int64)
        self.x = np.empty((0, 6))
        self.p = np.empty((0, 6, 6))
        self.t = np.empty(0)  # time of x, p
        self.born_s = np.empty(0)
        self.last_hit_s = np.empty(0)
        self.hits = np.empty(0, np.int64)
        self.misses = np.empty(0, np.int64)
        self.confirmed = np.empty(0, bool)
        self.recent_hits = np.empty((0, k))  # the last (most) confirm_hits hit times, oldest first
        self.votes = np.empty((0, len(CLASSES)))  # decaying class votes
        self.cls = np.empty(0, np.int64)  # argmax of votes
        self.size = np.empty((0, 3))
        self.seen_length = np.empty(0)  # the last detection's box length
        self.bias = np.empty((0, 3))  # fading average of the innovations
        self.manoeuvring = np.empty(0, bool)
        self.yaw = np.empty(0)
        self.score_sum = np.empty(0)  # of its detections' scores (its score: over hits)
        self._next_id = 1
        self.now_s = 0.0
        self._lost = _Lost()

    @property
    def tracks(self) -> list[TrackView]:
        return [
            TrackView(
                int(self.ids[i]),
                self.x[i].copy(),
                self.p[i].copy(),
                float(self.t[i]),
                float(self.born_s[i]),
                float(self.last_hit_s[i]),
                int(self.hits[i]),
                int(self.misses[i]),
                bool(self.confirmed[i]),
                CLASSES[self.cls[i]],
            )
            for i in range(len(self.ids))
        ]

    def update(self, detections: DetectionList) -> TrackList:
        """Apply one detection list and return all tracks, stamped at the detections' mean firing time."""
        return self.track_list(self.apply(detections), [detections.sensor_id])

    def apply(self, detections: DetectionList) -> float:
        """Apply one detection list to the track set; the time the updated states describe.

        Each detection is applied at its own time (the list's stamp plus its ``time_offset_s``): one
        revolution takes 0.1 s, so a car at 10 m/s seen at the start of the turn and one seen at the end
        are 0.5 m apart in time-shift alone. Association compares each detection with every track
        predicted to that detection's time."""
        dets = detections.detections
        # one pass over the detections: time offset, centre, size, yaw, vote weight
        values: list[float] = []
        for d in dets:
            box = d.box
            values.extend(
                (d.time_offset_s, *box.center_m, *box.size_m, box.yaw_rad, d.class_confidence, d.score)
            )
        rows = np.fromiter(values, np.float64, len(values)).reshape(-1, 10)
        t_det = detections.stamp_s + rows[:, 0]
        z = rows[:, 1:4]
        measured = _Measured(
            np.array([self._class_index[d.object_class] for d in dets], np.int64),
            np.maximum(rows[:, 8], 0.05),
            rows[:, 4:7],
            rows[:, 7],
            rows[:, 9],
            np.array([d.yaw_availability != "unavailable" for d in dets], bool),
        )
        t_ref = float(t_det.mean()) if dets else detections.stamp_s + 0.05
        self.now_s = max(self.now_s, t_ref)
        n = len(self.ids)
        if n and dets:
            lam, mu, sigma = self._lam[self.cls], self._mu_now(), self._sigma[self.cls]
            x, p = kalman.predict(self.x, self.p, t_ref - self.t, lam, mu)
            s = kalman.innovation(x, p, sigma)
            # each detection is compared at its own time, up to half a revolution from t_ref: the gate
            # widens by the velocity's uncertainty over that (a new track's velocity is barely known)
            s = s + float(np.max(np.abs(t_det - t_ref))) ** 2 * p[:, 3:, 3:]
            allowed = self.confirmed[:, None] | _same_kind(self.cls, measured.cls)
            idx_t, idx_d, free_t, free_d = associate(x[:, :3], s, z, x[:, 3:], t_det - t_ref, allowed=allowed)
            if len(free_t) and len(free_d):
                more_t, more_d = self._reacquire(free_t, free_d, x, z, t_det - t_ref)
                if len(more_t):
                    idx_t, idx_d = np.concatenate([idx_t, more_t]), np.concatenate([idx_d, more_d])
                    free_t, free_d = np.setdiff1d(free_t, more_t), np.setdiff1d(free_d, more_d)
            if len(idx_t):
                xp, pp = kalman.predict(
                    self.x[idx_t], self.p[idx_t], t_det[idx_d] - self.t[idx_t], lam[idx_t], mu[idx_t]
                )
                matched = measured.take(idx_d)
                self._watch_for_manoeuvres(
                    idx_t, z[idx_d] - xp[:, :3], kalman.innovation(xp, pp, sigma[idx_t])
                )
                pp = self._forget_velocity_of_regrown(idx_t, matched, pp)
                xu, pu = kalman.update(xp, pp, z[idx_d], sigma[idx_t])
                xu, pu = self._constrain_heading(xu, pu, self.cls[idx_t], matched, self.manoeuvring[idx_t])
                was_confirmed = self.confirmed[idx_t]
                self._hit(idx_t, matched, xu, pu, t_det[idx_d])
            self.misses[free_t] += 1
            if len(idx_t):
                new = idx_t[~was_confirmed & self.confirmed[idx_t]]
                new_ids = self.ids[new]
                self._stitch(new, free_t)
                # those not stitched to an unseen track (still there under their ids) may be a lost one
                self._recall(np.nonzero(np.isin(self.ids, new_ids))[0])
        else:
            free_d = np.arange(len(dets))
            self.misses += 1
        if len(free_d):
            self._birth(measured.take(free_d), z[free_d], t_det[free_d])
        self._prune(t_ref)
        return t_ref

    def _mu_now(self) -> np.ndarray:
        return np.asarray(self._mu[self.cls] * np.where(self.manoeuvring, self.settings.manoeuvre_gain, 1.0))

    def _watch_for_manoeuvres(self, rows: np.ndarray, innovation: np.ndarray, s: np.ndarray) -> None:
        a = self.settings.manoeuvre_memory
        bias = a * self.bias[rows] + (1 - a) * innovation
        self.bias[rows] = bias
        # the fading average of white innovations has covariance S (1 - a) / (1 + a)
        chi2 = kalman.normalised_square(s, bias) * (1 + a) / (1 - a)
        self.manoeuvring[rows] = chi2 > self.settings.manoeuvre_chi2

    def _forget_velocity_of_regrown(self, rows: np.ndarray, det: _Measured, p: np.ndarray) -> np.ndarray:
        s = self.settings
        regrown = (np.abs(det.size[:, 0] - self.seen_length[rows]) > s.regrow_m) & (
            self.hits[rows] < s.regrow_max_hits
        )
        if not regrown.any():
            return p
        p = p.copy()
        spread = self._velocity_sd[det.cls[regrown]] ** 2
        for axis in range(3, 6):
            p[regrown, axis, axis] = np.maximum(p[regrown, axis, axis], spread)
        return p

    def _constrain_heading(
        self, x: np.ndarray, p: np.ndarray, track_cls: np.ndarray, det: _Measured, turning: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Matched tracks of a heading-constrained class, moving, with a detection of that class: their
        velocity across the detected box's heading measured as zero. A box whose yaw is its track's own
        (``yaw_availability`` unavailable: a piece with no face) only holds a track that is not
        ``turning`` (manoeuvring) to its course; in a curve it would hold it there."""
        det_cls, yaw = det.cls, det.yaw
        sd = self._heading_sd[track_cls]
        speed = np.hypot(x[:, 3], x[:, 4])
        course = np.arctan2(x[:, 4], x[:, 3])
        # a box's yaw names its axes, not which one is the heading: the axis nearest the course
        gap = (course - yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
        s = self.settings
        use = (
            np.isfinite(sd)
            & (det.yaw_measured | ~turning)
            & (det_cls == track_cls)
            & (speed >= s.heading_min_speed_mps)
            & (np.abs(gap) <= s.heading_max_gap_rad)
        )
        if not use.any():
            return x, p
        x, p = x.copy(), p.copy()
        x[use], p[use] = kalman.constrain_heading(
            x[use], p[use], (course - gap)[use], (speed * sd)[use], s.heading_gate_chi2
        )
        return x, p

    def _stitch(self, new: np.ndarray, lost: np.ndarray) -> None:
        """A track confirmed just now within ``stitch_m`` of a confirmed track that went unseen this
        turn is that object again, seen after a gap (its old track coasted aside and the first new
        sightings fell outside its gate): the old track, updated with the new one's position, goes on
        under its id."""
        old = lost[self.confirmed[lost]]
        if not len(new) or not len(old):
            return
        ahead = self.x[old, :2] + self.x[old, 3:5] * (self.t[new][:, None] - self.t[old])[..., None]
        d = np.linalg.norm(ahead - self.x[new, None, :2], axis=2)  # (new, old)
        rows, cols = linear_sum_assignment(np.where(d <= self.settings.stitch_m, d, 1e6))
        near = d[rows, cols] <= self.settings.stitch_m
        taken, keep = new[rows[near]], old[cols[near]]
        if not len(taken):
            return
        # the new track's position is a measurement of the old track (its velocity, from three hits, is not
        # worth the old one's)
        cls = self.cls[keep]
        dt = self.t[taken] - self.t[keep]
        xp, pp = kalman.predict(self.x[keep], self.p[keep], dt, self._lam[cls], self._mu_now()[keep])
        self.x[keep], self.p[keep] = kalman.update(xp, pp, self.x[taken, :3], self._sigma[cls])
        for name in ("t", "last_hit_s", "recent_hits", "size", "seen_length", "yaw"):
            getattr(self, name)[keep] = getattr(self, name)[taken]
        self.hits[keep] += self.hits[taken]
        self.score_sum[keep] += self.score_sum[taken]
        self.misses[keep] = 0
        self.votes[keep] += self.votes[taken]
        self.cls[keep] = self.votes[keep].argmax(axis=1)
        gone = np.zeros(len(self.ids), bool)
        gone[taken] = True
        self._keep(~gone)

    def _recall(self, new: np.ndarray) -> None:
        """Tracks confirmed just now that are an object whose track was deleted lately (hidden longer
        than a track coasts): the one nearest, within ``stitch_m`` + ``recall_mps`` × the gap of where
        the old track was or where it was going, and of its kind, gives its id, age and class votes."""
        pool = self._lost
        if not len(new) or not len(pool.ids):
            return
        gap = self.t[new][:, None] - pool.t[None, :]  # (new, lost)
        last = pool.x[None, :, :2]
        ahead = last + pool.x[None, :, 3:5] * gap[..., None]
        here = self.x[new, None, :2]
        d = np.minimum(np.linalg.norm(here - last, axis=2), np.linalg.norm(here - ahead, axis=2))
        s = self.settings
        ok = _same_kind(self.cls[new], pool.cls) & (gap > 0) & (d <= s.stitch_m + s.recall_mps * gap)
        rows, cols = linear_sum_assignment(np.where(ok, d, 1e6))
        near = ok[rows, cols]
        rows, cols = new[rows[near]], cols[near]
        if not len(rows):
            return
        # its id, age and class votes; not its hits: they say how long it may coast, and what it was seen
        # doing before the gap says little of where it is going now
        self.ids[rows] = pool.ids[cols]
        self.born_s[rows] = pool.born_s[cols]
        self.votes[rows] += pool.votes[cols]
        self.cls[rows] = self.votes[rows].argmax(axis=1)
        taken = np.zeros(len(pool.ids), bool)
        taken[cols] = True
        pool.keep(~taken)

    def _reacquire(
        self, tracks: np.ndarray, dets: np.ndarray, x: np.ndarray, z: np.ndarray, dt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Second chance for confirmed tracks the gate left alone: an object coming out from behind
        something was seen in part before (its centre, then its velocity, pulled aside), and its track
        coasts a few decimetres off with a covariance that grew too little to gate it. Within
        ``reacquire_m`` in the ground plane, and only detections no other track took."""
        confirmed = tracks[self.confirmed[tracks]]
        if not len(confirmed):
            return confirmed, confirmed
        predicted = x[confirmed][:, None, :2] + x[confirmed][:, None, 3:5] * dt[dets][None, :, None]
        d = np.linalg.norm(z[dets][None, :, :2] - predicted, axis=2)
        reach = self.settings.reacquire_m
        rows, cols = linear_sum_assignment(np.where(d <= reach, d, 1e6))
        near = d[rows, cols] <= reach
        return confirmed[rows[near]], dets[cols[near]]

    def _hit(self, rows: np.ndarray, det: _Measured, x: np.ndarray, p: np.ndarray, t: np.ndarray) -> None:
        self.x[rows], self.p[rows], self.t[rows] = x, p, t
        self.hits[rows] += 1
        self.misses[rows] = 0
        self.last_hit_s[rows] = t
        recent = np.concatenate([self.recent_hits[rows, 1:], t[:, None]], axis=1)
        self.recent_hits[rows] = recent
        # the class's confirm_hits-th latest hit (the class before this hit's vote: what the track was)
        nth = recent[np.arange(len(rows)), recent.shape[1] - self._confirm_hits[self.cls[rows]]]
        self.confirmed[rows] |= t - nth <= self.settings.confirm_window_s
        cls, weight, size, yaw = det.cls, det.weight, det.size, det.yaw
        votes = 0.9 * self.votes[rows]
        votes[np.arange(len(rows)), cls] += weight
        self.votes[rows] = votes
        self.cls[rows] = votes.argmax(axis=1)
        self.size[rows] = 0.8 * self.size[rows] + 0.2 * size
        self.seen_length[rows] = size[:, 0]
        self.yaw[rows] = yaw
        self.score_sum[rows] += det.score

    def _birth(self, det: _Measured, z: np.ndarray, t: np.ndarray) -> None:
        m = len(t)
        cls, weight, size, yaw = det.cls, det.weight, det.size, det.yaw
        p = np.zeros((m, 6, 6))
        idx = np.arange(3)
        p[:, idx, idx] = (self._sigma[cls] ** 2)[:, None]
        p[:, idx + 3, idx + 3] = (self._velocity_sd[cls] ** 2)[:, None]
        votes = np.zeros((m, len(CLASSES)))
        votes[np.arange(m), cls] = weight
        recent = np.full((m, self.recent_hits.shape[1]), _NO_TIME)
        recent[:, -1] = t
        self.ids = np.concatenate([self.ids, self._next_id + np.arange(m)])
        self._next_id += m
        self.x = np.concatenate([self.x, np.hstack([z, np.zeros((m, 3))])])
        self.p = np.concatenate([self.p, p])
        self.t = np.concatenate([self.t, t])
        self.born_s = np.concatenate([self.born_s, t])
        self.last_hit_s = np.concatenate([self.last_hit_s, t])
        self.hits = np.concatenate([self.hits, np.ones(m, np.int64)])
        self.misses = np.concatenate([self.misses, np.zeros(m, np.int64)])
        self.confirmed = np.concatenate([self.confirmed, self._confirm_hits[cls] <= 1])
        self.recent_hits = np.concatenate([self.recent_hits, recent])
        self.votes = np.concatenate([self.votes, votes])
        self.cls = np.concatenate([self.cls, cls])
        self.size = np.concatenate([self.size, size])
        self.seen_length = np.concatenate([self.seen_length, size[:, 0]])
        self.bias = np.concatenate([self.bias, np.zeros((m, 3))])
        self.manoeuvring = np.concatenate([self.manoeuvring, np.zeros(m, bool)])
        self.yaw = np.concatenate([self.yaw, yaw])
        self.score_sum = np.concatenate([self.score_sum, det.score])

    def _prune(self, now: float) -> None:
        s = self.settings
        unseen = now - self.last_hit_s
        gone = np.where(
            self.confirmed,
            unseen > np.minimum(s.max_coast_s, s.coast_per_hit_s * self.hits),
            unseen > s.tentative_timeout_s,
        )
        pool = self._lost
        if gone.any():
            if s.recall_s > 0:
                pool.add(self, gone & self.confirmed)
            self._keep(~gone)
        if len(pool.ids):
            pool.keep(now - pool.t <= s.recall_s)

    def _keep(self, keep: np.ndarray) -> None:
        """Only the rows where ``keep`` is true stay."""
        for name in (
            "ids", "x", "p", "t", "born_s", "last_hit_s", "hits", "misses", "confirmed", "recent_hits",
            "votes", "cls", "size", "seen_length", "yaw", "bias", "manoeuvring", "score_sum",
        ):  # fmt: skip
            setattr(self, name, getattr(self, name)[keep])

    def _states(self) -> np.ndarray:
        coasting = self.now_s - self.last_hit_s > self.settings.coast_after_s
        return np.where(self.confirmed, np.where(coasting, "coasting", "confirmed"), "tentative")

    def state_of(self, track: TrackView) -> str:
        if not track.confirmed:
            return "tentative"
        return "coasting" if self.now_s - track.last_hit_s > self.settings.coast_after_s else "confirmed"

    def predict(self, track_id: int, t: float) -> np.ndarray:
        """A track's position at time ``t`` (latency compensation): x + v (t − t_k)."""
        row = np.nonzero(self.ids == track_id)[0]
        if not len(row):
            raise KeyError(f"no track {track_id}")
        i = int(row[0])
        return np.asarray(self.x[i, :3] + self.x[i, 3:] * (t - self.t[i]))

    def track_list(self, stamp_s: float, sensors: list[str]) -> TrackList:
        """Every track as a message, its state moved on to ``stamp_s`` (each was last updated at its own
        detection's time). Built unvalidated (``model_construct``): each field is made here, of the
        declared type, from validated detections — validating 50 tracks cost 1 ms per update, more than
        the filter; ``tests/test_tracker.py`` checks the output validates. Every field is set, so the
        objects are filled directly (``construct_all``)."""
        out = []
        for track in self._published(stamp_s, stack_to_wire=None):
            track["box"] = construct_all(Box, track["box"])
            out.append(construct_all(Track, track))
        return TrackList.model_construct(stamp_s=stamp_s, frame_id="site", tracks=out, sensors=sensors)

    def track_list_fields(self, stamp_s: float, sensors: list[str]) -> dict[str, object]:
        """``track_list(...).model_dump(mode="python")`` without the objects: what the service encodes
        (the same bytes, tested; ``arcas bench tracker``: ``published_p50_ms`` against
        ``update_and_encode_p50_ms``)."""
        return {
            "stamp_s": stamp_s,
            "frame_id": "site",
            "tracks": self._published(stamp_s, stack_to_wire=stack_to_wire),
            "sensors": sensors,
        }

    def _published(
        self, stamp_s: float, stack_to_wire: Callable[[np.ndarray], list[Any]] | None
    ) -> list[dict[str, Any]]:
        """Each track's fields, in the schema's order, moved on to ``stamp_s``; the covariance as an
        array, or as ``stack_to_wire`` gives it."""
        if not len(self.ids):
            return []
        xs, ps = kalman.predict(self.x, self.p, stamp_s - self.t, self._lam[self.cls], self._mu_now())
        moving = np.hypot(xs[:, 3], xs[:, 4]) > self.settings.course_heading_min_speed_mps
        yaws = np.where(moving, np.arctan2(xs[:, 4], xs[:, 3]), self.yaw).tolist()
        total = self.votes.sum(axis=1)
        best = self.votes[np.arange(len(self.ids)), self.cls]
        confidence = np.divide(best, total, out=np.zeros_like(total), where=total > 0).tolist()
        scores = (self.score_sum / np.maximum(self.hits, 1)).tolist()
        ages = np.maximum(0.0, self.now_s - self.born_s).tolist()
        states = self._states().tolist()
        ids, classes, hits, misses = (
            self.ids.tolist(),
            self.cls.tolist(),
            self.hits.tolist(),
            self.misses.tolist(),
        )
        covariances = list(ps) if stack_to_wire is None else stack_to_wire(ps)
        out = []
        for i, (x, size) in enumerate(zip(xs.tolist(), self.size.tolist(), strict=True)):
            position = (x[0], x[1], x[2])
            out.append(
                {
                    "track_id": ids[i],
                    "state": states[i],
                    "object_class": CLASSES[classes[i]],
                    "class_confidence": confidence[i],
                    "score": scores[i],
                    "position_m": position,
                    "velocity_mps": (x[3], x[4], x[5]),
                    "covariance": covariances[i],
                    "box": {"center_m": position, "size_m": tuple(size), "yaw_rad": yaws[i]},
                    "age_s": ages[i],
                    "hits": hits[i],
                    "misses": misses[i],
                }
            )
        return out
