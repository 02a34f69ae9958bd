"""Local ground height, learned from background points: a 2D grid of the lowest static point per cell.

It follows a sloped or uneven road (each cell has its own height) where a single height threshold
cannot. Over a cell never observed the ground is unknown, and no point there is removed as ground.

Far out the rings are far apart (a VLP-16 2 m up sees the ground at 23 m and then at 38 m), so fine
cells between them are never observed; for an object's height there, ``height_at`` falls back to a
coarse grid (``coarse_m`` cells), then to the median of the coarse cells seen. Without it a car at
30 m, crossed by one ring, measured 0 m tall (and was no car).
"""

from __future__ import annotations

import numpy as np


class GroundGrid:
    def __init__(
        self, cell_m: float = 0.5, extent_m: float = 120.0, clearance_m: float = 0.2, coarse_m: float = 8.0
    ) -> None:
        self.cell_m = cell_m
        self.coarse_m = coarse_m
        self.extent_m = extent_m
        self.clearance_m = clearance_m
        self.n = int(2 * extent_m / cell_m)
        self.n_coarse = int(2 * extent_m / coarse_m)
        self.height = np.full(self.n * self.n, np.inf, np.float32)
        self.coarse = np.full(self.n_coarse * self.n_coarse, np.inf, np.float32)
        self.overall = np.nan  # the median of the coarse cells seen: the last resort

    def cells(self, xy: np.ndarray, cell_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        size = cell_m or self.cell_m
        n = int(2 * self.extent_m / size)
        ij = np.floor((xy + self.extent_m) / size).astype(np.int64)
        inside = np.asarray((ij >= 0).all(axis=1) & (ij < n).all(axis=1))
        return ij[:, 0] * n + ij[:, 1], inside

    def learn(self, xyz: np.ndarray) -> None:
        z = xyz[:, 2].astype(np.float32)
        for grid, size in ((self.height, self.cell_m), (self.coarse, self.coarse_m)):
            cell, inside = self.cells(xyz[:, :2], size)
            np.minimum.at(grid, cell[inside], z[inside])
        seen = self.coarse[np.isfinite(self.coarse)]
        self.overall = float(np.median(seen)) if len(seen) else np.nan

    def above_ground(self, xyz: np.ndarray) -> np.ndarray:
        """True for points above their cell's ground by more than the clearance (or over unknown ground)."""
        cell, inside = self.cells(xyz[:, :2])
        ground = np.full(len(xyz), -np.inf, np.float32)
        ground[inside] = self.height[cell[inside]]
        ground[~np.isfinite(ground)] = -np.inf
        return xyz[:, 2] > ground + self.clearance_m

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Ground height under each point: its fine cell's, else its coarse cell's, else the median of
        the coarse cells seen (NaN before any ground is learned)."""
        xy = np.atleast_2d(xy)
        out = np.full(len(xy), self.overall)
        for grid, size in ((self.coarse, self.coarse_m), (self.height, self.cell_m)):  # fine wins
            cell, inside = self.cells(xy, size)
            known = inside.copy()
            known[inside] = np.isfinite(grid[cell[inside]])
            out[known] = grid[cell[known]]
        return out
