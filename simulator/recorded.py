"""Agents that move as real road users did: recorded trajectories read, smoothed and placed in a scene.

Two layouts are read (``../shared/testdata/trajectories/README.md`` describes the shared set):

- VRU (TH Aschaffenburg): ``cyclists|pedestrians/<subset>/*.csv`` with ``,timestamp,x,y`` rows (an
  index, seconds, metres); cyclists at 12.5 Hz, pedestrians at 50 Hz; the subset (moving, starting,
  stopping, waiting) names the manoeuvre the file holds.
- ETH/UCY ``obsmat.txt``: ``frame ped_id x z y vx vz vy`` at 2.5 Hz (z unused); one trajectory per id.

How the samples become motion. Every track is fitted by a cubic smoothing spline per axis
(``scipy.interpolate.make_smoothing_spline``) whose penalty puts its half-amplitude cut-off at
``BODY_CUTOFF_HZ`` = 0.5 Hz, and its derivative is the velocity. The pedestrians' VRU files follow the
head, which sways sideways once a stride (about 1 Hz) and surges once a step (about 2 Hz); the body an
agent's box stands for does not, nor could a roadside tracker follow it (left to generalised
cross-validation the spline kept the sway: rms acceleration 2.4 m/s² for walking pedestrians, against
0.14 with the cut-off). The sparse ETH/UCY tracks (0.4 s apart) get the same spline: smooth (C²)
between the samples, where straight segments would turn at each one; their annotated velocities
(differences of the same positions) are not used. The heading is the direction of the velocity, held
while the agent is slower than ``HEADING_MIN_SPEED_MPS`` (a standing person does not spin with the
noise).

Around its recording an agent has a lead-in and a lead-out of ``LEAD_S``: it moves on at its first
(last) velocity, so it does not appear from nowhere in the middle of the site; outside them it is
absent (parked far below the ground, where no beam reaches). Evaluations score it only while its
recording plays (``scored``).
"""

from __future__ import annotations

import functools
import re
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import make_smoothing_spline

from shared.errors import DataFileError
from simulator.scene import Agent, Distribution, Ground, Pole, RecordedAgents, StaticBox
from simulator.shapes import Body

LEAD_S = 2.0
HEADING_MIN_SPEED_MPS = 0.2
BODY_CUTOFF_HZ = 0.5
HEADING_STEP_S = 0.05
ABSENT_AT = np.array([0.0, 0.0, -1000.0])  # where an agent is while it is not in the scene
VRU_KINDS = {"cyclists": "cyclist", "pedestrians": "pedestrian"}
VRU_SUBSETS = ("moving", "starting", "stopping", "waiting")
MIN_SAMPLES = 5
# a placed recording keeps this far from every static object (a person's half-width and a little): a
# road user does not walk through a parked car, and one inside it is no test of a detector
KEEP_OUT_M = 0.6
PLACEMENT_TRIES = 50


@dataclass(frozen=True)
class Recording:
    """One road user's recorded track: times from 0 and positions in its own data set's frame."""

    source: str  # file (and id) it came from
    kind: str  # "pedestrian" or "cyclist"
    subset: str  # VRU's manoeuvre, or the data set's name for ETH/UCY
    t: np.ndarray  # (N,) seconds from the first sample
    xy: np.ndarray  # (N, 2) metres

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])


class SmoothPath:
    """Position and velocity of a recording at any time within it: one smoothing spline per axis."""

    def __init__(self, recording: Recording) -> None:
        t, xy = recording.t, recording.xy
        # penalty λ for a half-amplitude cut-off at BODY_CUTOFF_HZ: with samples h apart the spline's
        # transfer function is 1 / (1 + λ h ω⁴), so λ = 1 / (h ω_c⁴)
        h = float(np.median(np.diff(t)))
        lam = 1.0 / (h * (2 * np.pi * BODY_CUTOFF_HZ) ** 4)
        self._splines = [make_smoothing_spline(t, xy[:, k], lam=lam) for k in range(2)]
        self._slopes = [s.derivative() for s in self._splines]
        self.duration_s = recording.duration_s

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) positions and (N, 2) velocities at ``t`` (clipped to the recording)."""
        t = np.clip(np.asarray(t, np.float64), 0.0, self.duration_s)
        p = np.column_stack([s(t) for s in self._splines])
        v = np.column_stack([s(t) for s in self._slopes])
        return p, v


def _vru_file(path: Path, kind: str, subset: str) -> Recording:
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise DataFileError(path, None, f"not a VRU trajectory (',timestamp,x,y' rows): {exc}") from None
    if data.shape[1] != 4 or len(data) < MIN_SAMPLES:
        raise DataFileError(path, None, f"expected ≥ {MIN_SAMPLES} rows of 4 columns, got {data.shape}")
    t = data[:, 1] - data[0, 1]
    if not np.all(np.diff(t) > 0) or not np.all(np.isfinite(data[:, 1:])):
        raise DataFileError(path, None, "times must increase and every value be finite")
    return Recording(f"{path.parent.parent.name}/{subset}/{path.name}", kind, subset, t, data[:, 2:4])


def _obsmat(path: Path, name: str, fps: float = 2.5) -> list[Recording]:
    try:
        data = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise DataFileError(path, None, f"not an obsmat file (8 numbers a row): {exc}") from None
    if data.shape[1] != 8 or not np.all(np.isfinite(data)):
        raise DataFileError(path, None, f"expected 8 finite columns, got {data.shape[1]}")
    out = []
    for ped in np.unique(data[:, 1]):
        rows = data[data[:, 1] == ped]
        rows = rows[np.argsort(rows[:, 0])]
        if len(rows) < MIN_SAMPLES:
            continue
        frames = rows[:, 0]
        # ETH's frames step by 6 (a 15 fps video at 2.5 Hz), UCY's by 10: the step is the file's own
        t = (frames - frames[0]) / np.median(np.diff(frames)) / fps
        if not np.all(np.diff(t) > 0):
            continue  # a repeated frame: not a trajectory we can trust
        out.append(Recording(f"{name}#{int(ped)}", "pedestrian", name, t, rows[:, [2, 4]]))
    return out


@dataclass(frozen=True)
class TrajectoryFolder:
    recordings: tuple[Recording, ...]
    skipped: tuple[str, ...]  # "file: why" for each file that could not be read


@functools.lru_cache(maxsize=8)
def load_folder(folder: Path) -> TrajectoryFolder:
    """Every trajectory under ``folder``: VRU's layout (``VRU/`` or the folder itself) and any
    ``obsmat.txt`` below it. A malformed file is skipped and named in ``skipped`` (the shared set has
    one: a cyclist whose 80 first rows repeat one time stamp); raises ``DataFileError`` when the folder
    holds no trajectory at all."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataFileError(folder, None, "no such trajectory folder (--trajectories DIR)")
    out: list[Recording] = []
    skipped: list[str] = []
    for root in (folder, folder / "VRU"):
        for group, kind in VRU_KINDS.items():
            for subset in VRU_SUBSETS:
                for path in sorted((root / group / subset).glob("*.csv"), key=_natural):
                    try:
                        out.append(_vru_file(path, kind, subset))
                    except DataFileError as exc:
                        skipped.append(str(exc))
    for path in sorted(folder.rglob("obsmat.txt")):
        try:
            out.extend(_obsmat(path, path.parent.name.lower()))
        except DataFileError as exc:
            skipped.append(str(exc))
    if not out:
        raise DataFileError(
            folder, None, "no trajectories (cyclists|pedestrians/<subset>/*.csv, or obsmat.txt files)"
        )
    return TrajectoryFolder(tuple(out), tuple(skipped))


def _natural(path: Path) -> list[object]:
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", path.name)]


@dataclass(frozen=True)
class RecordedTrajectory:
    """A recording placed in a scene: rotated by ``yaw`` about its midpoint, which lands on ``anchor``,
    and started at scene time ``start_s`` (its lead-in begins ``LEAD_S`` earlier)."""

    agent: Agent
    recording: Recording
    path: SmoothPath
    start_s: float
    yaw: float
    anchor: np.ndarray  # (2,)
    midpoint: np.ndarray  # (2,) the recording's own midpoint, in its frame
    body: Body | None = None  # its shape (None: its box)

    @property
    def subset(self) -> str:
        return self.recording.subset

    def present(self, t: np.ndarray) -> np.ndarray:
        tau = np.asarray(t, np.float64) - self.start_s
        return (tau >= -LEAD_S) & (tau <= self.path.duration_s + LEAD_S)

    def scored(self, t: np.ndarray) -> np.ndarray:
        """While the recording itself plays (not in its lead-in or lead-out)."""
        tau = np.asarray(t, np.float64) - self.start_s
        return (tau >= 0.0) & (tau <= self.path.duration_s)

    def _planar(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau = np.atleast_1d(np.asarray(t, np.float64)) - self.start_s
        p, v = self.path.at(tau)
        # lead-in and lead-out: at the first and last velocity
        before, after = tau < 0, tau > self.path.duration_s
        p = (
            p
            + v * np.where(before, tau, 0.0)[:, None]
            + v * np.where(after, tau - self.path.duration_s, 0.0)[:, None]
        )
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -s], [s, c]])
        return (p - self.midpoint) @ rot.T + self.anchor, v @ rot.T

    def gone_for(self, t: np.ndarray) -> np.ndarray:
        """Seconds since the agent left the scene (its lead-out ended); negative while it has not."""
        return np.asarray(t, np.float64) - (self.start_s + self.path.duration_s + LEAD_S)

    def where_it_went(self, t: np.ndarray) -> np.ndarray:
        """(N, 2): where the agent would be had it walked on at its last velocity (after it left)."""
        return self._planar(t)[0]

    def travelled(self, t: np.ndarray) -> np.ndarray:
        """Distance covered by ``t`` since the lead-in began (what a gait's phase follows)."""
        grid, covered = self._covered
        return np.interp(np.asarray(t, np.float64) - self.start_s, grid, covered)

    @functools.cached_property
    def _covered(self) -> tuple[np.ndarray, np.ndarray]:
        grid = np.arange(-LEAD_S, self.path.duration_s + LEAD_S + HEADING_STEP_S, HEADING_STEP_S)
        xy, _ = self._planar(grid + self.start_s)
        step = np.hypot(*np.diff(xy, axis=0).T)
        return grid, np.concatenate([[0.0], np.cumsum(step)])

    def speed(self, t: np.ndarray) -> np.ndarray:
        _, v = self._planar(t)
        return np.where(self.present(np.atleast_1d(t)), np.hypot(v[:, 0], v[:, 1]), 0.0)

    def state(self, t: np.ndarray, ground: Ground) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Box centre (N, 3), velocity (N, 3) and heading (N,) at times ``t``, as ``Trajectory.state``."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        xy, v = self._planar(t)
        z = np.asarray(ground.height(xy[:, 0], xy[:, 1])) + self.agent.size[2] / 2
        centre = np.column_stack([xy, np.broadcast_to(z, len(xy))])
        velocity = np.column_stack([v, np.zeros(len(t))])
        heading = self._heading(t)
        absent = ~self.present(t)
        centre[absent] = ABSENT_AT
        velocity[absent] = 0.0
        return centre, velocity, heading

    def _heading(self, t: np.ndarray) -> np.ndarray:
        """Along the velocity; held from the last moment it was fast enough (before it first is: the
        heading it first has), on a 20 Hz grid over the agent's time in the scene."""
        grid, held = self._headings
        index = np.clip(np.searchsorted(grid, t - self.start_s), 0, len(grid) - 1)
        return held[index]

    @functools.cached_property
    def _headings(self) -> tuple[np.ndarray, np.ndarray]:
        grid = np.arange(-LEAD_S, self.path.duration_s + LEAD_S + HEADING_STEP_S, HEADING_STEP_S)
        _, v = self._planar(grid + self.start_s)
        fast = np.hypot(v[:, 0], v[:, 1]) >= HEADING_MIN_SPEED_MPS
        angle = np.arctan2(v[:, 1], v[:, 0])
        if not fast.any():
            return grid, np.full(len(grid), self.yaw)
        last = np.maximum.accumulate(np.where(fast, np.arange(len(grid)), -1))
        last = np.where(last < 0, int(np.argmax(fast)), last)
        return grid, angle[last]


def place(
    recording: Recording,
    agent_id: str,
    start_s: float,
    anchor: np.ndarray,
    yaw: float,
) -> RecordedTrajectory:
    """``recording`` as an agent of the scene (the kind's usual size)."""
    path = SmoothPath(recording)
    p, _ = path.at(np.array([0.0, path.duration_s / 2, path.duration_s]))
    agent = Agent(
        id=agent_id,
        kind=recording.kind,  # type: ignore[arg-type]
        path_m=[tuple(p[0]), tuple(p[2])] if np.any(p[0] != p[2]) else [tuple(p[0]), tuple(p[0] + 0.01)],
        speed_mps=Distribution(mean=0.0),
    )
    return RecordedTrajectory(agent, recording, path, start_s, yaw, np.asarray(anchor, np.float64), p[1])


def half_of(recording: Recording) -> str:
    """ "a" or "b": a split by file that does not change with the folder's other files."""
    return "ab"[zlib.crc32(recording.source.encode()) % 2]


def clearance_m(points: np.ndarray, static: Sequence[StaticBox | Pole]) -> np.ndarray:
    """Each ground point's (N, 2) distance to the nearest static object's footprint (0 inside one)."""
    out = np.full(len(points), np.inf)
    for obj in static:
        if isinstance(obj, Pole):
            d = np.linalg.norm(points - np.asarray(obj.position_m), axis=1) - obj.radius_m
        else:
            yaw = np.radians(obj.yaw_deg)
            c, s = np.cos(yaw), np.sin(yaw)
            local = (points - np.asarray(obj.center_m[:2])) @ np.array([[c, -s], [s, c]])
            outside = np.maximum(np.abs(local) - np.asarray(obj.size_m[:2]) / 2, 0.0)
            d = np.linalg.norm(outside, axis=1)
        out = np.minimum(out, np.maximum(d, 0.0))
    return out


def _clear(placed: RecordedTrajectory, static: Sequence[StaticBox | Pole]) -> bool:
    """Whether the placed path, lead-in and lead-out included, keeps ``KEEP_OUT_M`` from every object."""
    if not static:
        return True
    t = np.arange(placed.start_s - LEAD_S, placed.start_s + placed.path.duration_s + LEAD_S, 0.2)
    return bool(np.all(clearance_m(placed._planar(t)[0], static) >= KEEP_OUT_M))


def schedule(
    spec: RecordedAgents, seed: int, sensor_xy: np.ndarray, static: Sequence[StaticBox | Pole] = ()
) -> list[RecordedTrajectory]:
    """``spec.concurrent`` slots over ``spec.horizon_s``: each slot replays recordings one after another
    (the next one's lead-in starts as the last one's lead-out ends), the first from ``first_at_s``.
    Each (kind, subset) is drawn as often as another, then a recording within it; its midpoint is
    placed in the ring round the sensor at a random bearing, turned by a random angle, drawn again
    until the path keeps clear of the ``static`` objects (``PLACEMENT_TRIES``; a recording that fits
    nowhere is left out). Deterministic per seed."""
    pool = [
        r
        for r in load_folder(spec.path()).recordings
        if r.kind in spec.kinds
        and (spec.subsets is None or r.subset in spec.subsets)
        and (spec.split == "all" or half_of(r) == spec.split)
    ]
    if not pool:
        raise DataFileError(
            spec.path(), None, f"no {'/'.join(spec.kinds)} trajectories in {spec.subsets or 'any'} subset"
        )
    by_group: dict[tuple[str, str], list[Recording]] = {}
    for r in pool:
        by_group.setdefault((r.kind, r.subset), []).append(r)
    groups = [by_group[k] for k in sorted(by_group)]
    rng = np.random.default_rng([seed, 0x7EC0])
    inner, outer = spec.ring_m
    out: list[RecordedTrajectory] = []
    for slot in range(spec.concurrent):
        t = spec.first_at_s + float(rng.uniform(0.0, 4.0))  # the slots fill over 4 s
        while t < spec.horizon_s:
            group = groups[int(rng.integers(len(groups)))]  # each manoeuvre as often, whatever its count
            recording = group[int(rng.integers(len(group)))]
            for _ in range(PLACEMENT_TRIES):
                bearing = float(rng.uniform(-np.pi, np.pi))
                radius = float(np.sqrt(rng.uniform(inner**2, outer**2)))  # uniform over the ring's area
                anchor = sensor_xy + radius * np.array([np.cos(bearing), np.sin(bearing)])
                placed = place(
                    recording,
                    f"rec-{slot:02d}-{len(out):04d}",
                    t + LEAD_S,
                    anchor,
                    float(rng.uniform(-np.pi, np.pi)),
                )
                if _clear(placed, static):
                    out.append(placed)
                    break
            t = placed.start_s + recording.duration_s + LEAD_S
    return out
