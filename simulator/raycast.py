"""Ray / scene intersection, compiled: ground plane, upright oriented boxes, vertical cylinders, and
agents posed per firing block so they move during the revolution. An agent is its box, or the
primitives of its shape (``simulator.shapes``) inside that box: the box is tried first, so a ray that
misses it costs one test.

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


@numba.njit(cache=True, nogil=True, inline="always")
def _ray_capsule(ox, oy, oz, dx, dy, dz, ax, ay, az, bx, by, bz, r, best):
    """Entry distance of a ray into the capsule a–b of radius r (a sphere when a = b), or best."""
    bax, bay, baz = bx - ax, by - ay, bz - az
    oax, oay, oaz = ox - ax, oy - ay, oz - az
    baba = bax * bax + bay * bay + baz * baz
    if baba > 1e-12:
        bard = bax * dx + bay * dy + baz * dz
        baoa = bax * oax + bay * oay + baz * oaz
        rdoa = dx * oax + dy * oay + dz * oaz
        oaoa = oax * oax + oay * oay + oaz * oaz
        a = baba - bard * bard
        b = baba * rdoa - baoa * bard
        c = baba * oaoa - baoa * baoa - r * r * baba
        h = b * b - a * c
        if h < 0.0:
            return best
        if a > 1e-12:
            t = (-b - np.sqrt(h)) / a
            y = baoa + t * bard
            if 0.0 < y < baba:
                return t if 1e-6 < t < best else best
        else:
            y = -1.0 if baoa <= 0.0 else baba  # parallel to the axis: only an end can be met first
        if y >= baba:  # the end cap at b
            oax, oay, oaz = ox - bx, oy - by, oz - bz
    b = dx * oax + dy * oay + dz * oaz
    c = oax * oax + oay * oay + oaz * oaz - r * r
    h = b * b - c
    if h < 0.0:
        return best
    t = -b - np.sqrt(h)
    return t if 1e-6 < t < best else best


@numba.njit(cache=True, nogil=True, inline="always")
def _ray_disc_cylinder(ox, oy, oz, dx, dy, dz, ax, ay, az, bx, by, bz, r, best):
    """Entry distance of a ray into the flat-ended cylinder a–b of radius r (a wheel), or best."""
    bax, bay, baz = bx - ax, by - ay, bz - az
    ocx, ocy, ocz = ox - ax, oy - ay, oz - az
    baba = bax * bax + bay * bay + baz * baz
    bard = bax * dx + bay * dy + baz * dz
    baoc = bax * ocx + bay * ocy + baz * ocz
    k2 = baba - bard * bard
    k1 = baba * (ocx * dx + ocy * dy + ocz * dz) - baoc * bard
    k0 = baba * (ocx * ocx + ocy * ocy + ocz * ocz) - baoc * baoc - r * r * baba
    if abs(k2) < 1e-12:  # along the axis: through an end face if within the radius
        if k0 > 0.0 or abs(bard) < 1e-12:
            return best
        t = ((0.0 if bard > 0.0 else baba) - baoc) / bard
        return t if 1e-6 < t < best else best
    h = k1 * k1 - k2 * k0
    if h < 0.0:
        return best
    h = np.sqrt(h)
    t = (-k1 - h) / k2
    y = baoc + t * bard
    if 0.0 < y < baba:
        return t if 1e-6 < t < best else best
    if abs(bard) < 1e-12:
        return best
    t = ((0.0 if y < 0.0 else baba) - baoc) / bard
    if abs(k1 + k2 * t) < h:
        return t if 1e-6 < t < best else best
    return best


@numba.njit(cache=True, nogil=True, inline="always")
def _ray_parts(lx, ly, lz, ux, uy, dz, parts, best):
    """(distance, reflectivity) of the first primitive of a shape a ray meets, in the shape's frame."""
    refl = -1.0
    for p in range(parts.shape[0]):
        kind = parts[p, 0]
        if kind < 0.0:
            break
        if kind == 0.0:
            t = _ray_capsule(lx, ly, lz, ux, uy, dz, parts[p, 1], parts[p, 2], parts[p, 3], parts[p, 4],
                             parts[p, 5], parts[p, 6], parts[p, 7], best)  # fmt: skip
        elif kind == 1.0:
            t = _ray_disc_cylinder(lx, ly, lz, ux, uy, dz, parts[p, 1], parts[p, 2], parts[p, 3],
                                   parts[p, 4], parts[p, 5], parts[p, 6], parts[p, 7], best)  # fmt: skip
        else:
            t = _ray_box(lx, ly, lz, ux, uy, dz, parts[p, 1], parts[p, 2], parts[p, 3], parts[p, 4],
                         parts[p, 5], parts[p, 6], 1.0, 0.0, best)  # fmt: skip
        if t < best:
            best = t
            refl = parts[p, 8]
    return best, refl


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
    ray_group,
    agent_parts,
    max_range,
    out_range,
    out_hit,
    out_refl,
):  # pragma: no cover - compiled
    """origins, dirs (R, 3); ray_block (R,) index into agent_pose (NB, A, 4: x, y, z, yaw);
    ground (3,): z0, slope_x, slope_y; boxes (B, 7): x, y, z, half l, half w, half h, yaw;
    cylinders (C, 5): x, y, radius, z0, z1; agent_half (A, 3); ray_group (R,) index into agent_parts
    (NG, A, P, 9: each agent's shape posed for that group of rays, in its own frame; P = 0: the agents
    are their boxes). out_refl: the reflectivity of the part of a shape hit, -1 for anything else."""
    shaped = agent_parts.shape[2] > 0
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
        refl = -1.0
        for k in range(agent_half.shape[0]):
            yaw = agent_pose[blk, k, 3]
            c, s = np.cos(yaw), np.sin(yaw)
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
                c,
                s,
                best,
            )
            if t < best and shaped:  # inside the box: which part of the shape, if any
                px = ox - agent_pose[blk, k, 0]
                py = oy - agent_pose[blk, k, 1]
                pz = oz - (agent_pose[blk, k, 2] - agent_half[k, 2])
                t, part_refl = _ray_parts(
                    c * px + s * py, -s * px + c * py, pz, c * dx + s * dy, -s * dx + c * dy, dz,
                    agent_parts[ray_group[i], k], best,
                )  # fmt: skip
                if t < best:
                    refl = part_refl
            if t < best:
                best = t
                hit = k
        out_range[i] = best if hit != NO_HIT else 0.0
        out_hit[i] = hit
        out_refl[i] = refl if hit >= 0 else -1.0
