"""What each headset is warned about, pure: targets and the wearer in, hazard items out.

All geometry is in the headset's own SLAM frame (right-handed, z up, body x forward) and in the
horizontal plane, where people and vehicles meet. Definitions (the paper's where it gives one):

- EIP: where the two straight-line extrapolations of wearer and target cross; ``ttc_s = d_EIP / v``
  for the wearer and ``ttc_other_s`` for the target (the paper's TTC). None when the paths do not
  cross ahead of both. A standing wearer (under 0.2 m/s) has no TTC; the EIP is then the point of the
  target's path nearest the wearer.
- Closest approach: of the relative motion, ``t* = max(0, -r·w / |w|²)``, ``d* = |r + w t*|``.
- Risk: ``high`` if d* ≤ 1.5 m within 3 s, ``medium`` if d* ≤ 3 m within 6 s, else ``low``.
- Cue (Algorithm 3): bearing θ from the wearer's forward direction, positive to the right; a target
  within 3 m and |θ| > FoV/2 gets an arrow (side right if θ > 0, vertical up if |θ| < 180° − FoV/2,
  else down); optionally also an out-of-view target beyond 3 m whose TTC is under a threshold. A
  target in view gets its world-locked box; others ``none``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STANDING_MPS = 0.2
CLOSE_M = 3.0


@dataclass(frozen=True)
class CueSettings:
    fov_deg: float = 106.0
    close_m: float = CLOSE_M
    arrow_ttc_s: float | None = (
        4.0  # also an arrow beyond close_m when a TTC is under this (None: paper only)
    )


@dataclass(frozen=True)
class Targets:
    """n targets in the headset frame at the send time."""

    position: np.ndarray  # (n, 3)
    velocity: np.ndarray  # (n, 3)


@dataclass(frozen=True)
class HazardColumns:
    distance_m: np.ndarray
    bearing_deg: np.ndarray
    ttc_s: np.ndarray  # nan where undefined
    ttc_other_s: np.ndarray
    eip: np.ndarray  # (n, 3), nan rows where undefined
    closest_dist_m: np.ndarray
    closest_t_s: np.ndarray
    risk: list[str]
    cue: list[str]  # "box", "arrow" or "none"
    side: list[str | None]
    vertical: list[str | None]


def bearing_deg(forward: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Signed horizontal angle from ``forward`` to each ``rel``, degrees, positive to the right."""
    dot = forward[0] * rel[:, 0] + forward[1] * rel[:, 1]
    cross = forward[0] * rel[:, 1] - forward[1] * rel[:, 0]  # positive: to the left (counter-clockwise)
    return np.asarray(-np.degrees(np.arctan2(cross, dot)))


def arrow(
    distance_m: float, theta_deg: float, fov_deg: float = 106.0, close_m: float = CLOSE_M
) -> tuple[bool, str | None, str | None]:
    """The paper's Algorithm 3 for one target: (active, side, vertical)."""
    is_close = distance_m <= close_m
    in_view = abs(theta_deg) <= fov_deg / 2
    if not (is_close and not in_view):
        return False, None, None
    side = "right" if theta_deg > 0 else "left"
    vertical = "up" if abs(theta_deg) < 180.0 - fov_deg / 2 else "down"
    return True, side, vertical


def compute(
    wearer_p: np.ndarray, wearer_v: np.ndarray, forward: np.ndarray, targets: Targets, cue: CueSettings
) -> HazardColumns:
    p = targets.position
    v = targets.velocity
    rel = p - wearer_p
    distance = np.hypot(rel[:, 0], rel[:, 1])
    theta = bearing_deg(forward, rel)
    n = len(p)

    # EIP: wearer_p + s wearer_v = p + u v (horizontal), solved by Cramer's rule.
    ttc = np.full(n, np.nan)
    ttc_other = np.full(n, np.nan)
    eip = np.full((n, 3), np.nan)
    wearer_speed = float(np.hypot(wearer_v[0], wearer_v[1]))
    if wearer_speed >= STANDING_MPS:
        det = -wearer_v[0] * v[:, 1] + wearer_v[1] * v[:, 0]
        ok = np.abs(det) > 1e-6
        safe = np.where(ok, det, 1.0)
        s = (-rel[:, 0] * v[:, 1] + rel[:, 1] * v[:, 0]) / safe
        u = (wearer_v[0] * rel[:, 1] - wearer_v[1] * rel[:, 0]) / safe
        ok &= (s >= 0) & (u >= 0)
        ttc = np.where(ok, s, np.nan)
        ttc_other = np.where(ok, u, np.nan)
        eip = np.where(ok[:, None], wearer_p + np.outer(s, wearer_v), np.nan)
        eip[:, 2] = np.where(ok, wearer_p[2], np.nan)
    else:
        speed2 = v[:, 0] ** 2 + v[:, 1] ** 2
        moving = speed2 > STANDING_MPS**2
        u = np.where(
            moving, -(rel[:, 0] * v[:, 0] + rel[:, 1] * v[:, 1]) / np.where(moving, speed2, 1.0), np.nan
        )
        ok = moving & (u >= 0)
        ttc_other = np.where(ok, u, np.nan)
        eip = np.where(ok[:, None], p + v * np.where(ok, u, 0.0)[:, None], np.nan)
        eip[:, 2] = np.where(ok, wearer_p[2], np.nan)

    w = v - wearer_v
    w2 = w[:, 0] ** 2 + w[:, 1] ** 2
    t_star = np.where(
        w2 > 1e-9, -(rel[:, 0] * w[:, 0] + rel[:, 1] * w[:, 1]) / np.where(w2 > 1e-9, w2, 1.0), 0.0
    )
    t_star = np.maximum(t_star, 0.0)
    closest = np.hypot(rel[:, 0] + w[:, 0] * t_star, rel[:, 1] + w[:, 1] * t_star)

    risks: list[str] = []
    cues: list[str] = []
    sides: list[str | None] = []
    verticals: list[str | None] = []
    half = cue.fov_deg / 2
    for i in range(n):
        d_star, t_s = closest[i], t_star[i]
        risks.append(
            "high" if d_star <= 1.5 and t_s <= 3.0 else "medium" if d_star <= 3.0 and t_s <= 6.0 else "low"
        )
        active, side, vertical = arrow(float(distance[i]), float(theta[i]), cue.fov_deg, cue.close_m)
        if not active and cue.arrow_ttc_s is not None and abs(theta[i]) > half:
            soonest = np.nanmin([ttc[i], ttc_other[i], np.inf])
            if soonest < cue.arrow_ttc_s:
                active = True
                side = "right" if theta[i] > 0 else "left"
                vertical = "up" if abs(theta[i]) < 180.0 - half else "down"
        cues.append("arrow" if active else "box" if abs(theta[i]) <= half else "none")
        sides.append(side)
        verticals.append(vertical)
    return HazardColumns(distance, theta, ttc, ttc_other, eip, closest, t_star, risks, cues, sides, verticals)
