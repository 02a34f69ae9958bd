"""Foreground points to objects: connected components in the ground plane with a range-adaptive radius.

Clustering in (x, y) after the ground is removed makes the 2° gap between VLP-16 rings irrelevant (a car
at 30 m does not split into ring bands as it does in 3D DBSCAN with a fixed eps), and the radius grows
with range because points spread out (0.2° apart: 0.14 m at 40 m). Few points make an object, so a
pedestrian at 35 m (4-5 points) is still one.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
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
    its cell's label; ``min_points`` still counts points.
    """
    n = len(xy)
    if n == 0:
        return np.empty(0, np.int64)
    keys = np.floor(xy / cell_m).astype(np.int64)
    cells, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    centres = (cells + 0.5) * cell_m
    cell_range = np.full(len(cells), np.inf)
    np.minimum.at(cell_range, inverse, range_m)
    radius = eps_m + eps_per_m * cell_range
    pairs = cKDTree(centres).query_pairs(float(radius.max()) + cell_m, output_type="ndarray")
    if len(pairs):
        d = np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
        pairs = pairs[d < np.maximum(radius[pairs[:, 0]], radius[pairs[:, 1]]) + cell_m]
    m = len(cells)
    graph = (
        coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
        if len(pairs)
        else coo_matrix((m, m))
    )
    _, cell_labels = connected_components(graph, directed=False)
    labels = cell_labels[inverse]
    sizes = np.bincount(labels)
    labels = np.where(sizes[labels] >= min_points, labels, -1)
    keep = np.unique(labels[labels >= 0])
    remap = np.full(int(labels.max()) + 2, -1)
    remap[keep] = np.arange(len(keep))
    return np.where(labels >= 0, remap[labels], -1)
