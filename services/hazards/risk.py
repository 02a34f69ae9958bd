"""What each headset is warned about, pure: targets and wearers in, hazard columns out.

All geometry is in each headset's own SLAM frame (right-handed, z up, body x forward) and in the
horizontal plane, where people and vehicles meet. Definitions (the paper's where it gives one):

- EIP: where the two straight-line extrapolations of wearer and target cross; ``ttc_s = d_EIP / v``
  for the wearer and ``ttc_other_s`` for the target (the paper's TTC). NaN when the paths do not
  cross ahead of both. A standing wearer (under 0.2 m/s) has no TTC; the EIP is then the point of the
  target's path nearest the wearer.
- Closest approach: of the relative motion, ``t* = max(0, -r·w / |w|²)``, ``d* = |r + w t*|``; for
  a target that is turning (a vehicle on a curve), along its constant-turn-rate arc over 6 s instead.
- Risk: ``high`` if d* ≤ 1.5 m within 3 s, ``medium`` if d* ≤ 3 m within 6 s, else ``low`` (the plain
  rule, this module's; the stage makes a LiDAR target's risk a probability over its futures:
  ``conflict_probability`` here, the paths in ``futures.py``).
- Cue (Algorithm 3): bearing θ from the wearer's forward direction, positive to the right; a target
  within 3 m and |θ| > FoV/2 gets an arrow (side right if θ > 0, vertical up if |θ| < 180° − FoV/2,
  else down); optionally also an out-of-view target beyond 3 m whose TTC is under a threshold. A
  target in view gets its world-locked box; others ``none``.

``compute_batch`` does every headset × target pair of one track update in one compiled loop
(numba); ``compute_batch_numpy`` is the same definitions as array operations, the reference the
tests hold the loop to. A stage's update is on the wearer's latency path: with one headset and five
targets the array operations cost about 0.14 ms of fixed overhead, the loop a few microseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.special import ndtr

from shared.schemas.hazards import CUES, RISKS

STANDING_MPS = 0.2
CLOSE_M = 3.0
MIN_TURN_RAD_S = 0.05
ARC_TIMES_S = np.linspace(0.0, 6.0, 49)  # the risk horizon, every 0.125 s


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
    """(H, M) arrays: one row per headset, one column per target."""

    distance_m: np.ndarray
    bearing_deg: np.ndarray
    ttc_s: np.ndarray  # nan where undefined
    ttc_other_s: np.ndarray
    eip: np.ndarray  # (H, M, 3), nan where undefined
    closest_dist_m: np.ndarray
    closest_t_s: np.ndarray
    risk: np.ndarray  # index into RISKS
    cue: np.ndarray  # index into CUES
    side_right: np.ndarray  # bool: arrow on the right
    vertical_up: np.ndarray  # bool: arrow up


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


def compute_batch(
    wearer_p: np.ndarray,
    wearer_v: np.ndarray,
    forward: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    fov_deg: np.ndarray,
    close_m: float = CLOSE_M,
    arrow_ttc_s: float | None = 4.0,
    turn_rate: np.ndarray | None = None,
) -> HazardColumns:
    """wearer_p, wearer_v, forward (H, 3); targets p, v (H, M, 3); fov_deg (H,); turn_rate (H, M)
    rad/s of each target's heading (a vehicle on a curve), zero when not given."""
    h_count, m_count = p.shape[:2]
    f8 = np.float64
    turn = np.zeros((h_count, m_count)) if turn_rate is None else np.ascontiguousarray(turn_rate, f8)
    # The transcendental functions stay numpy's (its SIMD arctan2, sin and cos differ from libm's in the
    # last bit): the bearing, and the arcs of turning targets, come from the reference code itself.
    rx, ry = p[:, :, 0] - wearer_p[:, 0:1], p[:, :, 1] - wearer_p[:, 1:2]
    fx, fy = forward[:, 0:1], forward[:, 1:2]
    theta = np.ascontiguousarray(-np.degrees(np.arctan2(fx * ry - fy * rx, fx * rx + fy * ry)), f8)
    arc = np.zeros((2, h_count, m_count))
    # the arcs of the targets some wearer sees turning only (the pair loop reads no other): their
    # samples over the horizon are most of this function's work
    turning = np.nonzero((np.abs(turn) > MIN_TURN_RAD_S).any(axis=0))[0]
    if len(turning):
        vx, vy = v[:, turning, 0], v[:, turning, 1]
        ux, uy = wearer_v[:, 0:1], wearer_v[:, 1:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            closest, t_star = _closest_on_arc(
                rx[:, turning], ry[:, turning], ux, uy, vx, vy, turn[:, turning]
            )
        arc[0][:, turning], arc[1][:, turning] = closest, t_star
    out = np.empty((8, h_count, m_count))
    eip = np.empty((h_count, m_count, 3))
    codes = np.empty((4, h_count, m_count), np.int64)
    _pairs(
        np.ascontiguousarray(wearer_p, f8).reshape(h_count, 3),
        np.ascontiguousarray(wearer_v, f8).reshape(h_count, 3),
        np.ascontiguousarray(forward, f8).reshape(h_count, 3),
        np.ascontiguousarray(p, f8).reshape(h_count, m_count, 3),
        np.ascontiguousarray(v, f8).reshape(h_count, m_count, 3),
        np.ascontiguousarray(fov_deg, f8).reshape(h_count),
        float(close_m),
        math.nan if arrow_ttc_s is None else float(arrow_ttc_s),
        turn,
        theta,
        arc,
        out,
        eip,
        codes,
    )
    distance, theta, ttc, ttc_other, closest, t_star = out[:6]
    risk, cue, right, up = codes
    return HazardColumns(
        distance, theta, ttc, ttc_other, eip, closest, t_star, risk, cue, right.astype(bool), up.astype(bool)
    )


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pairs(
    wp, wv, fw, p, v, fov, close_m, arrow_ttc_s, turn, bearing, arc, out, eip, codes
):  # pragma: no cover
    """compute_batch_numpy's definitions, one pair at a time (the same operations in the same order), with
    the bearing and the turning targets' arcs given."""
    nan = np.nan
    standing2 = STANDING_MPS * STANDING_MPS
    for h in range(p.shape[0]):
        wx, wy, wz = wp[h, 0], wp[h, 1], wp[h, 2]
        ux, uy = wv[h, 0], wv[h, 1]
        walking = np.hypot(ux, uy) >= STANDING_MPS
        half = fov[h] / 2.0
        for m in range(p.shape[1]):
            px, py = p[h, m, 0], p[h, m, 1]
            vx, vy = v[h, m, 0], v[h, m, 1]
            rx, ry = px - wx, py - wy
            distance = np.hypot(rx, ry)
            theta = bearing[h, m]
            det = -ux * vy + uy * vx
            s = (-rx * vy + ry * vx) / det
            u = (ux * ry - uy * rx) / det
            crossing = (abs(det) > 1e-6) and (s >= 0) and (u >= 0)
            speed2 = vx * vx + vy * vy
            u_near = -(rx * vx + ry * vy) / speed2
            nearest = (speed2 > standing2) and (u_near >= 0)
            ttc = s if (walking and crossing) else nan
            if walking:
                ttc_other = u if crossing else nan
                ex, ey = wx + s * ux, wy + s * uy
            else:
                ttc_other = u_near if nearest else nan
                ex, ey = px + u_near * vx, py + u_near * vy
            if np.isnan(ttc_other):
                eip[h, m, 0] = eip[h, m, 1] = eip[h, m, 2] = nan
            else:
                eip[h, m, 0], eip[h, m, 1], eip[h, m, 2] = ex, ey, wz
            wrx, wry = vx - ux, vy - uy
            w2 = wrx * wrx + wry * wry
            t_star = -(rx * wrx + ry * wry) / w2 if w2 > 1e-9 else 0.0
            t_star = max(t_star, 0.0)
            closest = np.hypot(rx + wrx * t_star, ry + wry * t_star)
            if abs(turn[h, m]) > MIN_TURN_RAD_S:  # a turning target: along its constant-turn-rate arc
                closest, t_star = arc[0, h, m], arc[1, h, m]
            if closest <= 1.5 and t_star <= 3.0:
                risk = 2
            elif closest <= 3.0 and t_star <= 6.0:
                risk = 1
            else:
                risk = 0
            abs_theta = abs(theta)
            out_of_view = abs_theta > half
            active = distance <= close_m and out_of_view
            if not np.isnan(arrow_ttc_s):
                soonest = np.fmin(ttc, ttc_other)
                active = active or (out_of_view and soonest < arrow_ttc_s)
            out[0, h, m], out[1, h, m], out[2, h, m], out[3, h, m] = distance, theta, ttc, ttc_other
            out[4, h, m], out[5, h, m] = closest, t_star
            codes[0, h, m] = risk
            codes[1, h, m] = 2 if active else (0 if out_of_view else 1)
            codes[2, h, m] = theta > 0
            codes[3, h, m] = abs_theta < 180.0 - half


def risk_level(closest_m: np.ndarray, t_star_s: np.ndarray) -> np.ndarray:
    """The risk rule on arrays: 2 (high) within 1.5 m in 3 s, 1 (medium) within 3 m in 6 s, else 0."""
    high = (closest_m <= 1.5) & (t_star_s <= 3.0)
    return np.where(high, 2, np.where((closest_m <= 3.0) & (t_star_s <= 6.0), 1, 0))


def conflict_probability(
    closest_m: np.ndarray, t_star_s: np.ndarray, miss_sd_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(P(high), P(medium or worse)) of a prediction whose miss distance is uncertain: the miss is
    N(closest_m, miss_sd_m²) across the relative motion, so P(|miss| ≤ R) = Φ((R − d)/σ) − Φ((−R − d)/σ)
    for R = 1.5 m (within 3 s) and 3 m (within 6 s)."""
    sd = np.maximum(miss_sd_m, 1e-6)

    def within(radius: float) -> np.ndarray:
        return np.asarray(ndtr((radius - closest_m) / sd) - ndtr((-radius - closest_m) / sd))

    return np.where(t_star_s <= 3.0, within(1.5), 0.0), np.where(t_star_s <= 6.0, within(CLOSE_M), 0.0)


def miss_sd(
    relative_v: np.ndarray, t_star_s: np.ndarray, covariance: np.ndarray, wearer_sd_m: float
) -> np.ndarray:
    """σ of the miss distance across the relative motion, from each target's track covariance:
    σ² = t*² n̂ᵀΣ_v n̂ + n̂ᵀΣ_p n̂ + σ_wearer², n̂ ⟂ the relative velocity. ``relative_v`` (H, n, 2) in the
    covariance's frame, ``covariance`` (n, 6, 6) over x y z vx vy vz, ``t_star_s`` (H, n)."""
    speed = np.hypot(relative_v[..., 0], relative_v[..., 1])
    nx = np.where(speed > 1e-9, -relative_v[..., 1] / np.maximum(speed, 1e-9), 1.0)
    ny = np.where(speed > 1e-9, relative_v[..., 0] / np.maximum(speed, 1e-9), 0.0)

    def along(block: np.ndarray) -> np.ndarray:  # n̂ᵀ B n̂ for each target's 2×2 block
        return nx * nx * block[:, 0, 0] + 2 * nx * ny * block[:, 0, 1] + ny * ny * block[:, 1, 1]

    var = t_star_s**2 * along(covariance[:, 3:5, 3:5]) + along(covariance[:, 0:2, 0:2]) + wearer_sd_m**2
    return np.sqrt(np.maximum(var, 0.0))


def cue_code(
    distance_m: np.ndarray,
    theta_deg: np.ndarray,
    ttc_s: np.ndarray,
    ttc_other_s: np.ndarray,
    fov_deg: np.ndarray,
    close_m: float = CLOSE_M,
    arrow_ttc_s: float | None = 4.0,
) -> np.ndarray:
    """The cue rule on arrays (index into CUES): an arrow for a close target out of view (or one whose
    TTC is under ``arrow_ttc_s``), a box in view, else none."""
    out_of_view = np.abs(theta_deg) > fov_deg / 2.0
    active = (distance_m <= close_m) & out_of_view
    if arrow_ttc_s is not None:
        active |= out_of_view & (np.fmin(ttc_s, ttc_other_s) < arrow_ttc_s)
    return np.where(active, 2, np.where(out_of_view, 0, 1))


def warm_up() -> None:
    """Compile (or load from numba's cache) the loop now, not on the first track list a wearer waits for."""
    one = np.zeros((1, 1, 3))
    compute_batch(
        np.zeros((1, 3)), np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), one, one, np.array([106.0])
    )


def compute_batch_numpy(
    wearer_p: np.ndarray,
    wearer_v: np.ndarray,
    forward: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    fov_deg: np.ndarray,
    close_m: float = CLOSE_M,
    arrow_ttc_s: float | None = 4.0,
    turn_rate: np.ndarray | None = None,
) -> HazardColumns:
    """``compute_batch`` as array operations: the reference definitions."""
    with np.errstate(divide="ignore", invalid="ignore"):  # undefined cases become NaN, then masks
        return _compute_batch(wearer_p, wearer_v, forward, p, v, fov_deg, close_m, arrow_ttc_s, turn_rate)


def _compute_batch(
    wearer_p: np.ndarray,
    wearer_v: np.ndarray,
    forward: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    fov_deg: np.ndarray,
    close_m: float,
    arrow_ttc_s: float | None,
    turn_rate: np.ndarray | None,
) -> HazardColumns:
    wx, wy, wz = wearer_p[:, 0:1], wearer_p[:, 1:2], wearer_p[:, 2:3]
    ux, uy = wearer_v[:, 0:1], wearer_v[:, 1:2]
    fx, fy = forward[:, 0:1], forward[:, 1:2]
    px, py = p[:, :, 0], p[:, :, 1]
    vx, vy = v[:, :, 0], v[:, :, 1]
    rx, ry = px - wx, py - wy
    distance = np.hypot(rx, ry)
    # Positive to the right: clockwise from forward, seen from above.
    theta = -np.degrees(np.arctan2(fx * ry - fy * rx, fx * rx + fy * ry))

    # Walking wearer: wearer_p + s wearer_v = p + u v, Cramer's rule.
    det = -ux * vy + uy * vx
    s = (-rx * vy + ry * vx) / det
    u = (ux * ry - uy * rx) / det
    crossing = (np.abs(det) > 1e-6) & (s >= 0) & (u >= 0)
    # Standing wearer: the point of the target's path nearest the wearer.
    speed2 = vx * vx + vy * vy
    u_near = -(rx * vx + ry * vy) / speed2
    nearest = (speed2 > STANDING_MPS**2) & (u_near >= 0)
    walking = np.hypot(ux, uy) >= STANDING_MPS  # (H, 1)
    ttc = np.where(walking & crossing, s, np.nan)
    ttc_other = np.where(walking, np.where(crossing, u, np.nan), np.where(nearest, u_near, np.nan))
    eip_x = np.where(walking, wx + s * ux, px + u_near * vx)
    eip_y = np.where(walking, wy + s * uy, py + u_near * vy)
    defined = ~np.isnan(ttc_other)
    eip = np.where(
        defined[:, :, None], np.stack([eip_x, eip_y, np.broadcast_to(wz, eip_x.shape)], axis=2), np.nan
    )

    wrx, wry = vx - ux, vy - uy
    w2 = wrx * wrx + wry * wry
    t_star = np.where(w2 > 1e-9, -(rx * wrx + ry * wry) / w2, 0.0)
    t_star = np.maximum(t_star, 0.0)
    closest = np.hypot(rx + wrx * t_star, ry + wry * t_star)
    if turn_rate is not None and np.any(np.abs(turn_rate) > MIN_TURN_RAD_S):
        # A turning target: sample its constant-turn-rate arc; the straight line would miss it.
        turning = np.abs(turn_rate) > MIN_TURN_RAD_S
        arc_closest, arc_t = _closest_on_arc(rx, ry, ux, uy, vx, vy, turn_rate)
        closest = np.where(turning, arc_closest, closest)
        t_star = np.where(turning, arc_t, t_star)
    risk = risk_level(closest, t_star)

    half = (fov_deg / 2.0)[:, None]
    abs_theta = np.abs(theta)
    cue = cue_code(distance, theta, ttc, ttc_other, fov_deg[:, None], close_m, arrow_ttc_s)
    return HazardColumns(
        distance, theta, ttc, ttc_other, eip, closest, t_star, risk, cue, theta > 0, abs_theta < 180.0 - half
    )


def _closest_on_arc(
    rx: np.ndarray,
    ry: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach when the target keeps its speed and turn rate and the wearer walks straight."""
    tau = ARC_TIMES_S[None, None, :]
    speed = np.hypot(vx, vy)[..., None]
    heading = np.arctan2(vy, vx)[..., None]
    w = np.where(np.abs(omega) > MIN_TURN_RAD_S, omega, MIN_TURN_RAD_S)[..., None]
    dx = speed / w * (np.sin(heading + w * tau) - np.sin(heading))
    dy = speed / w * (np.cos(heading) - np.cos(heading + w * tau))
    gap = np.hypot(rx[..., None] + dx - ux[..., None] * tau, ry[..., None] + dy - uy[..., None] * tau)
    k = np.argmin(gap, axis=2)
    return np.take_along_axis(gap, k[..., None], axis=2)[..., 0], ARC_TIMES_S[k]


class TurnRates:
    """Each target's turn rate (rad/s) from the heading of its velocity across updates, smoothed.

    A track's velocity swings while its filter converges (a car's heading turned 28° in its first
    0.5 s, going straight: a phantom 0.7 rad/s turn that made, or hid, a risk 25 m away), so a track
    younger than ``min_age_s`` gets no rate.
    """

    def __init__(
        self,
        min_speed_mps: float = 1.0,
        max_gap_s: float = 0.5,
        smoothing: float = 0.5,
        min_age_s: float = 0.8,
    ) -> None:
        self.min_speed_mps = min_speed_mps
        self.max_gap_s = max_gap_s
        self.smoothing = smoothing
        self.min_age_s = min_age_s
        self._last: dict[object, tuple[float, float, float]] = {}  # id -> (stamp, heading, rate)

    def current(self, ids: list[object]) -> np.ndarray:
        """The rates last computed for ``ids``, changing nothing (a track list sent again)."""
        return np.array([self._last[tid][2] if tid in self._last else 0.0 for tid in ids])

    def update(
        self, ids: list[object], stamp_s: float, velocities: np.ndarray, ages_s: np.ndarray | None = None
    ) -> np.ndarray:
        """Rates for ``ids`` now; ``ages_s`` (tracks' ages) holds back young tracks."""
        rates = np.zeros(len(ids))
        seen: dict[object, tuple[float, float, float]] = {}
        for k, tid in enumerate(ids):
            vx, vy = float(velocities[k, 0]), float(velocities[k, 1])
            if vx * vx + vy * vy < self.min_speed_mps**2:
                continue  # a heading this slow is mostly noise
            if ages_s is not None and ages_s[k] < self.min_age_s:
                continue
            heading = float(np.arctan2(vy, vx))
            rate = 0.0
            last = self._last.get(tid)
            if last is not None and 0.0 < stamp_s - last[0] <= self.max_gap_s:
                turn = (heading - last[1] + np.pi) % (2 * np.pi) - np.pi
                rate = self.smoothing * last[2] + (1 - self.smoothing) * turn / (stamp_s - last[0])
            seen[tid] = (stamp_s, heading, rate)
            rates[k] = rate
        self._last = seen  # targets that are gone are forgotten
        return rates


@dataclass(frozen=True)
class HeadsetHazards:
    """One headset's hazards with the cue as names, for callers that want one headset at a time."""

    distance_m: np.ndarray
    bearing_deg: np.ndarray
    ttc_s: np.ndarray
    ttc_other_s: np.ndarray
    eip: np.ndarray
    closest_dist_m: np.ndarray
    closest_t_s: np.ndarray
    risk: list[str]
    cue: list[str]
    side: list[str | None]
    vertical: list[str | None]


def compute(
    wearer_p: np.ndarray,
    wearer_v: np.ndarray,
    forward: np.ndarray,
    targets: Targets,
    cue: CueSettings,
    turn_rate: np.ndarray | None = None,
) -> HeadsetHazards:
    cols = compute_batch(
        wearer_p[None],
        wearer_v[None],
        forward[None],
        targets.position[None],
        targets.velocity[None],
        np.array([cue.fov_deg]),
        cue.close_m,
        cue.arrow_ttc_s,
        None if turn_rate is None else np.asarray(turn_rate, dtype=np.float64)[None],
    )
    arrows = cols.cue[0] == 2
    return HeadsetHazards(
        cols.distance_m[0],
        cols.bearing_deg[0],
        cols.ttc_s[0],
        cols.ttc_other_s[0],
        cols.eip[0],
        cols.closest_dist_m[0],
        cols.closest_t_s[0],
        [RISKS[r] for r in cols.risk[0]],
        [CUES[c] for c in cols.cue[0]],
        [("right" if r else "left") if a else None for a, r in zip(arrows, cols.side_right[0], strict=True)],
        [("up" if u else "down") if a else None for a, u in zip(arrows, cols.vertical_up[0], strict=True)],
    )
