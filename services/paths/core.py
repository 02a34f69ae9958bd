"""The paths learner, pure: confirmed tracks in, the site's motion paths out.

A roadside sensor watches the same place all day: where its cars, cyclists and pedestrians go is
learnable, and a car on a known curve is seen to conflict before it has begun to turn.

Each confirmed track of a known class is kept as a **trace** (a point every ``sample_m`` metres, with
its speed) until it ends (unseen for ``end_after_s``). Traces of one group (vehicles, cyclists,
pedestrians) are clustered, longest first: a trace joins the path whose seed it follows — at least 90 %
of its points within ``join_m`` of the seed's polyline and heading its way — or seeds a path of its own.
A trace that turns where the others go straight leaves the straight path by more than ``join_m`` over
its turn and seeds the branch. Each path's centre-line is its seed moved by the members' median lateral
offset per metre of length; its width is their robust lateral spread (σ), its speed their median speed,
its count per sample the members that passed there. A path needs ``min_tracks`` members (one odd
track is not a path), and its ends are cut back to where that many tracks passed. Bounded: the newest
``max_traces`` traces per group.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from scipy.spatial import cKDTree

from shared.errors import ConfigError
from shared.schemas import GROUP_OF_CLASS, PATH_GROUPS, PathGroup, PathSet, SitePath, TrackList


@dataclass(frozen=True)
class PathLearnerSettings:
    min_tracks: int = 3
    min_length_m: dict[str, float] = field(
        default_factory=lambda: {"vehicle": 12.0, "cyclist": 8.0, "pedestrian": 5.0}
    )
    join_m: dict[str, float] = field(
        default_factory=lambda: {"vehicle": 1.5, "cyclist": 1.2, "pedestrian": 1.0}
    )
    sample_m: float = 0.5
    spacing_m: float = 1.0  # a path's centre-line sample spacing
    end_after_s: float = 2.0
    max_traces: int = 500
    max_open_tracks: int = 2000
    min_width_m: float = 0.5  # the lateral σ of a path at least (tracks of a simulated agent agree closer)
    join_share: float = 0.9  # of a trace's points within join_m of the seed
    max_heading_deg: float = 45.0
    min_progress: float = 0.5  # a trace must end at least this share of its length from its start


@dataclass
class Trace:
    """One finished track: its points every ``sample_m`` and the speed at each."""

    group: PathGroup
    points: np.ndarray  # (N, 2)
    speeds: np.ndarray  # (N,)

    @property
    def length_m(self) -> float:
        return float(np.hypot(*np.diff(self.points, axis=0).T).sum()) if len(self.points) > 1 else 0.0


@dataclass
class _Open:
    points: list[tuple[float, float]]
    speeds: list[float]
    classes: dict[str, int]
    last_seen_s: float


def resample(points: np.ndarray, step_m: float) -> np.ndarray:
    """The polyline through ``points`` sampled every ``step_m`` of its length (its ends kept)."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return points[:1]
    n = max(2, int(np.ceil(s[-1] / step_m)) + 1)
    at = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(at, s, points[:, 0]), np.interp(at, s, points[:, 1])])


def smoothed(points: np.ndarray, window: int = 5) -> np.ndarray:
    """A trace's points averaged over ``window`` neighbours (its ends kept in place): a track's first
    positions jitter, and a seed that steps back at its start gives its path a backward end."""
    if len(points) <= window:
        return points
    kernel = np.ones(window) / window
    half = window // 2
    padded = np.pad(points, ((half, half), (0, 0)), mode="edge")
    out = np.column_stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(2)])
    out[0], out[-1] = points[0], points[-1]
    return out


def tangents(points: np.ndarray) -> np.ndarray:
    """Unit direction of a polyline at each of its points (central differences)."""
    d = np.gradient(points, axis=0) if len(points) > 1 else np.array([[1.0, 0.0]])
    return d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]


class _Cluster:
    def __init__(self, seed: Trace, spacing_m: float) -> None:
        self.seed = seed
        self.line = resample(seed.points, spacing_m / 4)  # dense: the nearest sample is the projection
        self.tree = cKDTree(self.line)
        self.dirs = tangents(self.line)
        self.members: list[Trace] = [seed]

    def fit(self, trace: Trace, cos_max: float) -> np.ndarray | None:
        """The distance of each of the trace's points to the seed's polyline; None if it goes the other
        way."""
        dist, idx = self.tree.query(trace.points)
        if float(np.mean(np.sum(tangents(trace.points) * self.dirs[idx], axis=1))) < cos_max:
            return None
        return np.asarray(dist)


class PathLearner:
    def __init__(self, settings: PathLearnerSettings | None = None) -> None:
        self.settings = settings or PathLearnerSettings()
        self.traces: dict[PathGroup, deque[Trace]] = {
            g: deque(maxlen=self.settings.max_traces) for g in PATH_GROUPS
        }
        self.open: dict[int, _Open] = {}
        self.learned: dict[PathGroup, int] = dict.fromkeys(PATH_GROUPS, 0)  # traces ever added, per group
        self.changed = False

    # --- tracks in ------------------------------------------------------------------------------------

    def on_tracks(self, tracks: TrackList) -> None:
        """Extend the trace of every confirmed track; close the ones not seen for ``end_after_s``."""
        t = tracks.stamp_s
        step = self.settings.sample_m
        for tr in tracks.tracks:
            if tr.state == "tentative" or tr.misses > 0:
                continue  # a coasting track's position is a prediction, not where it went
            x, y = float(tr.position_m[0]), float(tr.position_m[1])
            speed = float(np.hypot(tr.velocity_mps[0], tr.velocity_mps[1]))
            current = self.open.get(tr.track_id)
            if current is None:
                if len(self.open) >= self.settings.max_open_tracks:
                    continue
                current = self.open[tr.track_id] = _Open([(x, y)], [speed], {}, t)
            elif np.hypot(x - current.points[-1][0], y - current.points[-1][1]) >= step:
                current.points.append((x, y))
                current.speeds.append(speed)
            current.classes[tr.object_class] = current.classes.get(tr.object_class, 0) + 1
            current.last_seen_s = t
        for track_id in [k for k, o in self.open.items() if t - o.last_seen_s > self.settings.end_after_s]:
            self.finish(track_id)

    def finish(self, track_id: int) -> None:
        done = self.open.pop(track_id)
        cls = max(done.classes, key=lambda c: done.classes[c]) if done.classes else "unknown"
        group = GROUP_OF_CLASS.get(cls)
        if group is None or len(done.points) < 2:
            return
        self.add(Trace(group, np.array(done.points), np.array(done.speeds)))

    def add(self, trace: Trace) -> None:
        length = trace.length_m
        if length < self.settings.min_length_m[trace.group]:
            return  # a short piece of a track tells little of where it went
        if np.hypot(*(trace.points[-1] - trace.points[0])) < self.settings.min_progress * length:
            return  # back and forth: a track that jittered in place, or swapped between two people
        self.traces[trace.group].append(trace)
        self.learned[trace.group] += 1
        self.changed = True

    # --- paths out -----------------------------------------------------------------------------------

    def paths(self, stamp_s: float = 0.0, given: list[SitePath] | None = None) -> PathSet:
        """The learned paths of every group, after the ``given`` ones (a site file's), numbered."""
        out: list[SitePath] = [p.model_copy(update={"path_id": k}) for k, p in enumerate(given or [])]
        for group in PATH_GROUPS:
            for path in self.cluster(group):
                out.append(path.model_copy(update={"path_id": len(out)}))
        self.changed = False
        return PathSet(stamp_s=stamp_s, frame_id="site", paths=out, tracks_learned=dict(self.learned))

    def cluster(self, group: PathGroup) -> list[SitePath]:
        cfg = self.settings
        join = cfg.join_m[group]
        cos_max = float(np.cos(np.radians(cfg.max_heading_deg)))
        clusters: list[_Cluster] = []
        for trace in sorted(self.traces[group], key=lambda tr: -tr.length_m):
            best, best_p90 = None, np.inf
            for c in clusters:
                dist = c.fit(trace, cos_max)
                if dist is None:
                    continue
                if np.mean(dist <= join) >= cfg.join_share:
                    p90 = float(np.quantile(dist, 0.9))
                    if p90 < best_p90:
                        best, best_p90 = c, p90
            if best is None:
                clusters.append(_Cluster(trace, cfg.spacing_m))
            else:
                best.members.append(trace)
        out = []
        for c in clusters:
            if len(c.members) < cfg.min_tracks:
                continue
            path = self._centre_line(c, group)
            if path is not None:
                out.append(path)
        return self._without_pieces(out, join, cos_max)

    def _without_pieces(self, paths: list[SitePath], join: float, cos_max: float) -> list[SitePath]:
        """Paths that lie along a longer one are left out: tracks lost partway (in a blind spot, at a
        junction) make a piece of a path whose end says nothing of where they went."""
        kept: list[SitePath] = []
        for k in sorted(range(len(paths)), key=lambda k: -len(paths[k].centre_m)):
            path = paths[k]
            covered = False
            for longer in kept:
                tree = cKDTree(longer.centre_m)
                dist, idx = tree.query(path.centre_m)
                along = np.sum(tangents(path.centre_m) * tangents(longer.centre_m)[idx], axis=1) >= cos_max
                if np.mean((dist <= join) & along) >= 0.8:
                    covered = True
                    break
            if not covered:
                kept.append(path)
        return [p for p in paths if any(p is q for q in kept)]

    def _centre_line(self, c: _Cluster, group: PathGroup) -> SitePath | None:
        cfg = self.settings
        ref = resample(smoothed(c.seed.points), cfg.spacing_m)
        ref_dirs = tangents(ref)
        normals = np.column_stack([-ref_dirs[:, 1], ref_dirs[:, 0]])
        tree = cKDTree(ref)
        n = len(ref)
        offsets: list[list[float]] = [[] for _ in range(n)]
        speeds: list[list[float]] = [[] for _ in range(n)]
        covered = np.zeros(n, np.int32)
        for member in c.members:
            _, idx = tree.query(member.points)
            rel = member.points - ref[idx]
            lateral = np.sum(rel * normals[idx], axis=1)
            for k, e, v in zip(idx, lateral, member.speeds, strict=True):
                offsets[k].append(float(e))
                speeds[k].append(float(v))
            # a member passed every sample between the first and the last it came nearest to
            lo, hi = int(idx.min()), int(idx.max())
            covered[lo : hi + 1] += 1
        keep = np.flatnonzero(covered >= cfg.min_tracks)
        if len(keep) < 2:
            return None
        lo, hi = int(keep[0]), int(keep[-1]) + 1
        shift = np.full(n, np.nan)
        width = np.full(n, np.nan)
        speed = np.full(n, np.nan)
        for k in range(n):
            if offsets[k]:
                e = np.asarray(offsets[k])
                shift[k] = np.median(e)
                width[k] = 1.4826 * np.median(np.abs(e - shift[k])) if len(e) >= 3 else np.nan
                speed[k] = np.median(speeds[k])
        at = np.arange(n)
        for values in (shift, width, speed):
            known = ~np.isnan(values)
            if not known.any():
                values[:] = 0.0
            else:
                values[:] = np.interp(at, at[known], values[known])
        kernel = np.ones(3) / 3  # the per-metre medians, smoothed over three samples
        shift = np.convolve(np.pad(shift, 1, mode="edge"), kernel, mode="valid")
        centre = ref + normals * shift[:, None]
        width = np.maximum(np.convolve(np.pad(width, 1, mode="edge"), kernel, mode="valid"), cfg.min_width_m)
        return SitePath(
            path_id=0,
            group=group,
            centre_m=centre[lo:hi],
            width_m=width[lo:hi],
            speed_mps=speed[lo:hi],
            tracks=covered[lo:hi],
        )


# --- kept across restarts ------------------------------------------------------------------------------


def save_traces(learner: PathLearner, path: Path) -> None:
    """Every kept trace to ``path`` (npz, written whole then renamed: a crash leaves the old file)."""
    traces = [tr for group in PATH_GROUPS for tr in learner.traces[group]]
    lengths = np.array([len(tr.points) for tr in traces], np.int64)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        groups=np.array([PATH_GROUPS.index(tr.group) for tr in traces], np.int8),
        lengths=lengths,
        points=np.vstack([tr.points for tr in traces]) if traces else np.zeros((0, 2)),
        speeds=np.concatenate([tr.speeds for tr in traces]) if traces else np.zeros(0),
        learned=np.array([learner.learned[g] for g in PATH_GROUPS], np.int64),
    )
    tmp.replace(path)


def load_traces(learner: PathLearner, path: Path) -> int:
    """The traces of ``path`` into ``learner``; how many. Raises ``ConfigError`` for a file that is not
    one of ours (a restart must not learn from garbage)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            groups, lengths = data["groups"], data["lengths"]
            points, speeds, learned = data["points"], data["speeds"], data["learned"]
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"{path} is not a saved paths file: {exc}") from None
    if (
        points.ndim != 2
        or points.shape[1:] != (2,)
        or len(points) != len(speeds)
        or int(lengths.sum()) != len(points)
        or len(groups) != len(lengths)
        or not np.isin(groups, range(len(PATH_GROUPS))).all()
        or not np.isfinite(points).all()
    ):
        raise ConfigError(f"{path} is not a saved paths file: its arrays do not agree")
    start = 0
    for g, n in zip(groups, lengths, strict=True):
        trace = Trace(
            PATH_GROUPS[int(g)], points[start : start + n].astype(np.float64), speeds[start : start + n]
        )
        learner.traces[trace.group].append(trace)
        start += int(n)
    for k, g in enumerate(PATH_GROUPS):
        learner.learned[g] = max(learner.learned[g], int(learned[k]) if k < len(learned) else 0)
    learner.changed = True
    return len(lengths)


class SiteLane(BaseModel):
    """A path given by hand in a site file: a centre-line with one width and speed."""

    model_config = ConfigDict(extra="forbid")

    group: PathGroup
    centre_m: list[tuple[float, float]] = Field(min_length=2)
    width_m: float = Field(default=1.0, gt=0, description="lateral σ about the centre-line")
    speed_mps: float = Field(gt=0)
    share: int = Field(default=10, ge=1, description="tracks it counts as, against the learned branches")


class SiteLanes(BaseModel):
    model_config = ConfigDict(extra="forbid")

    lanes: list[SiteLane] = Field(max_length=512)


def load_site_lanes(path: Path, spacing_m: float = 1.0) -> list[SitePath]:
    """The hand-given lanes of a YAML file's ``lanes`` key (``lanes: [{group, centre_m, width_m,
    speed_mps}]``; the site file's other keys are not read here) as paths sampled every ``spacing_m``.
    Raises ``ConfigError`` naming what is wrong."""
    try:
        data = yaml.safe_load(path.read_text())
        lanes = SiteLanes.model_validate({"lanes": data.get("lanes", []) if isinstance(data, dict) else data})
    except OSError as exc:
        raise ConfigError(f"site paths file {path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"site paths file {path} is not valid YAML: {exc}") from None
    except ValidationError as exc:
        lines = [f"  {'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise ConfigError(f"site paths file {path} is not valid:\n" + "\n".join(lines)) from None
    out = []
    for lane in lanes.lanes:
        centre = resample(np.asarray(lane.centre_m, np.float64), spacing_m)
        n = len(centre)
        out.append(
            SitePath(
                path_id=0,
                group=lane.group,
                source="site_file",
                centre_m=centre,
                width_m=np.full(n, lane.width_m),
                speed_mps=np.full(n, lane.speed_mps),
                tracks=np.full(n, lane.share, np.int32),
            )
        )
    return out
