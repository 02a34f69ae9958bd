"""Foreground points to objects: connected components in the ground plane with a range-adaptive radius.

Clustering in (x, y) after the ground is removed makes the 2° gap between VLP-16 rings irrelevant (a car
at 30 m does not split into ring bands as it does in 3D DBSCAN with a fixed eps), and the radius grows
with range because points spread out (0.2° apart: 0.14 m at 40 m). Few points make an object, so a
pedestrian at 35 m (4-5 points) is still one.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy.spatial import cKDTree


def cluster(
    xy: np.ndarray,
    range_m: np.ndarray,
    eps_m: float = 0.45,
    eps_per_m: float = 0.012,
    min_points: int = 3,
    cell_m: float = 0.05,
) -> np.ndarray:
    """Label per point (-1 = too small a group). Two points join when closer than the larger of their radii.

    Points are first collapsed onto a ``cell_m`` grid (a car a few metres away returns thousands of
    points 2 cm apart; its cells carry the same shape), the cells are clustered, and every point takes
    its cell's label; ``min_points`` still counts points. Labels are numbered in the order of each
    group's first cell (cells sorted by x then y index), as scipy's ``connected_components`` numbers
    them (``tests/test_detector.py`` holds the two to the same labels).
    """
    n = len(xy)
    if n == 0:
        return np.empty(0, np.int64)
    cells, inverse = grid_cells(xy, cell_m)
    centres = (cells + 0.5) * cell_m
    cell_range = np.full(len(cells), np.inf)
    np.minimum.at(cell_range, inverse, range_m)
    radius = eps_m + eps_per_m * cell_range
    pairs = cKDTree(centres).query_pairs(float(radius.max()) + cell_m, output_type="ndarray")
    roots = joined_components(centres, radius, pairs.astype(np.int64).reshape(-1, 2), cell_m)
    _, cell_labels = np.unique(roots, return_inverse=True)  # numbered by each group's first cell
    labels = cell_labels.reshape(-1)[inverse]
    sizes = np.bincount(labels)
    labels = np.where(sizes[labels] >= min_points, labels, -1)
    keep = np.unique(labels[labels >= 0])
    remap = np.full(int(labels.max()) + 2, -1)
    remap[keep] = np.arange(len(keep))
    return np.where(labels >= 0, remap[labels], -1)


def grid_cells(xy: np.ndarray, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The occupied ``cell_m`` cells (M, 2) as integer indices sorted by x then y, and each point's cell.

    One int64 key per cell (x index in the high 32 bits, y offset to be non-negative in the low ones):
    ``np.unique`` on it is 10× faster than on the (N, 2) rows and sorts the same way."""
    keys = np.floor(xy / cell_m).astype(np.int64)
    flat = (keys[:, 0] << 32) + (keys[:, 1] + (1 << 31))
    unique, inverse = np.unique(flat, return_inverse=True)
    cells = np.stack([unique >> 32, (unique & 0xFFFFFFFF) - (1 << 31)], axis=1)
    return cells, inverse.reshape(-1)


@numba.njit(cache=True, nogil=True)
def joined_components(
    centres: np.ndarray, radius: np.ndarray, pairs: np.ndarray, slack: float
) -> np.ndarray:  # pragma: no cover - compiled
    """``components`` of the candidate ``pairs`` that are closer than the larger of their two radii plus
    ``slack``: the distance test in the same loop (as numpy over 17k candidate pairs it took 1.2 ms, six
    times the search that found them)."""
    kept = np.empty((len(pairs), 2), np.int64)
    n = 0
    for k in range(len(pairs)):
        a, b = pairs[k, 0], pairs[k, 1]
        dx, dy = centres[a, 0] - centres[b, 0], centres[a, 1] - centres[b, 1]
        if math.sqrt(dx * dx + dy * dy) < max(radius[a], radius[b]) + slack:
            kept[n, 0], kept[n, 1] = a, b
            n += 1
    return components(len(centres), kept[:n])


@numba.njit(cache=True, nogil=True)
def components(m: int, pairs: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Connected components of m nodes joined by ``pairs`` (K, 2): each node's root, the smallest node of
    its component (union-find with path halving; the smaller root always wins)."""
    parent = np.arange(m)
    for k in range(len(pairs)):
        a = pairs[k, 0]
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        b = pairs[k, 1]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a < b:
            parent[b] = a
        elif b < a:
            parent[a] = b
    roots = np.empty(m, np.int64)
    for i in range(m):
        r = i
        while parent[r] != r:
            r = parent[r]
        roots[i] = r
    return roots
