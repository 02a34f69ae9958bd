"""Mixed pixels: returns from a beam that straddled an edge, lying in the empty space between the front
and the back surface.

A laser beam is not a line: where it grazes the edge of a person, a car or a wall, part of it goes on
to whatever is behind, and the sensor can report one range between the two. Such a return is closer
than the background, so it is foreground, but it belongs to no object: it floats alone, its
neighbouring beams end on the two real surfaces, far from it in range. A real object's return has a
neighbour at about its own range on the same ring (the next firing, 0.2° away) or on the next ring
(its own surface continues), unless the object is narrower than one firing step: a pole far away is
still tall enough for two rings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MixedPixelSettings:
    enabled: bool = True
    tolerance_m: float = 0.15  # a neighbour within this much of a return's range (plus the share below)
    tolerance_per_m: float = 0.01  # ... grows with range: a surface seen slantwise spreads in range
    azimuth_bins: int = 2  # the same ring's neighbours this many bins either side
    rings: int = 1  # the neighbouring rings this far up and down (same bin, ±1 bin)


def between_surfaces(
    cell: np.ndarray, range_m: np.ndarray, image: np.ndarray, bins: int, s: MixedPixelSettings
) -> np.ndarray:
    """Per foreground return: whether it lies between its two neighbours on the same ring (the nearest
    return within ``azimuth_bins`` either side in the revolution's range ``image``, flat, inf where
    none), away from both: a beam that straddled the edge between them."""
    if len(cell) == 0 or not s.enabled:
        return np.zeros(len(cell), bool)
    ring, az = np.divmod(cell, bins)
    sides = []
    for direction in (-1, 1):
        side = np.full(len(cell), np.inf, np.float32)
        for step in range(s.azimuth_bins, 0, -1):  # the nearest bin with a return wins
            value = image[ring * bins + (az + direction * step) % bins]
            side = np.where(np.isfinite(value), value, side)
        sides.append(side)
    left, right = sides
    tolerance = s.tolerance_m + s.tolerance_per_m * range_m
    away = (np.abs(range_m - left) > tolerance) & (np.abs(range_m - right) > tolerance)
    between = (range_m > np.minimum(left, right)) & (range_m < np.maximum(left, right))
    return away & between & np.isfinite(left) & np.isfinite(right)


def isolated(
    cell: np.ndarray, range_m: np.ndarray, rings: int, bins: int, s: MixedPixelSettings
) -> np.ndarray:
    """Per foreground return (its range-image ``cell`` = ring × bins + azimuth bin, and its range):
    whether no other foreground return near it in the range image lies at about its range."""
    n = len(cell)
    if n == 0 or not s.enabled:
        return np.zeros(n, bool)
    order = np.argsort(cell, kind="stable")
    sorted_cell, sorted_range = cell[order], range_m[order]
    ring, az = np.divmod(cell, bins)
    tolerance = s.tolerance_m + s.tolerance_per_m * range_m
    near = np.zeros(n, bool)
    shifts = [(0, d) for d in range(-s.azimuth_bins, s.azimuth_bins + 1) if d]
    shifts += [(dr, d) for dr in range(-s.rings, s.rings + 1) if dr for d in (-1, 0, 1)]
    for dr, da in shifts:
        other_ring = ring + dr
        inside = (other_ring >= 0) & (other_ring < rings)
        other = other_ring * bins + (az + da) % bins
        at = np.searchsorted(sorted_cell, other)
        at = np.minimum(at, n - 1)
        found = inside & (sorted_cell[at] == other)
        near |= found & (np.abs(sorted_range[at] - range_m) < tolerance)
    # a cell can hold two returns (two firings in one bin): each is the other's neighbour
    same = np.zeros(n, bool)
    dup = sorted_cell[1:] == sorted_cell[:-1]
    close = dup & (np.abs(sorted_range[1:] - sorted_range[:-1]) < tolerance[order][1:])
    same[order[1:][close]] = True
    same[order[:-1][close]] = True
    return ~(near | same)
