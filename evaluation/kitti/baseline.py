"""A reference tracker to compare with on the same files in the same run: the first AB3DMOT (Weng and
Kitani, "A Baseline for 3D Multi-Object Tracking", IROS 2020) as its paper describes it, written here
from that description (none of its code is used).

- State (x, y, z, θ, l, w, h, vx, vy, vz) in the rectified camera frame, the box's bottom centre; a
  constant-velocity Kalman filter per frame (the position moves by the velocity; the rest is constant);
  the observation is the detection's 7 numbers.
- Association: the 3D IoU of each predicted box with each detection, Hungarian, pairs under IoU 0.01
  refused. Before the update the track's heading is turned by π when it and the detection's differ by
  more than π/2 (the detector may see a box backwards).
- Birth of a track from every unmatched detection; output once it has 3 hits (every track in the first
  3 frames); death after 2 frames unmatched. The written score is the matched detection's.
- Covariances: initial P 10 on the box, 10⁴ on the velocities; Q 1 on the box, 0.01 on the velocities;
  R identity.

It is here only as a yardstick (``arcas track --format kitti --baseline``); the product has one tracker.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from evaluation.kitti.files import Objects
from evaluation.kitti.frames import Calibration, CameraBoxes, wrap_angle
from evaluation.kitti.iou import iou_3d
from evaluation.kitti.track import TRACKER_CLASS, results

MIN_IOU = 0.01
MIN_HITS = 3
MAX_AGE = 2
_F = np.eye(10)
_F[0, 7] = _F[1, 8] = _F[2, 9] = 1.0
_H = np.eye(7, 10)
_P0 = np.diag([10.0] * 7 + [1e4] * 3)
_Q = np.diag([1.0] * 7 + [0.01] * 3)
_R = np.eye(7)


def _boxes(x: np.ndarray) -> CameraBoxes:
    """States or observations (N, ≥ 7) as boxes: x y z θ l w h."""
    return CameraBoxes(x[:, 0:3], x[:, [6, 5, 4]], x[:, 3])


def _track_class(dets: Objects, n_frames: int) -> list[tuple[int, int, float, np.ndarray]]:
    """(frame, id, score, state) of every box written, for one class of one sequence."""
    x = np.empty((0, 10))
    p = np.empty((0, 10, 10))
    ids = np.empty(0, np.int64)
    hits = np.empty(0, np.int64)
    unmatched_for = np.empty(0, np.int64)
    next_id = 1
    out = []
    by_frame = dict(dets.by_frame())
    for f in range(n_frames):
        objs = by_frame.get(f, Objects.empty())
        z = np.column_stack([objs.bottom, objs.ry, objs.hwl[:, [2, 1, 0]]]) if len(objs) else np.empty((0, 7))
        x = x @ _F.T
        p = _F @ p @ _F.T + _Q
        iou = iou_3d(_boxes(x), _boxes(z))
        rows, cols = linear_sum_assignment(-iou) if iou.size else (np.empty(0, int), np.empty(0, int))
        good = iou[rows, cols] >= MIN_IOU
        rows, cols = rows[good], cols[good]
        # the heading turned by π where it is backwards against the detection
        diff = wrap_angle(z[cols, 3] - x[rows, 3])
        x[rows, 3] = wrap_angle(x[rows, 3] + np.where(np.abs(diff) > np.pi / 2, np.pi, 0.0))
        innovation = z[cols] - x[rows] @ _H.T
        innovation[:, 3] = wrap_angle(innovation[:, 3])
        s = _H @ p[rows] @ _H.T + _R
        k = p[rows] @ _H.T @ np.linalg.inv(s)
        x[rows] += np.einsum("nij,nj->ni", k, innovation)
        p[rows] = (np.eye(10) - k @ _H) @ p[rows]
        x[:, 3] = wrap_angle(x[:, 3])
        hits[rows] += 1
        unmatched_for += 1
        unmatched_for[rows] = 0
        score = np.full(len(x), np.nan)
        score[rows] = objs.score[cols]
        new = np.setdiff1d(np.arange(len(z)), cols)
        x = np.concatenate([x, np.hstack([z[new], np.zeros((len(new), 3))])])
        p = np.concatenate([p, np.broadcast_to(_P0, (len(new), 10, 10))])
        ids = np.concatenate([ids, next_id + np.arange(len(new))])
        next_id += len(new)
        hits = np.concatenate([hits, np.ones(len(new), np.int64)])
        unmatched_for = np.concatenate([unmatched_for, np.zeros(len(new), np.int64)])
        score = np.concatenate([score, objs.score[new]])
        for i in np.flatnonzero((unmatched_for == 0) & ((hits >= MIN_HITS) | (f < MIN_HITS))):
            out.append((f, int(ids[i]), float(score[i]), x[i].copy()))
        keep = unmatched_for < MAX_AGE
        x, p, ids, hits, unmatched_for = x[keep], p[keep], ids[keep], hits[keep], unmatched_for[keep]
    return out


def baseline_sequence(
    detections: Objects, calib: Calibration, n_frames: int, classes: tuple[str, ...] = tuple(TRACKER_CLASS)
) -> Objects:
    """The baseline's results for one sequence, every class in one table, ids unique in the sequence."""
    frame, track_id, kind, score, states = [], [], [], [], []
    ids: dict[tuple[str, int], int] = {}
    for cls in classes:
        for f, tid, s, state in _track_class(
            detections.take(np.flatnonzero(detections.type == cls)), n_frames
        ):
            frame.append(f)
            track_id.append(ids.setdefault((cls, tid), len(ids) + 1))
            kind.append(cls)
            score.append(s)
            states.append(state)
    x = np.array(states).reshape(len(frame), 10)
    return results(
        np.array(frame, np.int64), np.array(track_id, np.int64), np.array(kind, str), _boxes(x), calib, score
    )
