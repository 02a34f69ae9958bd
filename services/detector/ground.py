"""Local ground height, learned from background points: a 2D grid of the lowest static point per cell.

It follows a sloped or uneven road (each cell has its own height) where a single height threshold
cannot. Over a cell never observed the ground is unknown, and no point there is removed as ground.
"""

from __future__ import annotations

import numpy as np


class GroundGrid:
    def __init__(self, cell_m: float = 0.5, extent_m: float = 120.0, clearance_m: float = 0.2) -> None:
        self.cell_m = cell_m
        self.extent_m = extent_m
        self.clearance_m = clearance_m
        self.n = int(2 * extent_m / cell_m)
        self.height = np.full(self.n * self.n, np.inf, np.float32)

    def cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ij = np.floor((xy + self.extent_m) / self.cell_m).astype(np.int64)
        inside = np.asarray((ij >= 0).all(axis=1) & (ij < self.n).all(axis=1))
        return ij[:, 0] * self.n + ij[:, 1], inside

    def learn(self, xyz: np.ndarray) -> None:
        cell, inside = self.cells(xyz[:, :2])
        np.minimum.at(self.height, cell[inside], xyz[inside, 2].astype(np.float32))

    def above_ground(self, xyz: np.ndarray) -> np.ndarray:
        """True for points above their cell's ground by more than the clearance (or over unknown ground)."""
        cell, inside = self.cells(xyz[:, :2])
        ground = np.full(len(xyz), -np.inf, np.float32)
        ground[inside] = self.height[cell[inside]]
        ground[~np.isfinite(ground)] = -np.inf
        return xyz[:, 2] > ground + self.clearance_m

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        cell, inside = self.cells(np.atleast_2d(xy))
        out = np.full(len(cell), np.nan)
        known = inside.copy()
        known[inside] = np.isfinite(self.height[cell[inside]])
        out[known] = self.height[cell[known]]
        return out
