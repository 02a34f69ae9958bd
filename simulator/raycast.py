"""Ray / scene intersection, compiled: ground plane, upright oriented boxes, vertical cylinders, and
agents (oriented boxes) posed per firing block so they move during the revolution.

Hit codes: ``-1`` nothing within range, ``-2`` ground, ``-3 - k`` static object ``k`` (boxes first,
then poles), ``k >= 0`` agent ``k``.
"""

from __future__ import annotations

import numba
import numpy as np

NO_HIT = -1
GROUND = -2


@numba.njit(cache=True, nogil=True, inline="always")
def _ray_box(ox, oy, oz, dx, dy, dz, cx, cy, cz, hx, hy, hz, c, s, best):
    """Entry distance of a ray into an upright box (centre c*, half sizes h*, yaw cos c / sin s), or best."""
    # into the box frame: rotate by -yaw about z
    px, py, pz = ox - cx, oy - cy, oz - cz
    lx, ly = c * px + s * py, -s * px + c * py
    ux, uy = c * dx + s * dy, -s * dx + c * dy
    t_near, t_far = 0.0, best
    for o, d, h in ((lx, ux, hx), (ly, uy, hy), (pz, dz, hz)):
        if abs(d) < 1e-12:
            if o < -h or o > h:
                return best
            continue
        t1, t2 = (-h - o) / d, (h - o) / d
        if t1 > t2:
            t1, t2 = t2, t1
        t_near = max(t_near, t1)
        t_far = min(t_far, t2)
        if t_near > t_far:
            return best
    return t_near if t_near > 1e-6 else best


@numba.njit(cache=True, nogil=True, inline="always")
def _ray_cylinder(ox, oy, oz, dx, dy, dz, cx, cy, r, z0, z1, best):
    px, py = ox - cx, oy - cy
    a = dx * dx + dy * dy
    if a < 1e-12:
        return best
    b = px * dx + py * dy
    cc = px * px + py * py - r * r
    disc = b * b - a * cc
    if disc < 0:
        return best
    t = (-b - np.sqrt(disc)) / a
    if t <= 1e-6 or t >= best:
        return best
    z = oz + t * dz
    return t if z0 <= z <= z1 else best


@numba.njit(cache=True, nogil=True)
def cast(
    origins,
    dirs,
    ray_block,
    ground,
    boxes,
    cylinders,
    agent_pose,
    agent_half,
    max_range,
    out_range,
    out_hit,
):  # pragma: no cover - compiled
    """origins, dirs (R, 3); ray_block (R,) index into agent_pose (NB, A, 4: x, y, z, yaw);
    ground (3,): z0, slope_x, slope_y; boxes (B, 7): x, y, z, half l, half w, half h, yaw;
    cylinders (C, 5): x, y, radius, z0, z1; agent_half (A, 3)."""
    z0, sx, sy = ground[0], ground[1], ground[2]
    n_boxes = boxes.shape[0]
    box_c = np.cos(boxes[:, 6])
    box_s = np.sin(boxes[:, 6])
    for i in range(origins.shape[0]):
        ox, oy, oz = origins[i, 0], origins[i, 1], origins[i, 2]
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        best = max_range
        hit = NO_HIT
        denom = dz - sx * dx - sy * dy
        if denom < -1e-9:
            t = (z0 + sx * ox + sy * oy - oz) / denom
            if 1e-6 < t < best:
                best = t
                hit = GROUND
        for k in range(n_boxes):
            t = _ray_box(
                ox,
                oy,
                oz,
                dx,
                dy,
                dz,
                boxes[k, 0],
                boxes[k, 1],
                boxes[k, 2],
                boxes[k, 3],
                boxes[k, 4],
                boxes[k, 5],
                box_c[k],
                box_s[k],
                best,
            )
            if t < best:
                best = t
                hit = -3 - k
        for k in range(cylinders.shape[0]):
            t = _ray_cylinder(
                ox,
                oy,
                oz,
                dx,
                dy,
                dz,
                cylinders[k, 0],
                cylinders[k, 1],
                cylinders[k, 2],
                cylinders[k, 3],
                cylinders[k, 4],
                best,
            )
            if t < best:
                best = t
                hit = -3 - n_boxes - k
        blk = ray_block[i]
        for k in range(agent_half.shape[0]):
            yaw = agent_pose[blk, k, 3]
            t = _ray_box(
                ox,
                oy,
                oz,
                dx,
                dy,
                dz,
                agent_pose[blk, k, 0],
                agent_pose[blk, k, 1],
                agent_pose[blk, k, 2],
                agent_half[k, 0],
                agent_half[k, 1],
                agent_half[k, 2],
                np.cos(yaw),
                np.sin(yaw),
                best,
            )
            if t < best:
                best = t
                hit = k
        out_range[i] = best if hit != NO_HIT else 0.0
        out_hit[i] = hit
