"""Objects cut in two by something in front of them: merged again, using the revolution's range image.

A pole, a sign or a pedestrian between the sensor and a car hides a vertical strip of the car; in the
ground plane the two visible parts are more than the clustering radius apart, and each alone is
cyclist-sized (a car at 22 m behind a 0.1 m pole loses 0.3 m; one behind a pedestrian loses 1 m or more).
Two clusters are one object when the beams between them (in azimuth, on the rings both are seen on)
returned from nearer than either part: the gap is a shadow, not empty space. Two cyclists riding one
behind the other have a gap whose beams go on past them (to the ground or nothing), and stay two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_RETURN = np.float32(np.inf)


@dataclass(frozen=True)
class OcclusionSettings:
    max_gap_m: float = 2.5  # the widest shadow bridged (a pedestrian close to the sensor casts a wide one)
    max_length_m: float = 6.5  # a merged object is no longer than a long car
    range_step_m: float = 1.0  # the two parts' ranges at the gap may differ this much (plus 3 %)
    occluder_margin_m: float = 0.5  # a shadowing return is at least this much nearer than both parts
    min_shadow_fraction: float = 0.6  # of the gap's returns on the shared rings


def range_image(cell: np.ndarray, range_m: np.ndarray, rings: int, bins: int) -> np.ndarray:
    """(rings, bins) nearest return per ring × azimuth cell of one revolution (inf: no return)."""
    image = np.full(rings * bins, NO_RETURN, np.float32)
    np.minimum.at(image, cell, range_m.astype(np.float32))
    return image.reshape(rings, bins)


@dataclass(frozen=True)
class _Part:
    ring_lo: int
    ring_hi: int
    az_lo: int  # first azimuth bin, going counter-clockwise; az_hi may exceed bins (wrapped)
    az_hi: int
    range_lo_m: float  # range of the point at the low-azimuth edge
    range_hi_m: float  # range of the point at the high-azimuth edge


def _part(cell: np.ndarray, range_m: np.ndarray, bins: int) -> _Part:
    ring, az = np.divmod(cell, bins)
    rel = (az - az[0] + bins // 2) % bins - bins // 2  # unwrapped around the first point
    lo, hi = int(rel.argmin()), int(rel.argmax())
    return _Part(
        int(ring.min()),
        int(ring.max()),
        int(az[0] + rel[lo]),
        int(az[0] + rel[hi]),
        float(range_m[lo]),
        float(range_m[hi]),
    )


def _candidates(parts: list[_Part], bins: int, bin_deg: float, s: OcclusionSettings) -> list[tuple[int, int]]:
    """Pairs (a, b) whose gap from a's high edge to b's low edge is narrow enough and whose ranges at it
    match — all pairs at once, before any range image is read."""
    az_lo = np.array([p.az_lo for p in parts])
    az_hi = np.array([p.az_hi for p in parts])
    r_lo = np.array([p.range_lo_m for p in parts])
    r_hi = np.array([p.range_hi_m for p in parts])
    gap = (az_lo[None, :] - az_hi[:, None]) % bins - 1  # [a, b]: bins strictly between
    near = np.minimum(r_hi[:, None], r_lo[None, :])
    ok = (
        (gap >= 1)
        & (gap * np.deg2rad(bin_deg) * near <= s.max_gap_m)
        & (np.abs(r_hi[:, None] - r_lo[None, :]) <= s.range_step_m + 0.03 * near)
    )
    np.fill_diagonal(ok, False)
    return [(int(a), int(b)) for a, b in zip(*np.nonzero(ok), strict=True)]


def _shadowed(a: _Part, b: _Part, image: np.ndarray, s: OcclusionSettings) -> bool:
    """Whether the azimuth gap from a's high edge to b's low edge is a shadow cast onto both."""
    bins = image.shape[1]
    gap = (b.az_lo - a.az_hi) % bins - 1
    near = min(a.range_hi_m, b.range_lo_m)
    ring_lo, ring_hi = max(a.ring_lo, b.ring_lo), min(a.ring_hi, b.ring_hi)
    if ring_lo > ring_hi:
        return False
    cols = (a.az_hi + 1 + np.arange(gap)) % bins
    seen = image[ring_lo : ring_hi + 1][:, cols]
    returns = np.isfinite(seen)
    shadow = returns & (seen < near - s.occluder_margin_m)
    return int(shadow.sum()) >= 2 and shadow.sum() >= s.min_shadow_fraction * returns.sum()


def _length(xy: np.ndarray) -> float:
    centred = xy - xy.mean(axis=0)
    major = np.linalg.eigh(np.cov(centred.T))[1][:, -1] if len(xy) >= 3 else np.array([1.0, 0.0])
    return float(np.ptp(centred @ major))


def merge_shadowed(
    members: list[np.ndarray],
    cell: np.ndarray,
    range_m: np.ndarray,
    xy: np.ndarray,
    image: np.ndarray,
    bin_deg: float,
    settings: OcclusionSettings | None = None,
) -> list[np.ndarray]:
    """Clusters (index arrays into ``cell``/``range_m``/``xy``) with parts split by a shadow joined."""
    s = settings or OcclusionSettings()
    if len(members) < 2:
        return members
    bins = image.shape[1]
    parts = [_part(cell[m], range_m[m], bins) for m in members]
    parent = list(range(len(members)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in _candidates(parts, bins, bin_deg, s):
        if root(i) == root(j) or not _shadowed(parts[i], parts[j], image, s):
            continue
        joined = np.concatenate([members[k] for k in range(len(members)) if root(k) in (root(i), root(j))])
        if _length(xy[joined]) <= s.max_length_m:
            parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(members)):
        groups.setdefault(root(i), []).append(i)
    return [np.concatenate([members[k] for k in group]) for group in groups.values()]
