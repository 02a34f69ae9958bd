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
    lone_factor: float = 2.0  # a lone return has no neighbour within this many tolerances of its range


def between_surfaces(
    cell: np.ndarray, range_m: np.ndarray, image: np.ndarray, bins: int, s: MixedPixelSettings
) -> np.ndarray:
    """Per foreground return: whether it lies between its two neighbours on the same ring, away from
    both, while each neighbour lies flat on its own surface (its next neighbour outwards at about its
    range): a beam that straddled the edge between two surfaces. ``image``: the revolution's ranges,
    flat (ring × bins + azimuth bin), inf where no return. A return on a surface seen slantwise lies
    between its neighbours too, but they go on stepping away in range: it is kept."""
    if len(cell) == 0 or not s.enabled:
        return np.zeros(len(cell), bool)
    ring, az = np.divmod(cell, bins)
    tolerance = s.tolerance_m + s.tolerance_per_m * range_m
    flags = []
    for direction in (-1, 1):
        at = [image[ring * bins + (az + direction * step) % bins] for step in (1, 2, 3)]
        # the nearest return on this side (one empty bin allowed), and the one beyond it
        first = np.where(np.isfinite(at[0]), at[0], at[1])
        beyond = np.where(np.isfinite(at[0]), at[1], at[2])
        with np.errstate(invalid="ignore"):  # no return on either (inf - inf): not flat
            flat = np.abs(beyond - first) < s.tolerance_m + s.tolerance_per_m * first
        flags.append((first, flat))
    (left, left_flat), (right, right_flat) = flags
    away = (np.abs(range_m - left) > tolerance) & (np.abs(range_m - right) > tolerance)
    between = (range_m > np.minimum(left, right)) & (range_m < np.maximum(left, right))
    return away & between & left_flat & right_flat


def isolated(
    cell: np.ndarray, range_m: np.ndarray, image: np.ndarray, rings: int, bins: int, s: MixedPixelSettings
) -> np.ndarray:
    """Per foreground return: whether no return around it in the revolution's range ``image`` (flat,
    inf where none) lies at about its range, on its ring (``azimuth_bins`` either side) or on the
    rings next to it: a lone mixed pixel. Any real surface goes on beside or above a return of it, a
    slanted one above it (a car's side), a flat one beside it (its roof)."""
    if len(cell) == 0 or not s.enabled:
        return np.zeros(len(cell), bool)
    ring, az = np.divmod(cell, bins)
    tolerance = s.lone_factor * (s.tolerance_m + s.tolerance_per_m * range_m)
    near = np.zeros(len(cell), bool)
    shifts = [(0, d) for d in range(-s.azimuth_bins, s.azimuth_bins + 1) if d]
    shifts += [(dr, d) for dr in range(-s.rings, s.rings + 1) if dr for d in (-1, 0, 1)]
    for dr, da in shifts:
        other_ring = ring + dr
        inside = (other_ring >= 0) & (other_ring < rings)
        other = image[np.clip(other_ring, 0, rings - 1) * bins + (az + da) % bins]
        near |= inside & (np.abs(other - range_m) < tolerance)
    return ~near
