"""The tracker core (the service's, unchanged) run over a KITTI sequence's detections, one tracker per
class as the field's trackers are judged: each frame's boxes go into the LiDAR frame as a
``DetectionList`` at 10 Hz, and the tracks it returns come back as KITTI results rows.

What is written after each frame (``Written``; ``arcas track --write``, ``--write-unmatched``): the
confirmed tracks that a detection updated in that frame, as the field's trackers write (AB3DMOT:
matched this frame, enough hits). The other choices, on the training sequences with the KITTI file
(``arcas eval-kitti``, MOTA Car / Pedestrian / Cyclist against 0.820 / 0.622 / 0.450): the young tracks
too (``--write confirmed,tentative``) 0.816 / 0.625 / 0.339 — the score threshold the evaluation sweeps
is per track, and the many one- or two-box tracks of false detections forced it up for every track;
the tracks no detection updated too (``--write-unmatched``, their predicted box) 0.804 / 0.643 / 0.415.
The box is the track's filtered state at the frame; the score is the track's, the mean of its
detections' scores so far.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaluation.kitti.files import Objects
from evaluation.kitti.frames import (
    Calibration,
    CameraBoxes,
    VeloBoxes,
    camera_to_velo,
    image_boxes,
    velo_to_camera,
    wrap_angle,
)
from services.tracker.core import Tracker, TrackerSettingsCore
from shared.schemas import Box, Detection, DetectionList, TrackList

FRAME_S = 0.1  # KITTI is 10 Hz
SENSOR_ID = "kitti"
TRACKER_CLASS = {"Car": "car", "Pedestrian": "pedestrian", "Cyclist": "cyclist"}


@dataclass(frozen=True)
class Written:
    """Which tracks go into the results after each frame."""

    states: tuple[str, ...] = ("confirmed",)
    updated_only: bool = True  # only those a detection updated in this frame


def detection_list(boxes: VeloBoxes, scores: np.ndarray, object_class: str, frame: int) -> DetectionList:
    detections = [
        Detection(
            box=Box(center_m=tuple(c), size_m=tuple(s), yaw_rad=float(y)),
            num_points=0,
            object_class=object_class,  # type: ignore[arg-type]
            class_confidence=1.0,
            score=float(score),
            sensor_id=SENSOR_ID,
            yaw_availability="available",  # a learned detector's heading, front from back
        )
        for c, s, y, score in zip(
            boxes.center.tolist(), boxes.lwh.tolist(), boxes.yaw.tolist(), scores.tolist(), strict=True
        )
    ]
    return DetectionList(
        stamp_s=frame * FRAME_S, frame_id="site", sensor_id=SENSOR_ID, scan_index=frame, detections=detections
    )


def _rows(tracks: TrackList, written: Written) -> list[tuple[int, float, np.ndarray]]:
    """(track id, score, [x y z l w h yaw]) of the tracks to write."""
    out = []
    for tr in tracks.tracks:
        if tr.state not in written.states or (written.updated_only and tr.misses > 0):
            continue
        box = tr.box
        out.append((tr.track_id, tr.score, np.array([*box.center_m, *box.size_m, box.yaw_rad])))
    return out


def track_sequence(
    detections: Objects,
    calib: Calibration,
    n_frames: int,
    settings: TrackerSettingsCore,
    classes: tuple[str, ...] = tuple(TRACKER_CLASS),
    written: Written = Written(),
) -> Objects:
    """Track each class of ``detections`` (one sequence) through frames 0 … n_frames − 1; the results,
    every class in one table, ids unique within the sequence."""
    frame, track_id, kind, score, velo = [], [], [], [], []
    ids: dict[tuple[str, int], int] = {}
    for cls in classes:
        tracker = Tracker(settings)
        mine = detections.take(np.flatnonzero(detections.type == cls))
        by_frame = dict(mine.by_frame())
        for f in range(n_frames):
            objs = by_frame.get(f, Objects.empty())
            boxes = camera_to_velo(objs.boxes, calib)
            tracks = tracker.update(detection_list(boxes, objs.score, TRACKER_CLASS[cls], f))
            for tid, s, row in _rows(tracks, written):
                frame.append(f)
                track_id.append(ids.setdefault((cls, tid), len(ids) + 1))
                kind.append(cls)
                score.append(s)
                velo.append(row)
    n = len(frame)
    v = np.array(velo).reshape(n, 7)
    cam = velo_to_camera(VeloBoxes(v[:, :3], v[:, 3:6], v[:, 6]), calib)
    return results(
        np.array(frame, np.int64), np.array(track_id, np.int64), np.array(kind, str), cam, calib, score
    )


def results(
    frame: np.ndarray,
    track_id: np.ndarray,
    kind: np.ndarray,
    cam: CameraBoxes,
    calib: Calibration,
    score: list[float],
) -> Objects:
    n = len(frame)
    alpha = wrap_angle(cam.ry - np.arctan2(cam.bottom[:, 0], cam.bottom[:, 2])) if n else np.empty(0)
    return Objects(
        frame=frame,
        track_id=track_id,
        type=kind,
        truncated=np.zeros(n),
        occluded=np.zeros(n),
        alpha=alpha,
        box2d=image_boxes(cam, calib) if n else np.empty((0, 4)),
        hwl=cam.hwl,
        bottom=cam.bottom,
        ry=cam.ry,
        score=np.array(score, float),
    )
