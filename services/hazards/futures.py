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

import numpy as np
from scipy.spatial import cKDTree

from shared.schemas import GROUP_OF_CLASS, PathSet, SitePath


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
    """A path set made ready for prediction: each centre-line's arc length, tangents and normals, and one
    KD-tree over every centre-line sample."""

    def __init__(self, paths: PathSet, settings: FutureSettings | None = None) -> None:
        self.settings = settings or FutureSettings()
        self.paths = [self._extended(path, self.settings.extend_m) for path in paths.paths]
        self.s: list[np.ndarray] = []
        self.dirs: list[np.ndarray] = []
        points, owner, index = [], [], []
        for k, path in enumerate(self.paths):
            c = path.centre_m
            seg = np.hypot(*np.diff(c, axis=0).T)
            self.s.append(np.concatenate([[0.0], np.cumsum(seg)]))
            d = np.gradient(c, axis=0)
            self.dirs.append(d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None])
            points.append(c)
            owner.append(np.full(len(c), k))
            index.append(np.arange(len(c)))
        self.tree = cKDTree(np.vstack(points)) if points else None
        self.owner = np.concatenate(owner) if owner else np.zeros(0, int)
        self.index = np.concatenate(index) if index else np.zeros(0, int)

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

    def __len__(self) -> int:
        return len(self.paths)

    def futures(
        self, classes: Sequence[str], position: np.ndarray, velocity: np.ndarray, times: np.ndarray
    ) -> Futures:
        """Futures of targets at ``position`` (n, 2) moving at ``velocity`` (n, 2), of these classes."""
        cfg = self.settings
        n, samples = len(classes), len(times)
        if self.tree is None or n == 0:
            return Futures.none(n, samples)
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        heading_sd = np.radians(cfg.heading_sd_deg)
        target, weight, xy, path_id = [], [], [], []
        straight = np.ones(n)
        near = self.tree.query_ball_point(position, cfg.reach_m)
        for m in range(n):
            group = GROUP_OF_CLASS.get(classes[m])
            if speed[m] < cfg.min_speed_mps or not near[m]:
                continue
            unit = velocity[m] / speed[m]
            candidates: dict[int, int] = {}  # path -> its sample nearest the target
            best_d: dict[int, float] = {}
            for j in near[m]:
                k = int(self.owner[j])
                d = float(np.hypot(*(self.paths[k].centre_m[self.index[j]] - position[m])))
                if d < best_d.get(k, np.inf):
                    best_d[k], candidates[k] = d, int(self.index[j])
            rows = []
            for k, i in candidates.items():
                path, dirs = self.paths[k], self.dirs[k]
                rel = position[m] - path.centre_m[i]
                along = float(rel @ dirs[i])
                lateral = float(rel[0] * -dirs[i, 1] + rel[1] * dirs[i, 0])
                cos = float(np.clip(unit @ dirs[i], -1.0, 1.0))
                speed_sd = cfg.speed_sd_share * path.speed_mps[i] + cfg.speed_sd_mps
                likelihood = np.exp(
                    -0.5 * (lateral / path.width_m[i]) ** 2
                    - 0.5 * (np.arccos(cos) / heading_sd) ** 2
                    - 0.5 * ((speed[m] - path.speed_mps[i]) / speed_sd) ** 2
                )
                if group is None:
                    likelihood *= cfg.unknown_factor
                elif path.group != group:
                    likelihood *= cfg.other_group_factor
                if likelihood < cfg.min_likelihood:
                    continue
                rows.append((k, self.s[k][i] + along, lateral, float(likelihood), float(path.tracks[i])))
            if not rows:
                continue
            rows.sort(key=lambda r: -r[3] * r[4])
            rows = rows[: cfg.max_futures]
            share = np.array([r[3] * max(r[4], 1.0) for r in rows])
            # on a path against off every path: the off-path density is the kernel's value ~2.4 σ out
            best = max(r[3] for r in rows)
            mass = (1.0 - cfg.straight_floor) * best / (best + cfg.off_path_likelihood)
            straight[m] = 1.0 - mass
            for (k, s0, lateral, _, _), w in zip(rows, mass * share / share.sum(), strict=True):
                target.append(m)
                weight.append(w)
                xy.append(self._along(k, s0 + speed[m] * times, lateral))
                path_id.append(self.paths[k].path_id)
        if not target:
            return Futures.none(n, samples)
        return Futures(np.array(target), np.array(weight), np.array(xy), np.array(path_id), straight)

    def _along(self, k: int, s: np.ndarray, lateral: float) -> np.ndarray:
        """Points at arc lengths ``s`` along path k, ``lateral`` to its left; straight on past its end."""
        c, arc, dirs = self.paths[k].centre_m, self.s[k], self.dirs[k]
        inside = np.clip(s, 0.0, arc[-1])
        x, y = np.interp(inside, arc, c[:, 0]), np.interp(inside, arc, c[:, 1])
        dx, dy = np.interp(inside, arc, dirs[:, 0]), np.interp(inside, arc, dirs[:, 1])
        norm = np.maximum(np.hypot(dx, dy), 1e-9)
        dx, dy = dx / norm, dy / norm
        beyond = np.maximum(s - arc[-1], 0.0)
        return np.column_stack([x - dy * lateral + dx * beyond, y + dx * lateral + dy * beyond])


@dataclass(frozen=True)
class PairFutures:
    """Per (wearer, future): its closest approach and when, and the first crossing of the wearer's
    straight line (wearer's time, target's time, point; NaN where it does not cross)."""

    closest_m: np.ndarray  # (H, F)
    closest_t_s: np.ndarray
    ttc_s: np.ndarray
    ttc_other_s: np.ndarray
    eip: np.ndarray  # (H, F, 2)


def pair_futures(
    futures: Futures, wearer_p: np.ndarray, wearer_v: np.ndarray, times: np.ndarray, standing_mps: float
) -> PairFutures:
    """``wearer_p``, ``wearer_v`` (H, 2) in the site frame; the wearer walks straight."""
    walk = wearer_p[:, None, None, :] + wearer_v[:, None, None, :] * times[None, None, :, None]  # (H,1,T,2)
    gap = np.hypot(*(futures.xy[None] - walk).transpose(3, 0, 1, 2))  # (H, F, T)
    k = np.argmin(gap, axis=2)
    closest = np.take_along_axis(gap, k[..., None], axis=2)[..., 0]
    t_star = times[k]
    # The wearer's line against each chord of the future: p + u s = a + (b - a) λ, s ≥ 0, 0 ≤ λ ≤ 1.
    h_count, f_count = len(wearer_p), len(futures.weight)
    a, b = futures.xy[:, :-1], futures.xy[:, 1:]  # (F, T-1, 2)
    d = b - a
    ux, uy = wearer_v[:, 0][:, None, None], wearer_v[:, 1][:, None, None]
    rx = a[None, :, :, 0] - wearer_p[:, 0][:, None, None]
    ry = a[None, :, :, 1] - wearer_p[:, 1][:, None, None]
    det = -ux * d[None, :, :, 1] + uy * d[None, :, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (-rx * d[None, :, :, 1] + ry * d[None, :, :, 0]) / det
        lam = (ux * ry - uy * rx) / det
    hit = (np.abs(det) > 1e-9) & (s >= 0) & (lam >= 0) & (lam <= 1)
    walking = np.hypot(wearer_v[:, 0], wearer_v[:, 1]) >= standing_mps
    hit &= walking[:, None, None]
    first = np.argmax(hit, axis=2)  # (H, F)
    any_hit = hit.any(axis=2)
    ttc = np.where(any_hit, np.take_along_axis(s, first[..., None], axis=2)[..., 0], np.nan)
    lam_first = np.take_along_axis(lam, first[..., None], axis=2)[..., 0]
    dt = times[1] - times[0] if len(times) > 1 else 0.0
    ttc_other = np.where(any_hit, times[first] + lam_first * dt, np.nan)
    a_first = a[np.arange(f_count)[None, :], first]  # (H, F, 2)
    d_first = d[np.arange(f_count)[None, :], first]
    with np.errstate(invalid="ignore"):  # NaN λ where nothing crosses, masked here
        eip = np.where(any_hit[..., None], a_first + d_first * lam_first[..., None], np.nan)
    # A standing wearer: the future's point nearest the wearer, reached at t*.
    still = ~walking
    if still.any():
        nearest = futures.xy[np.arange(f_count)[None, :], k]  # (H, F, 2)
        eip = np.where(still[:, None, None], nearest, eip)
        ttc_other = np.where(still[:, None], t_star, ttc_other)
    del h_count
    return PairFutures(closest, t_star, ttc, ttc_other, eip)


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
    (H, n); ``straight_risk`` its level by the plain rule, ``future_risk`` (H, F) the path futures'."""
    h_count = straight_risk.shape[0]
    onehot = np.zeros((len(futures.weight), n))
    onehot[np.arange(len(futures.weight)), futures.target] = 1.0
    w0 = futures.straight[None, :]
    p_high = w0 * straight_p[0] + (futures.weight * (future_risk >= 2)) @ onehot
    p_medium = w0 * straight_p[1] + (futures.weight * (future_risk >= 1)) @ onehot
    risk = np.where(p_high >= p_alert, 2, np.where(p_medium >= p_alert, 1, 0))
    shown = np.full((h_count, n), -1)
    for m in np.unique(futures.target):
        mine = np.flatnonzero(futures.target == m)
        level = risk[:, m][:, None]
        # the most likely future at the pair's level (any future when the level is low)
        at_level = (future_risk[:, mine] >= level) | (level == 0)
        score = np.where(at_level, futures.weight[mine][None, :], -1.0)
        straight_score = np.where((straight_risk[:, m] >= risk[:, m]) | (risk[:, m] == 0), w0[0, m], -1.0)
        best = np.argmax(score, axis=1)
        better = score[np.arange(h_count), best] > straight_score
        shown[:, m] = np.where(better, mine[best], -1)
    return risk, shown
