"""The hazards stage, pure: what each wearer is warned about, for every headset at once.

Tracks (site frame), headset poses (each in its own SLAM frame), calibration transforms (site ->
headset), group transforms and teammates' shared poses in; per track update one ``SiteHazards``
out: every headset's items in its own frame, right-handed z up, predicted to the time given. No
bus, no sockets, no clock of its own: the caller passes the time, so the service, the tests and
the evaluations run the same code. The math is ``risk.py``; this module decides who is a target
of whom (calibrated headsets only, never the wearer's own track, a teammate once) and lays the
rows out.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from services.hazards.futures import FutureSettings, PathIndex, closest_on_futures, combined_risk, crossing
from services.hazards.risk import (
    ARC_TIMES_S,
    CLOSE_M,
    STANDING_MPS,
    CueSettings,
    HazardColumns,
    TurnRates,
    compute_batch,
    conflict_probability,
    cue_code,
    miss_sd,
    risk_level,
)
from shared.alignment import RigidTransform
from shared.schemas import (
    HAZARD_ITEM_DTYPE,
    FrameTransform,
    GroupCommand,
    HazardTarget,
    HeadsetPose,
    PathSet,
    SharedPose,
    SiteHazards,
    Track,
    TrackList,
)

TEAMMATE_SIZE_M = (0.5, 0.5, 1.8)
WEARER_REACH_MPS = 2.0  # a wearer covers at most this much ground a second (a brisk walk, a jog)
VELOCITY_WINDOW_S = 0.2  # the wearer's velocity: over its last 0.2 s of poses
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class HazardConfig:
    cue: CueSettings = field(default_factory=CueSettings)
    teammate_dedup_m: float = 1.0  # a teammate this near a LiDAR target is that target
    teammate_stale_s: float = 1.0
    pose_stale_s: float = 1.0  # a headset without a pose this recent gets no rows
    # LiDAR data older than this is never predicted forward: its items are left out, the list says stale
    max_data_age_s: float = 0.4
    max_headsets: int = 1024  # headsets remembered; the one heard from least recently goes first
    max_teammates: int = 4096
    # LiDAR targets predicted along the site's paths too (``futures.py``), once a path set has come
    use_paths: bool = True
    futures: FutureSettings = field(default_factory=FutureSettings)
    # A LiDAR target's straight-line risk as the probability its miss distance is within the limit,
    # from its track's covariance (a young track's heading is a guess); False: the plain rule
    uncertain_risk: bool = True
    wearer_sd_m: float = 0.1  # the wearer's own place, as the calibration knows it
    # A LiDAR pair's level is reported once it has come in this many track updates within the window
    # (1: at once)
    sustain_hits: int = 2
    sustain_window_s: float = 0.3


@dataclass
class Wearer:
    """What the stage knows of one headset, from the bus."""

    headset_id: str
    fov_deg: float = 106.0
    site_to_headset: RigidTransform | None = None
    ego_track_id: int | None = None
    group: str | None = None
    group_frame: str | None = None
    member_to_group: RigidTransform | None = None
    last_heard_s: float = 0.0
    slot: int = -1  # its row in the stage's arrays
    # The newest poses back to the newest one at least VELOCITY_WINDOW_S older: the wearer's velocity
    # is the difference of the ends, read in O(1) per update.
    poses: deque[tuple[float, Vec3, tuple[float, float, float, float]]] = field(
        default_factory=lambda: deque(maxlen=256)
    )

    def add_pose(self, stamp: float, p: Vec3, q: tuple[float, float, float, float]) -> None:
        poses = self.poses
        poses.append((stamp, p, q))
        while len(poses) > 2 and stamp - poses[1][0] >= VELOCITY_WINDOW_S:
            poses.popleft()


class WearerRows:
    """Every wearer's newest motion and calibration as arrays, one row each, kept as poses and transforms
    arrive: an update reads the fresh rows without a Python loop over the headsets."""

    def __init__(self, capacity: int) -> None:
        self.pose_t = np.full(capacity, -np.inf)  # stamp of the newest pose; -inf: no pose, or a free row
        self.position = np.zeros((capacity, 3))
        self.velocity = np.zeros((capacity, 3))
        self.forward = np.zeros((capacity, 3))
        self.fov_deg = np.full(capacity, 106.0)
        self.rotation = np.tile(np.eye(3), (capacity, 1, 1))  # site -> headset; identity if uncalibrated
        self.translation = np.zeros((capacity, 3))
        self.calibrated = np.zeros(capacity, dtype=bool)
        self.ego = np.full(capacity, -1, dtype=np.int64)
        self.owner: list[Wearer | None] = [None] * capacity
        self.free = list(range(capacity - 1, -1, -1))

    def take(self, wearer: Wearer) -> None:
        wearer.slot = self.free.pop()
        self.owner[wearer.slot] = wearer

    def release(self, wearer: Wearer) -> None:
        k = wearer.slot
        self.pose_t[k], self.calibrated[k], self.ego[k] = -np.inf, False, -1
        self.rotation[k], self.translation[k] = np.eye(3), 0.0
        self.owner[k] = None
        self.free.append(k)

    def moved(self, wearer: Wearer) -> None:
        """Its velocity over the last 0.2 s of poses and its forward axis, from its newest poses."""
        t1, p1, q1 = wearer.poses[-1]
        t0, p0, _ = wearer.poses[0]
        vx = vy = vz = 0.0
        if t1 - t0 > 0.05:
            dt = t1 - t0
            vx, vy, vz = (p1[0] - p0[0]) / dt, (p1[1] - p0[1]) / dt, (p1[2] - p0[2]) / dt
        x, y, z, w = q1
        k = wearer.slot
        self.pose_t[k] = t1
        self.position[k] = p1
        self.velocity[k] = (vx, vy, vz)
        self.forward[k] = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
        self.fov_deg[k] = wearer.fov_deg

    def placed(self, wearer: Wearer) -> None:
        k = wearer.slot
        if wearer.site_to_headset is None:
            self.calibrated[k], self.ego[k] = False, -1
            self.rotation[k], self.translation[k] = np.eye(3), 0.0
        else:
            self.calibrated[k] = True
            self.ego[k] = -1 if wearer.ego_track_id is None else wearer.ego_track_id
            self.rotation[k] = wearer.site_to_headset.rotation
            self.translation[k] = wearer.site_to_headset.translation


class HazardStage:
    def __init__(self, config: HazardConfig | None = None) -> None:
        self.config = config or HazardConfig()
        self.wearers: dict[str, Wearer] = {}
        self.rows = WearerRows(self.config.max_headsets)
        self.teammates: dict[tuple[str, str], SharedPose] = {}
        self.turn_rates = TurnRates()
        # A teammate's heading rate, from its shared poses (a driver with a headset on a curve): each its
        # own estimator, stepped once per update in which it sent a newer pose.
        self.teammate_turns: dict[tuple[str, str], tuple[TurnRates, float, float]] = {}  # (est, stamp, rate)
        self.last_tracks: TrackList | None = None
        self.paths: PathIndex | None = None
        # (headset, source, target) -> (updates at medium or above, at high) within the window: _sustained
        self.held: dict[tuple[str, str, object], tuple[tuple[float, ...], tuple[float, ...]]] = {}
        self.counters: Counter[str] = Counter()

    # --- inputs -------------------------------------------------------------------------------------

    def _wearer(self, headset_id: str) -> Wearer:
        wearer = self.wearers.get(headset_id)
        if wearer is None:
            if len(self.wearers) >= self.config.max_headsets:
                oldest = min(self.wearers.values(), key=lambda w: w.last_heard_s)
                del self.wearers[oldest.headset_id]
                self.rows.release(oldest)
                self.counters["headsets_forgotten"] += 1
            wearer = self.wearers[headset_id] = Wearer(headset_id)
            self.rows.take(wearer)
        return wearer

    def on_pose(self, pose: HeadsetPose) -> None:
        wearer = self._wearer(pose.headset_id)
        wearer.fov_deg = pose.fov_deg
        wearer.last_heard_s = max(wearer.last_heard_s, pose.stamp_s)
        wearer.add_pose(pose.stamp_s, pose.position_m, pose.orientation_xyzw)
        self.rows.moved(wearer)

    def on_transform(self, transform: FrameTransform) -> None:
        """Calibration's site -> headset transform; only a calibrated one places targets (a drifting one is
        known to put them in the wrong place: the headset is told it is recalibrating instead)."""
        wearer = self._wearer(transform.headset_id)
        if transform.status == "calibrated":
            wearer.site_to_headset = RigidTransform.from_quaternion(
                transform.rotation_xyzw, transform.translation_m
            )
        else:
            wearer.site_to_headset = None
        quality = transform.quality
        wearer.ego_track_id = quality.ego_track_id if quality is not None else None
        self.rows.placed(wearer)

    def on_group_transform(self, transform: FrameTransform) -> None:
        """multi_headset_sync's member -> group frame transform."""
        wearer = self.wearers.get(transform.headset_id)
        if wearer is None:
            return
        if transform.status in ("calibrated", "collecting"):
            wearer.group_frame = transform.frame_id
            wearer.member_to_group = RigidTransform.from_quaternion(
                transform.rotation_xyzw, transform.translation_m
            )
        else:
            wearer.member_to_group = None

    def on_group_command(self, command: GroupCommand) -> None:
        wearer = self._wearer(command.headset_id)
        if command.action == "leave":
            if wearer.group == command.group_id:
                wearer.group = None
        else:
            wearer.group = command.group_id

    def on_shared_pose(self, pose: SharedPose) -> None:
        key = (pose.group_id, pose.headset_id)
        if pose.needs_reanchor:
            self.teammates.pop(key, None)
            self.teammate_turns.pop(key, None)
            return
        if key not in self.teammates and len(self.teammates) >= self.config.max_teammates:
            oldest = next(iter(self.teammates))  # the first heard of: memory stays bounded
            self.teammates.pop(oldest)
            self.teammate_turns.pop(oldest, None)
        self.teammates[key] = pose

    def on_paths(self, paths: PathSet) -> None:
        """The site's paths (the paths service's newest set; an empty one: straight lines only)."""
        if not self.config.use_paths:
            return
        self.paths = PathIndex(paths, self.config.futures) if paths.paths else None
        self.counters["path_sets"] += 1

    def place(
        self,
        headset_id: str,
        t: float,
        position: Vec3,
        velocity: Vec3,
        yaw_rad: float,
        fov_deg: float = 106.0,
    ) -> None:
        """A wearer whose motion is known (a simulation, an evaluation): its poses become two, 0.2 s
        apart, that give exactly ``velocity``, facing ``yaw_rad``."""
        wearer = self._wearer(headset_id)
        wearer.fov_deg = fov_deg
        wearer.last_heard_s = t
        wearer.poses.clear()
        q = (0.0, 0.0, float(np.sin(yaw_rad / 2)), float(np.cos(yaw_rad / 2)))
        back = tuple(p - v * VELOCITY_WINDOW_S for p, v in zip(position, velocity, strict=True))
        wearer.add_pose(t - VELOCITY_WINDOW_S, back, q)  # type: ignore[arg-type]
        wearer.add_pose(t, position, q)
        self.rows.moved(wearer)

    # --- one update ---------------------------------------------------------------------------------

    def update(self, tracks: TrackList | None, now: float, idle: bool = False) -> SiteHazards | None:
        """Every headset's hazards from ``tracks`` (None: the last ones) predicted to ``now``; None when no
        headset has a fresh pose. ``idle``: the same tracks again (teammates, stale), turn rates kept."""
        if tracks is None:
            tracks = self.last_tracks or TrackList(stamp_s=0.0, frame_id="site", tracks=[])
        else:
            self.last_tracks = tracks
        # Tracks are predicted to ``now``, but never from data older than max_data_age_s: a late or
        # mis-stamped revolution would put people metres from where they are.
        data_age_s = now - tracks.stamp_s if tracks.stamp_s > 0 else None
        limit = self.config.max_data_age_s
        stale = data_age_s is None or not -limit <= data_age_s <= limit
        if stale and not idle and data_age_s is not None:
            self.counters["stale_track_lists"] += 1
        rows = self.rows
        fresh = np.flatnonzero(now - rows.pose_t <= self.config.pose_stale_s)  # in row order
        live = [rows.owner[k] for k in fresh]
        # A tentative track is one or two hits of maybe nothing, with no velocity yet: not a hazard.
        targets = [] if stale else [tr for tr in tracks.tracks if tr.state != "tentative"]
        rates = self._turn_rates(tracks, targets, idle)
        if not live:
            return None
        n = len(targets)
        site_p = np.array([tr.position_m for tr in targets], dtype=np.float64).reshape(n, 3)
        site_v = np.array([tr.velocity_mps for tr in targets], dtype=np.float64).reshape(n, 3)
        site_p = site_p + site_v * (now - tracks.stamp_s)  # predicted to now
        site_yaw = np.array([tr.box.yaw_rad for tr in targets], dtype=np.float64)

        h_count = len(live)
        rotations, translations = rows.rotation[fresh], rows.translation[fresh]
        calibrated, ego = rows.calibrated[fresh], rows.ego[fresh]
        wearer_v, forward = rows.velocity[fresh], rows.forward[fresh]
        wearer_p = rows.position[fresh] + wearer_v * (now - rows.pose_t[fresh])[:, None]  # predicted to now
        team_rates = self._teammate_rates(now)
        teams = [self._teammates_for(wearer, now, team_rates) for wearer in live]  # type: ignore[arg-type]
        m_count = n + max((len(t) for t in teams), default=0)
        turn = np.zeros((h_count, m_count))
        turn[:, :n] = rates[None, :]
        p = np.zeros((h_count, m_count, 3))
        v = np.zeros((h_count, m_count, 3))
        yaw = np.zeros((h_count, m_count))
        valid = np.zeros((h_count, m_count), dtype=bool)
        if n:
            to_headset = rotations.transpose(0, 2, 1)  # row vectors: p_headset = p_site Rᵀ + t
            p[:, :n] = site_p @ to_headset + translations[:, None, :]
            v[:, :n] = site_v @ to_headset
            yaw[:, :n] = site_yaw[None] + np.arctan2(rotations[:, 1, 0], rotations[:, 0, 0])[:, None]
            track_ids = np.array([tr.track_id for tr in targets])
            # The wearer's own track is left out by id, and by place while its id is not known.
            off_wearer = np.hypot(p[:, :n, 0] - wearer_p[:, :1], p[:, :n, 1] - wearer_p[:, 1:2]) > 0.5
            valid[:, :n] = calibrated[:, None] & (track_ids[None] != ego[:, None]) & off_wearer
        table = [
            HazardTarget.model_construct(id=tr.track_id, source="lidar", object_class=tr.object_class)
            for tr in targets
        ]
        which = np.zeros((h_count, m_count), dtype=np.int32)
        which[:, :n] = np.arange(n)
        teammate_rows: dict[str, int] = {}
        for h, team in enumerate(teams):
            for k, (hid, tp, tv, rate) in enumerate(team):
                lidar = p[h, :n][valid[h, :n]]
                if len(lidar) and np.hypot(*(lidar[:, :2] - tp[:2]).T).min() < self.config.teammate_dedup_m:
                    continue  # already a LiDAR target: one item per person
                p[h, n + k] = tp
                v[h, n + k] = tv
                valid[h, n + k] = True
                yaw[h, n + k] = np.arctan2(tv[1], tv[0])
                turn[h, n + k] = rate
                if hid not in teammate_rows:
                    teammate_rows[hid] = len(table)
                    table.append(
                        HazardTarget.model_construct(id=hid, source="teammate", object_class="pedestrian")
                    )
                which[h, n + k] = teammate_rows[hid]
        fov = rows.fov_deg[fresh]
        cue = self.config.cue
        cols = compute_batch(wearer_p, wearer_v, forward, p, v, fov, cue.close_m, cue.arrow_ttc_s, turn)
        if n:
            self._lidar_risk(cols, targets, site_p, site_v, wearer_p, wearer_v, rotations, translations, fov)

        items = np.zeros(int(valid.sum()), dtype=HAZARD_ITEM_DTYPE)
        items["target"] = which[valid]
        for k, name in enumerate(("x", "y", "z")):
            items[name] = p[..., k][valid]
            items["v" + name] = v[..., k][valid]
            items["eip_" + name] = cols.eip[..., k][valid]
        sizes = np.array([*(tr.box.size_m for tr in targets), TEAMMATE_SIZE_M], dtype=np.float64).reshape(
            n + 1, 3
        )
        size_of = np.full((h_count, m_count), n)
        size_of[:, :n] = np.arange(n)
        for k, name in enumerate(("length", "width", "height")):
            items[name] = sizes[size_of[valid], k]
        items["yaw"] = yaw[valid]
        for name in ("distance_m", "bearing_deg", "ttc_s", "ttc_other_s", "closest_dist_m", "closest_t_s"):
            items[name] = getattr(cols, name)[valid]
        coasting = np.zeros(len(table), dtype=bool)
        coasting[:n] = [tr.state == "coasting" for tr in targets]
        cols.risk[:] = self._sustained(cols.risk, valid, which, table, coasting, live, now, idle)  # type: ignore[arg-type]
        items["risk"] = cols.risk[valid]
        items["cue"] = cols.cue[valid]
        items["side_right"] = cols.side_right[valid]
        items["vertical_up"] = cols.vertical_up[valid]
        return SiteHazards.model_construct(
            stamp_s=now,
            frame_id="site",
            track_stamp_s=tracks.stamp_s,
            data_age_s=data_age_s,
            stale=stale,
            idle=idle,
            headset_ids=[wearer.headset_id for wearer in live],  # type: ignore[union-attr]
            counts=valid.sum(axis=1).astype(np.int32),
            targets=table,
            items=items,
        )

    def _sustained(
        self,
        risk: np.ndarray,
        valid: np.ndarray,
        which: np.ndarray,
        table: list[HazardTarget],
        coasting: np.ndarray,
        live: list[Wearer],
        now: float,
        idle: bool,
    ) -> np.ndarray:
        """Each LiDAR pair's risk once it is confirmed: a level is reported when the pair has been at it
        (or above) in ``sustain_hits`` track updates within ``sustain_window_s`` (one revolution's phantom
        turn or a young track's swing is not a warning; a real conflict whose level flickers still is);
        it drops at once. An idle update (the same tracks again) counts for nothing. A teammate's risk is
        reported as it comes (its shared motion is its headset's own). A coasting track (unseen for a
        while: its place is a guess straight on) keeps a risk it had while it was seen but starts none: a
        car that turned out of the sensor's sight was, straight on, a car heading for the wearer over
        ground the sensor sees empty."""
        hits, window = self.config.sustain_hits, self.config.sustain_window_s
        out = np.zeros_like(risk)
        # pairs at risk within the window are remembered (their next update may confirm them); the rest
        # are forgotten: memory stays bounded
        held = {key: times for key, times in self.held.items() if times[0] and now - times[0][-1] <= window}
        for h, m in zip(*np.nonzero(valid & (risk > 0)), strict=True):
            target = table[which[h, m]]
            if target.source != "lidar":  # a teammate's motion is its device's own, not a track's guess
                out[h, m] = risk[h, m]
                continue
            key = (live[h].headset_id, target.source, target.id)
            medium, high = held.get(key, ((), ()))
            medium = tuple(t for t in medium if now - t <= window)
            high = tuple(t for t in high if now - t <= window)
            if coasting[which[h, m]] and not medium:
                continue
            if not idle:
                medium += (now,)
                high += (now,) if risk[h, m] >= 2 else ()
            held[key] = (medium, high)
            out[h, m] = 2 if len(high) >= hits else (1 if len(medium) >= hits else 0)
        self.held = held
        return out

    def _lidar_risk(
        self,
        cols: HazardColumns,
        targets: list[Track],
        site_p: np.ndarray,
        site_v: np.ndarray,
        wearer_p: np.ndarray,
        wearer_v: np.ndarray,
        rotations: np.ndarray,
        translations: np.ndarray,
        fov: np.ndarray,
    ) -> None:
        """The LiDAR columns' risk as a probability: of the straight-line (or arc) prediction, from each
        track's covariance, and of its futures along the site's paths; where a path future is the one
        shown, its closest approach, TTC and EIP (in the columns, in place)."""
        n = len(targets)
        config = self.config
        # the wearers in the site frame (p_site = Rᵀ (p_headset − t)), where tracks and paths are
        w_site = np.einsum("hji,hj->hi", rotations, wearer_p - translations)
        u_site = np.einsum("hji,hj->hi", rotations, wearer_v)
        straight_risk = cols.risk[:, :n].copy()
        if config.uncertain_risk:
            covariance = np.array([tr.covariance for tr in targets], dtype=np.float64).reshape(n, 6, 6)
            relative = site_v[None, :, :2] - u_site[:, None, :2]
            sd = miss_sd(relative, cols.closest_t_s[:, :n], covariance, config.wearer_sd_m)
            straight_p = conflict_probability(cols.closest_dist_m[:, :n], cols.closest_t_s[:, :n], sd)
        else:
            straight_p = ((straight_risk >= 2).astype(np.float64), (straight_risk >= 1).astype(np.float64))
        p_alert = config.futures.p_alert
        futures = None
        if self.paths is not None:
            # only targets that could reach some wearer within the horizon are worth their futures
            reach = np.hypot(*(site_p[None, :, :2] - w_site[:, None, :2]).transpose(2, 0, 1)).min(axis=0)
            speed = np.hypot(site_v[:, 0], site_v[:, 1])
            consider = reach <= (speed + WEARER_REACH_MPS) * ARC_TIMES_S[-1] + CLOSE_M
            classes = [tr.object_class for tr in targets]
            futures = self.paths.futures(classes, site_p[:, :2], site_v[:, :2], ARC_TIMES_S, consider)
        if futures is None or not len(futures.weight):
            cols.risk[:, :n] = np.where(straight_p[0] >= p_alert, 2, np.where(straight_p[1] >= p_alert, 1, 0))
            return
        closest, t_star = closest_on_futures(futures, w_site[:, :2], u_site[:, :2], ARC_TIMES_S)
        future_risk = risk_level(closest, t_star)
        risk, shown = combined_risk(straight_p, straight_risk, futures, future_risk, n, p_alert)
        cols.risk[:, :n] = risk
        hs, ms = np.nonzero(shown >= 0)
        if not len(hs):
            return
        f = shown[hs, ms]
        self.counters["path_futures_shown"] += len(hs)
        cols.closest_dist_m[hs, ms] = closest[hs, f]
        cols.closest_t_s[hs, ms] = t_star[hs, f]
        ttc, ttc_other, eip_xy = crossing(
            futures.xy[f], w_site[hs, :2], u_site[hs, :2], t_star[hs, f], ARC_TIMES_S, STANDING_MPS
        )
        cols.ttc_s[hs, ms] = ttc
        cols.ttc_other_s[hs, ms] = ttc_other
        eip_site = np.column_stack([eip_xy, w_site[hs, 2]])
        eip = np.einsum("kij,kj->ki", rotations[hs], eip_site) + translations[hs]
        eip[:, 2] = wearer_p[hs, 2]
        cols.eip[hs, ms] = np.where(np.isnan(eip_site[:, :1]), np.nan, eip)
        cue = self.config.cue
        cols.cue[hs, ms] = cue_code(
            cols.distance_m[hs, ms],
            cols.bearing_deg[hs, ms],
            cols.ttc_s[hs, ms],
            cols.ttc_other_s[hs, ms],
            fov[hs],
            cue.close_m,
            cue.arrow_ttc_s,
        )

    def _turn_rates(self, tracks: TrackList, targets: list[Track], idle: bool) -> np.ndarray:
        """Each target's turn rate; a new track list updates them even when no headset listens."""
        if not targets:
            return np.zeros(0)
        ids: list[object] = [tr.track_id for tr in targets]
        if idle:
            return self.turn_rates.current(ids)
        velocities = np.array([tr.velocity_mps for tr in targets], dtype=np.float64)
        ages = np.array([tr.age_s for tr in targets])
        return self.turn_rates.update(ids, tracks.stamp_s, velocities, ages)

    def _teammate_rates(self, now: float) -> dict[tuple[str, str], float]:
        """Each fresh teammate's turn rate, stepped with each newer shared pose (the group frame's z is
        up, so the rate is the same in every member's frame)."""
        out = {}
        for key, pose in self.teammates.items():
            if now - pose.stamp_s > self.config.teammate_stale_s:
                continue
            estimator, stamp, rate = self.teammate_turns.get(key) or (TurnRates(), -np.inf, 0.0)
            if pose.stamp_s > stamp:
                rate = float(estimator.update([key], pose.stamp_s, np.array([pose.velocity_mps]))[0])
                self.teammate_turns[key] = (estimator, pose.stamp_s, rate)
            out[key] = rate
        return out

    def _teammates_for(
        self, wearer: Wearer, t: float, rates: dict[tuple[str, str], float]
    ) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
        if wearer.group is None or wearer.member_to_group is None:
            return []
        to_me = wearer.member_to_group.inverse()
        out = []
        for (group, hid), pose in self.teammates.items():
            if group != wearer.group or hid == wearer.headset_id or pose.frame_id != wearer.group_frame:
                continue
            if (group, hid) not in rates:
                continue  # stale
            v = np.array(pose.velocity_mps)
            p = np.array(pose.position_m) + v * (t - pose.stamp_s)
            out.append((hid, to_me.apply(p), to_me.rotate(v), rates[(group, hid)]))
        return out
