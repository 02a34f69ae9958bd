"""Static background as a range image: one cell per laser ring × azimuth bin, holding the range at which
that beam meets the static scene.

Why a range image and not an occupancy grid: a cell is addressed directly from each point's ring and
azimuth (no 3D hashing), it is occlusion-aware by construction (an object in front of a wall is simply
"closer than the wall"), and its size is fixed (16 × 1800 cells for a VLP-16 at 0.2°);
``arcas bench detector`` times it per revolution.

Learning: for the first ``learn_s`` seconds each cell keeps the few ranges it reads again and again
(``LEARN_MODES`` of them, each with how often and over how long it was read), and the background is
the farthest one read at least ``min_support`` times over at least half the learning: a static
surface. Moving agents only ever shorten a beam, and come and go within a few turns; a mixed pixel (a
beam that straddled an edge, returning a range between the two surfaces) lands somewhere new each
turn: neither is read at one range all along. A cell with no such range keeps the farthest it read
(something passing in front of a surface hides it only for a while). A cell on a static edge (the
corner of a parked car, with the road behind it) reads both surfaces all along, one turn or the other
as the rotor's phase moves: the nearer one is kept as well (``near_m``) and explains a return as
much as the farther one does. After that a
point is foreground when it is closer than the background by more than ``margin``. Something that
stops (a parked car, a waiting pedestrian) is absorbed only after staying put for ``absorb_after_s``;
a cell that starts reading farther (a parked car drove off) follows after ``release_after_s``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

NO_BACKGROUND = np.float32(np.inf)


@dataclass(frozen=True)
class BackgroundSettings:
    azimuth_bin_deg: float = 0.2
    learn_s: float = 3.0
    margin_m: float = 0.3
    margin_per_m: float = 0.01  # the margin grows with range: noise and beam width grow with it
    absorb_after_s: float = 30.0
    release_after_s: float = 1.0
    follow_rate: float = 0.05  # how fast a cell follows small changes of its static range
    neighbour_bins: int = 2  # azimuth bins either side whose background also explains a return
    min_support: int = 3  # revolutions a range must be read in (within the margin) to be a surface


LEARN_MODES = 4  # ranges kept per cell while learning: the static surface, and room for what passes


class RangeImageBackground:
    def __init__(self, rings: int, settings: BackgroundSettings | None = None) -> None:
        self.settings = settings or BackgroundSettings()
        self.bins = round(360.0 / self.settings.azimuth_bin_deg)
        self.rings = rings
        shape = (rings, self.bins)
        self.range_m = np.full(shape, 0.0, np.float32)  # learning: the farthest seen so far
        self._modes_m = np.zeros((LEARN_MODES, rings * self.bins), np.float32)  # learning: ranges read
        self._support = np.zeros((LEARN_MODES, rings * self.bins), np.int32)  # ... and how often
        self._first = np.zeros((LEARN_MODES, rings * self.bins), np.int32)  # ... from which revolution
        self._last = np.zeros((LEARN_MODES, rings * self.bins), np.int32)  # ... to which
        self.near_m = np.full(shape, NO_BACKGROUND, np.float32)  # a static edge's nearer surface
        self.candidate_m = np.full(shape, NO_BACKGROUND, np.float32)
        self.candidate_since = np.full(shape, np.nan, np.float64)
        self.started_s: float | None = None
        self.learned = False
        self.frames = 0

    @property
    def state(self) -> str:
        return "ready" if self.learned else "learning"

    def cells(self, ring: np.ndarray, azimuth_deg: np.ndarray) -> np.ndarray:
        az_bin = (azimuth_deg / self.settings.azimuth_bin_deg).astype(np.int64) % self.bins
        return ring.astype(np.int64) * self.bins + az_bin

    def cells_and_ranges(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A cloud's points (``POINT_DTYPE``): each one's ``cells`` and its range from the sensor
        (float32, as ``sqrt(x² + y² + z²)`` on the float32 fields), in one compiled pass."""
        return _cells_and_ranges(
            points["ring"],
            points["azimuth_deg"],
            points["x"],
            points["y"],
            points["z"],
            np.float32(self.settings.azimuth_bin_deg),
            self.bins,
        )

    def warm_up(self, points: np.ndarray) -> None:
        """Run the compiled passes once on ``points`` (typed as the clouds will be), changing nothing."""
        cell, range_m = self.cells_and_ranges(points)
        flat = self.range_m.reshape(-1).copy()
        closer, farther, finite = _against(flat, cell, range_m, *self._margin32)
        _follow(flat, cell, range_m, ~closer & ~farther & finite, np.float32(self.settings.follow_rate))

    @property
    def _margin32(self) -> tuple[np.float32, np.float32]:
        # as ``margin`` computes it on float32 ranges (a Python float meets them as float32)
        return np.float32(self.settings.margin_m), np.float32(self.settings.margin_per_m)

    def margin(self, background_m: np.ndarray) -> np.ndarray:
        s = self.settings
        return s.margin_m + s.margin_per_m * np.where(np.isfinite(background_m), background_m, 0.0)

    def update(
        self,
        ring: np.ndarray,
        azimuth_deg: np.ndarray,
        range_m: np.ndarray,
        stamp_s: float,
        cell: np.ndarray | None = None,
    ) -> np.ndarray:
        """Classify one revolution's points (True = foreground) and update the model with them
        (``cell``: the points' ``cells``, when the caller has them already)."""
        self.frames += 1
        if cell is None:
            cell = self.cells(ring, azimuth_deg)
        flat = self.range_m.reshape(-1)
        if self.started_s is None:
            self.started_s = stamp_s
        if not self.learned:
            np.maximum.at(flat, cell, range_m.astype(np.float32))
            self._learn(cell, range_m)
            if stamp_s - self.started_s >= self.settings.learn_s:
                self.learned = True
                static = (self._support >= self.settings.min_support) & (
                    self._last - self._first >= self.frames // 2
                )
                surface = np.where(static, self._modes_m, 0.0).max(axis=0)
                nearest = np.where(static, self._modes_m, np.inf).min(axis=0)
                self.near_m.reshape(-1)[:] = np.where(nearest < surface, nearest, NO_BACKGROUND)
                flat[:] = np.where(surface > 0.0, surface, flat)
                flat[flat == 0.0] = NO_BACKGROUND  # never seen: no static surface on that beam
                self._modes_m = np.zeros((0, 0), np.float32)  # not needed any more
                self._support = self._first = self._last = np.zeros((0, 0), np.int32)
            return np.zeros(len(range_m), bool)
        closer, farther, finite = _against(flat, cell, range_m, *self._margin32)
        if closer.any():  # the nearer surface of a static edge
            near = self.near_m.reshape(-1)[cell[closer]]
            closer[closer] = ~(np.abs(range_m[closer] - near) < self.margin(near))
        if closer.any():  # an object's edge: the rotor phase differs every turn, so an edge bin sometimes
            # sees the object and sometimes what is behind it; a return that matches a neighbour bin's
            # background is background
            closer[closer] = ~self._matches_neighbour(cell[closer], range_m[closer])
        static = ~closer & ~farther & finite
        # follow small changes of static surfaces (rain, vegetation, drift)
        _follow(flat, cell, range_m, static, np.float32(self.settings.follow_rate))
        self._candidates(
            cell[closer | farther], range_m[closer | farther], farther[closer | farther], stamp_s
        )
        return closer

    def _learn(self, cell: np.ndarray, range_m: np.ndarray) -> None:
        """Count this revolution's reading of each cell (its farthest return) towards the range it
        repeats, or start a new range in place of the least read one."""
        frame = np.zeros(self.rings * self.bins, np.float32)
        np.maximum.at(frame, cell, range_m.astype(np.float32))
        seen = np.nonzero(frame > 0.0)[0]
        value = frame[seen]
        modes, support = self._modes_m[:, seen], self._support[:, seen]
        matches = (support > 0) & (np.abs(modes - value) < self.margin(value))
        matched = matches.any(axis=0)
        slot = np.where(matched, matches.argmax(axis=0), support.argmin(axis=0))
        column = np.arange(len(seen))
        count = np.where(matched, support[slot, column] + 1, 1)
        mean = np.where(matched, modes[slot, column] + (value - modes[slot, column]) / count, value)
        self._modes_m[slot, seen] = mean
        self._support[slot, seen] = count
        self._first[slot[~matched], seen[~matched]] = self.frames
        self._last[slot, seen] = self.frames

    def _matches_neighbour(self, cell: np.ndarray, range_m: np.ndarray) -> np.ndarray:
        ring, az = np.divmod(cell, self.bins)
        flat = self.range_m.reshape(-1)
        match = np.zeros(len(cell), bool)
        for shift in range(-self.settings.neighbour_bins, self.settings.neighbour_bins + 1):
            if shift == 0:
                continue
            background = flat[ring * self.bins + (az + shift) % self.bins]
            match |= np.abs(range_m - background) < self.margin(background)
        return match

    def _candidates(self, cell: np.ndarray, range_m: np.ndarray, farther: np.ndarray, stamp_s: float) -> None:
        """A cell that keeps reading the same non-background range becomes background after a while."""
        cand = self.candidate_m.reshape(-1)
        since = self.candidate_since.reshape(-1)
        same = np.abs(cand[cell] - range_m) < self.margin(range_m)
        restart = ~same
        cand[cell[restart]] = range_m[restart]
        since[cell[restart]] = stamp_s
        wait = np.where(farther, self.settings.release_after_s, self.settings.absorb_after_s)
        absorb = same & (stamp_s - since[cell] >= wait)
        flat = self.range_m.reshape(-1)
        flat[cell[absorb]] = range_m[absorb]
        cand[cell[absorb]] = NO_BACKGROUND

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(
            tmp,
            range_m=self.range_m,
            near_m=self.near_m,
            learned=self.learned,
            rings=self.rings,
            bins=self.bins,
            azimuth_bin_deg=self.settings.azimuth_bin_deg,
        )
        tmp.replace(path)

    @classmethod
    def load(
        cls, path: Path, rings: int, settings: BackgroundSettings | None = None
    ) -> RangeImageBackground | None:
        """The model saved at ``path``, or None if there is none that fits this sensor."""
        model = cls(rings, settings)
        try:
            with np.load(path) as data:
                if (
                    int(data["rings"]) != rings
                    or int(data["bins"]) != model.bins
                    or not bool(data["learned"])
                ):
                    return None
                model.range_m = data["range_m"].astype(np.float32)
                if "near_m" in data:  # a model saved before static edges were kept has none
                    model.near_m = data["near_m"].astype(np.float32)
        except (OSError, KeyError, ValueError):
            return None
        model.learned = True
        model.started_s = -np.inf
        return model


@numba.njit(cache=True, nogil=True)
def _against(
    flat: np.ndarray, cell: np.ndarray, range_m: np.ndarray, margin_m: np.float32, margin_per_m: np.float32
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Per return, against its cell's background (``margin`` on float32, as numpy has it): closer by
    more than the margin, farther by more than it, and whether the cell has a background. One pass over
    the revolution's 28,800 returns, where the same in numpy took seven (about 0.2 ms)."""
    n = len(cell)
    closer, farther, finite = np.empty(n, np.bool_), np.empty(n, np.bool_), np.empty(n, np.bool_)
    zero = np.float32(0.0)
    for i in range(n):
        background = flat[cell[i]]
        known = np.isfinite(background)
        margin = margin_m + margin_per_m * (background if known else zero)
        closer[i] = range_m[i] < background - margin
        farther[i] = known and range_m[i] > background + margin
        finite[i] = known
    return closer, farther, finite


@numba.njit(cache=True, nogil=True)
def _follow(
    flat: np.ndarray, cell: np.ndarray, range_m: np.ndarray, static: np.ndarray, rate: np.float32
) -> None:  # pragma: no cover - compiled
    """``flat[cell[static]] += rate * (range_m[static] - flat[cell[static]])`` as numpy does it: every
    new value from the cells as they were, written in order (of two returns in one cell, the last)."""
    new = np.empty(len(cell), np.float32)
    for i in range(len(cell)):
        if static[i]:
            new[i] = flat[cell[i]] + rate * (range_m[i] - flat[cell[i]])
    for i in range(len(cell)):
        if static[i]:
            flat[cell[i]] = new[i]


@numba.njit(cache=True, nogil=True)
def _cells_and_ranges(
    ring: np.ndarray,
    azimuth_deg: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    bin_deg: np.float32,
    bins: int,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    cell, range_m = np.empty(len(ring), np.int64), np.empty(len(ring), np.float32)
    for i in range(len(ring)):
        cell[i] = np.int64(ring[i]) * bins + np.int64(azimuth_deg[i] / bin_deg) % bins
        range_m[i] = np.sqrt(x[i] * x[i] + y[i] * y[i] + z[i] * z[i])
    return cell, range_m
