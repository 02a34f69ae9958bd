"""A target's likely futures along the paths of the site, and the risk they add up to. Pure.

A straight line (or a constant-turn arc) sees a car on a curve conflict only once it has begun to
turn; the site's paths (``shared.schemas.paths``) see it from where the car is. For each moving target
of a known class, every path of its group it can be on gives one future — the target keeps its speed
along the path's centre-line, at its present lateral offset — with a likelihood from how far off the
centre-line it is (σ: the path's width there) and how far its heading is from the path's
(σ: ``heading_sd_deg``). Paths that pass the same place divide it by the tracks that took each
(branch shares). The paths together get the share ``L / (L + off_path_likelihood)`` of the best
likelihood L against a target off every path (less a floor kept for the straight-line future,
``straight_floor``); the straight-line future the rest: a target off every path is predicted as today.

The risk of a pair (a wearer, a target) is then the level some futures reach with probability at
least ``p_alert`` (``high`` if P(high) ≥ p_alert, else ``medium`` if P(medium or worse) ≥ p_alert),
each future's level by the same rule as the straight-line one (``risk.py``); the closest approach,
TTC and EIP shown are those of the most likely future at that level.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from shared.schemas import GROUP_OF_CLASS, PATH_GROUPS, PathSet, SitePath

GROUP_CODE: dict[str, int] = {group: k for k, group in enumerate(PATH_GROUPS)}


@dataclass(frozen=True)
class FutureSettings:
    min_speed_mps: float = 0.5  # slower targets get the straight-line future only (a standing car)
    heading_sd_deg: float = 25.0
    # A target's class is a guess (a car seen end-on from afar is often a "cyclist"): the paths of
    # another group are candidates too, at this factor (an unknown object's, at unknown_factor), and
    # a speed unlike the path's tells them apart (σ: speed_sd_share of the path's speed + speed_sd_mps)
    other_group_factor: float = 0.3
    unknown_factor: float = 0.5
    speed_sd_share: float = 0.3
    speed_sd_mps: float = 1.0
    # the road goes on where the tracks that made a path began or ended (they begin where the sensor
    # first confirms them): a path is extended this far straight from either end
    extend_m: float = 15.0
    straight_floor: float = 0.1
    off_path_likelihood: float = 0.05
    min_likelihood: float = 0.05
    reach_m: float = 4.0  # paths farther than this from a target are not candidates
    max_futures: int = 4  # per target, the most likely
    p_alert: float = 0.3


@dataclass(frozen=True)
class Futures:
    """F futures of n targets, sampled at the hazard horizon's times."""

    target: np.ndarray  # (F,) which target
    weight: np.ndarray  # (F,) probability
    xy: np.ndarray  # (F, T, 2) site frame
    path_id: np.ndarray  # (F,)
    straight: np.ndarray  # (n,) the straight-line future's probability

    @classmethod
    def none(cls, n: int, samples: int) -> Futures:
        return cls(np.zeros(0, int), np.zeros(0), np.zeros((0, samples, 2)), np.zeros(0, int), np.ones(n))


class PathIndex:
    """A path set made ready for prediction: every centre-line sample of every path in one set of arrays
    (with its path's arc length, direction, width, speed, tracks), and one arc-length axis through all
    paths, with gaps between them, on which every future of an update is interpolated at once."""

    GAP_M = 1.0e4

    def __init__(self, paths: PathSet, settings: FutureSettings | None = None) -> None:
        self.settings = settings or FutureSettings()
        self.paths = [self._extended(path, self.settings.extend_m) for path in paths.paths]
        k_count = len(self.paths)
        self.start = np.zeros(k_count + 1, int)
        self.length = np.zeros(k_count)
        self.offset = np.zeros(k_count)
        self.path_ids = np.array([p.path_id for p in self.paths], int)
        self.group_code = np.array([GROUP_CODE[p.group] for p in self.paths], int)
        arcs, dirs = [], []
        offset = 0.0
        for k, path in enumerate(self.paths):
            c = path.centre_m
            arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(c, axis=0).T))])
            d = np.gradient(c, axis=0)
            dirs.append(d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None])
            arcs.append(arc)
            self.start[k + 1] = self.start[k] + len(c)
            self.length[k], self.offset[k] = arc[-1], offset
            offset += arc[-1] + self.GAP_M
        empty = np.zeros((0, 2))
        self.points = np.vstack([p.centre_m for p in self.paths]) if self.paths else empty
        self.dirs = np.vstack(dirs) if dirs else empty
        self.arc = np.concatenate(arcs) if arcs else np.zeros(0)
        self.owner = np.repeat(np.arange(k_count), np.diff(self.start))
        self.axis = self.arc + self.offset[self.owner]  # increasing through every path
        self.width = np.concatenate([p.width_m for p in self.paths]) if self.paths else np.zeros(0)
        self.speed = np.concatenate([p.speed_mps for p in self.paths]) if self.paths else np.zeros(0)
        self.tracks = (
            np.concatenate([p.tracks for p in self.paths]).astype(np.float64) if self.paths else np.zeros(0)
        )

    @staticmethod
    def _extended(path: SitePath, extend_m: float) -> SitePath:
        c = path.centre_m
        if extend_m <= 0 or len(c) < 2:
            return path
        steps = np.arange(1, int(np.ceil(extend_m)) + 1, dtype=np.float64)[:, None] * (
            extend_m / np.ceil(extend_m)
        )
        reach = min(5, len(c) - 1)  # the direction over its first (last) few metres, not one jittery step
        start, end = c[reach] - c[0], c[-1] - c[-1 - reach]
        head = c[0] - start / max(float(np.hypot(*start)), 1e-9) * steps[::-1]
        tail = c[-1] + end / max(float(np.hypot(*end)), 1e-9) * steps
        k = len(steps)

        def pad(values: np.ndarray) -> np.ndarray:
            return np.concatenate([np.full(k, values[0]), values, np.full(k, values[-1])])

        return path.model_construct(
            path_id=path.path_id,
            group=path.group,
            source=path.source,
            centre_m=np.vstack([head, c, tail]),
            width_m=pad(path.width_m),
            speed_mps=pad(path.speed_mps),
            tracks=pad(path.tracks),
        )

    def futures(
        self,
        classes: Sequence[str],
        position: np.ndarray,
        velocity: np.ndarray,
        times: np.ndarray,
        consider: np.ndarray | None = None,
    ) -> Futures:
        """Futures of targets at ``position`` (n, 2) moving at ``velocity`` (n, 2), of these classes;
        ``consider`` (n,) bool: only these (others get the straight-line future alone)."""
        cfg = self.settings
        n, samples = len(classes), len(times)
        if not self.paths or n == 0:
            return Futures.none(n, samples)
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        moving = speed >= cfg.min_speed_mps
        if consider is not None:
            moving &= consider
        ms = np.flatnonzero(moving)
        if not len(ms):
            return Futures.none(n, samples)
        # each considered target's nearest sample on each path
        nearest, near_d = _nearest_per_path(
            np.ascontiguousarray(position[ms], np.float64), self.points, self.start
        )
        row, col = np.nonzero(near_d <= cfg.reach_m)
        if not len(row):
            return Futures.none(n, samples)
        m, j, k = ms[row], nearest[row, col], col
        rel = position[m] - self.points[j]
        dirs = self.dirs[j]
        along = np.sum(rel * dirs, axis=1)
        lateral = rel[:, 1] * dirs[:, 0] - rel[:, 0] * dirs[:, 1]
        unit = velocity[m] / speed[m, None]
        cos = np.clip(np.sum(unit * dirs, axis=1), -1.0, 1.0)
        speed_sd = cfg.speed_sd_share * self.speed[j] + cfg.speed_sd_mps
        likelihood = np.exp(
            -0.5 * (lateral / self.width[j]) ** 2
            - 0.5 * (np.arccos(cos) / np.radians(cfg.heading_sd_deg)) ** 2
            - 0.5 * ((speed[m] - self.speed[j]) / speed_sd) ** 2
        )
        target_group = np.array([GROUP_CODE.get(GROUP_OF_CLASS.get(c, ""), -1) for c in classes])[m]
        likelihood *= np.where(
            target_group < 0,
            cfg.unknown_factor,
            np.where(target_group == self.group_code[k], 1.0, cfg.other_group_factor),
        )
        share = likelihood * np.maximum(self.tracks[j], 1.0)
        keep = likelihood >= cfg.min_likelihood
        # the likeliest max_futures per target
        order = np.lexsort((-share, m))
        order = order[keep[order]]
        m_sorted = m[order]
        first = np.searchsorted(m_sorted, m_sorted, side="left")
        order = order[np.arange(len(order)) - first < cfg.max_futures]
        if not len(order):
            return Futures.none(n, samples)
        m, j, k = m[order], j[order], k[order]
        along, lateral, likelihood, share = along[order], lateral[order], likelihood[order], share[order]
        best = np.zeros(n)
        np.maximum.at(best, m, likelihood)
        total = np.bincount(m, weights=share, minlength=n)
        # on a path against off every path: the off-path density is the kernel's value ~2.4 σ out
        mass = (1.0 - cfg.straight_floor) * best / (best + cfg.off_path_likelihood)
        straight = 1.0 - mass
        weight = mass[m] * share / total[m]
        xy = self._along(k, self.arc[j] + along, speed[m], lateral, times)
        return Futures(m, weight, xy, self.path_ids[k], straight)

    def _along(
        self, k: np.ndarray, s0: np.ndarray, speed: np.ndarray, lateral: np.ndarray, times: np.ndarray
    ) -> np.ndarray:
        """(F, T, 2): from arc length ``s0`` along path k at ``speed``, ``lateral`` to its left, at each
        of ``times``; straight on past the path's end."""
        s = s0[:, None] + speed[:, None] * times[None, :]
        end = self.length[k][:, None]
        where = self.offset[k][:, None] + np.clip(s, 0.0, end)
        x = np.interp(where, self.axis, self.points[:, 0])
        y = np.interp(where, self.axis, self.points[:, 1])
        dx = np.interp(where, self.axis, self.dirs[:, 0])
        dy = np.interp(where, self.axis, self.dirs[:, 1])
        norm = np.maximum(np.hypot(dx, dy), 1e-9)
        dx, dy = dx / norm, dy / norm
        beyond = np.maximum(s - end, 0.0)
        side = lateral[:, None]
        return np.stack([x - dy * side + dx * beyond, y + dx * side + dy * beyond], axis=2)


def closest_on_futures(
    futures: Futures, wearer_p: np.ndarray, wearer_v: np.ndarray, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(H, F) closest approach of each wearer (site frame, walking straight) to each future, and when
    (the first sample at the least distance)."""
    f8 = np.float64
    closest, at = _closest_on_futures(
        np.ascontiguousarray(futures.xy, f8),
        np.ascontiguousarray(wearer_p, f8),
        np.ascontiguousarray(wearer_v, f8),
        np.ascontiguousarray(times, f8),
    )
    return closest, times[at]


@numba.njit(cache=True, nogil=True)
def _closest_on_futures(xy, wp, wv, times):  # pragma: no cover
    h_count, f_count, t_count = wp.shape[0], xy.shape[0], xy.shape[1]
    closest = np.empty((h_count, f_count))
    at = np.empty((h_count, f_count), np.int64)
    for h in range(h_count):
        for f in range(f_count):
            best, k_best = np.inf, 0
            for k in range(t_count):
                gx = xy[f, k, 0] - (wp[h, 0] + wv[h, 0] * times[k])
                gy = xy[f, k, 1] - (wp[h, 1] + wv[h, 1] * times[k])
                gap = np.sqrt(gx * gx + gy * gy)
                if gap < best:
                    best, k_best = gap, k
            closest[h, f], at[h, f] = best, k_best
    return closest, at


@numba.njit(cache=True, nogil=True)
def _nearest_per_path(position, points, start):  # pragma: no cover
    """(n, K) index of each target's nearest sample on each path (samples start[k]:start[k+1]), and its
    distance."""
    n, k_count = position.shape[0], len(start) - 1
    index = np.empty((n, k_count), np.int64)
    dist = np.empty((n, k_count))
    for m in range(n):
        x, y = position[m, 0], position[m, 1]
        for k in range(k_count):
            best, j_best = np.inf, start[k]
            for j in range(start[k], start[k + 1]):
                dx, dy = points[j, 0] - x, points[j, 1] - y
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best, j_best = d2, j
            index[m, k], dist[m, k] = j_best, np.sqrt(best)
    return index, dist


def warm_up() -> None:
    """Compile (or load from numba's cache) the loops now, not on the first track list a wearer waits for."""
    one = Futures(np.zeros(1, int), np.ones(1), np.zeros((1, 2, 2)), np.zeros(1, int), np.zeros(1))
    closest_on_futures(one, np.zeros((1, 2)), np.zeros((1, 2)), np.array([0.0, 1.0]))
    _nearest_per_path(np.zeros((1, 2)), np.zeros((2, 2)), np.array([0, 2]))


def crossing(
    path: np.ndarray, wearer_p: np.ndarray, wearer_v: np.ndarray, t_star: np.ndarray, times: np.ndarray,
    standing_mps: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """For K (wearer, future) pairs — ``path`` (K, T, 2) the future, the wearer at ``wearer_p`` moving at
    ``wearer_v`` (K, 2) — where the wearer's straight line first crosses the future: (wearer's time,
    target's time, point), NaN where it does not. A standing wearer's: the future's point at its closest
    approach ``t_star``, reached then."""
    a, d = path[:, :-1], np.diff(path, axis=1)  # chords (K, T-1, 2)
    ux, uy = wearer_v[:, 0:1], wearer_v[:, 1:2]
    rx, ry = a[..., 0] - wearer_p[:, 0:1], a[..., 1] - wearer_p[:, 1:2]
    det = -ux * d[..., 1] + uy * d[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (-rx * d[..., 1] + ry * d[..., 0]) / det
        lam = (ux * ry - uy * rx) / det
    walking = np.hypot(wearer_v[:, 0], wearer_v[:, 1]) >= standing_mps
    hit = (np.abs(det) > 1e-9) & (s >= 0) & (lam >= 0) & (lam <= 1) & walking[:, None]
    first = np.argmax(hit, axis=1)
    rows = np.arange(len(path))
    found = hit[rows, first]
    dt = times[1] - times[0] if len(times) > 1 else 0.0
    ttc = np.where(found, s[rows, first], np.nan)
    ttc_other = np.where(found, times[first] + lam[rows, first] * dt, np.nan)
    with np.errstate(invalid="ignore"):  # NaN λ where nothing crosses, masked here
        point = np.where(found[:, None], a[rows, first] + d[rows, first] * lam[rows, first, None], np.nan)
    at = np.clip(np.searchsorted(times, t_star), 0, len(times) - 1)
    point = np.where(walking[:, None], point, path[rows, at])
    ttc_other = np.where(walking, ttc_other, t_star)
    return ttc, ttc_other, point


def combined_risk(
    straight_p: tuple[np.ndarray, np.ndarray],
    straight_risk: np.ndarray,
    futures: Futures,
    future_risk: np.ndarray,
    n: int,
    p_alert: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(H, n) risk of each wearer-target pair from its futures, and which future is shown (-1: the
    straight-line one). ``straight_p``: the straight-line future's own (P(high), P(medium or worse))
    (H, n); ``straight_risk`` its level by the plain rule, ``future_risk`` (H, F) the path futures'.

    The future shown is the most likely one at the pair's level; where the level is low, a path future
    only where the straight line alone would have warned (the path says why it does not), else the
    straight line's own fields. ``futures`` lists each target's futures together (as ``futures()``
    returns them)."""
    f_count = len(futures.weight)
    onehot = np.zeros((f_count, n))
    onehot[np.arange(f_count), futures.target] = 1.0
    w0 = futures.straight[None, :]
    p_high = w0 * straight_p[0] + (futures.weight * (future_risk >= 2)) @ onehot
    p_medium = w0 * straight_p[1] + (futures.weight * (future_risk >= 1)) @ onehot
    risk = np.where(p_high >= p_alert, 2, np.where(p_medium >= p_alert, 1, 0))
    shown = np.full(risk.shape, -1)
    level = risk[:, futures.target]  # (H, F): the level of each future's pair
    at_level = (future_risk >= level) | (level == 0)
    score = np.where(at_level, futures.weight[None, :], -1.0)
    # each target's futures are one run: the best of each run, a pass per rank within it
    starts = np.flatnonzero(np.r_[True, futures.target[1:] != futures.target[:-1]])
    ends = np.r_[starts[1:], f_count]
    best = np.broadcast_to(starts, (risk.shape[0], len(starts))).copy()
    for rank in range(1, int((ends - starts).max())):
        at = starts + rank
        inside = at < ends
        candidate = np.where(inside, at, starts)
        better = score[:, candidate] > np.take_along_axis(score, best, axis=1)
        best = np.where(better & inside[None, :], candidate[None, :], best)
    targets = futures.target[starts]
    best_score = np.take_along_axis(score, best, axis=1)
    r, base = risk[:, targets], straight_risk[:, targets]
    straight_score = np.where((base >= r) | (r == 0), w0[0, targets][None, :], -1.0)
    wanted = (r >= 1) | (base >= 1)
    shown[:, targets] = np.where((best_score > straight_score) & wanted, best, -1)
    return risk, shown
