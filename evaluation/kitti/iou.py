"""3D IoU of KITTI boxes (upright, rotated about the camera's y axis): the bird's-eye intersection of the
two rotated rectangles (convex polygon clipping, Sutherland–Hodgman) times their vertical overlap, over
the union of the volumes. ``tests/test_kitti.py`` checks it against shapely on random boxes."""

from __future__ import annotations

import numba
import numpy as np

from evaluation.kitti.frames import CameraBoxes, corners_rect


@numba.njit(cache=True)
def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


@numba.njit(cache=True)
def _polygon_area(poly: np.ndarray, n: int) -> float:
    area = 0.0
    for i in range(n):
        j = (i + 1) % n
        area += poly[i, 0] * poly[j, 1] - poly[j, 0] * poly[i, 1]
    return 0.5 * area


@numba.njit(cache=True)
def _ccw(rect: np.ndarray) -> np.ndarray:
    return rect[::-1].copy() if _polygon_area(rect, 4) < 0 else rect


@numba.njit(cache=True)
def intersection_area(a: np.ndarray, b: np.ndarray) -> float:
    """Area of the intersection of two convex quadrilaterals (4, 2) given in either winding."""
    a, b = _ccw(a), _ccw(b)
    poly = np.empty((16, 2))
    out = np.empty((16, 2))
    poly[:4] = a
    n = 4
    for e in range(4):
        p, q = b[e], b[(e + 1) % 4]
        m = 0
        for i in range(n):
            cur, nxt = poly[i], poly[(i + 1) % n]
            cur_in = _cross(p, q, cur) >= 0
            nxt_in = _cross(p, q, nxt) >= 0
            if cur_in:
                out[m] = cur
                m += 1
            if cur_in != nxt_in:
                # where the edge cur→nxt crosses the line p→q
                d1, d2 = _cross(p, q, cur), _cross(p, q, nxt)
                t = d1 / (d1 - d2)
                out[m] = cur + t * (nxt - cur)
                m += 1
        n = m
        if n == 0:
            return 0.0
        poly[:n] = out[:n]
    return abs(_polygon_area(poly, n))


@numba.njit(cache=True)
def _iou_matrix(
    bev_a: np.ndarray,
    y_a: np.ndarray,
    vol_a: np.ndarray,
    bev_b: np.ndarray,
    y_b: np.ndarray,
    vol_b: np.ndarray,
) -> np.ndarray:
    out = np.zeros((len(bev_a), len(bev_b)))
    for i in range(len(bev_a)):
        for j in range(len(bev_b)):
            height = min(y_a[i, 1], y_b[j, 1]) - max(y_a[i, 0], y_b[j, 0])
            if height <= 0:
                continue
            area = intersection_area(bev_a[i], bev_b[j])
            if area <= 0:
                continue
            inter = area * height
            out[i, j] = inter / (vol_a[i] + vol_b[j] - inter)
    return out


def _bev(boxes: CameraBoxes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    corners = corners_rect(boxes)
    bev = np.ascontiguousarray(corners[:, :4][:, :, [0, 2]])  # the bottom face in (x, z)
    y = np.stack([boxes.bottom[:, 1] - boxes.hwl[:, 0], boxes.bottom[:, 1]], axis=1)  # y down: top, bottom
    return bev, np.ascontiguousarray(y), np.prod(boxes.hwl, axis=1)


def iou_3d(a: CameraBoxes, b: CameraBoxes) -> np.ndarray:
    """(len(a), len(b)) 3D IoU of every pair."""
    if not len(a.ry) or not len(b.ry):
        return np.zeros((len(a.ry), len(b.ry)))
    return np.asarray(_iou_matrix(*_bev(a), *_bev(b)))


def iou_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) intersection over union of image boxes (N, 4) ``x1 y1 x2 y2``."""
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = w * h
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def overlap_of_first(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) area of a ∩ b over a's area, for image boxes (N, 4) ``x1 y1 x2 y2``."""
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    area = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    return np.divide(w * h, area[:, None], out=np.zeros_like(w * h), where=area[:, None] > 0)
