"""KITTI tracking files: labels, tracking results (labels plus a score) and the PointRCNN/AB3DMOT
detection CSV. Read into ``Objects`` (one row per object, columns as arrays); a malformed line is a
``DataFileError`` naming the file, the line and the field.

    labels   frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry        (spaces)
    results  frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry score  (spaces)
    PointRCNN frame,type,x1,y1,x2,y2,score,h,w,l,x,y,z,ry,alpha   type 1 Pedestrian, 2 Car, 3 Cyclist
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaluation.kitti.frames import CameraBoxes
from shared.errors import DataFileError

CLASSES = ("Car", "Pedestrian", "Cyclist")
POINTRCNN_TYPES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
_LABEL_FIELDS = (
    "frame", "track_id", "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2",
    "h", "w", "l", "x", "y", "z", "ry",
)  # fmt: skip
_RESULT_FIELDS = (*_LABEL_FIELDS, "score")
_POINTRCNN_FIELDS = (
    "frame", "type", "x1", "y1", "x2", "y2", "score", "h", "w", "l", "x", "y", "z", "ry", "alpha",
)  # fmt: skip


@dataclass(frozen=True)
class Objects:
    """Objects of one sequence, one row each. ``box2d`` (N, 4) is x1 y1 x2 y2 in pixels; ``bottom``,
    ``hwl``, ``ry`` the 3D box in the rectified camera frame; ``score`` NaN where the file has none."""

    frame: np.ndarray
    track_id: np.ndarray
    type: np.ndarray  # str
    truncated: np.ndarray
    occluded: np.ndarray
    alpha: np.ndarray
    box2d: np.ndarray
    hwl: np.ndarray
    bottom: np.ndarray
    ry: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def boxes(self) -> CameraBoxes:
        return CameraBoxes(self.bottom, self.hwl, self.ry)

    def take(self, rows: np.ndarray) -> Objects:
        return Objects(*(getattr(self, name)[rows] for name in self.__dataclass_fields__))

    def by_frame(self) -> Iterator[tuple[int, Objects]]:
        """(frame, its objects) for each frame that has any, in frame order."""
        if not len(self.frame):
            return
        order = np.argsort(self.frame, kind="stable")
        frames = self.frame[order]
        starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]])
        for start, end in zip(starts, [*starts[1:], len(order)], strict=True):
            yield int(frames[start]), self.take(order[start:end])

    @classmethod
    def empty(cls) -> Objects:
        return _objects([])

    @classmethod
    def concatenate(cls, parts: list[Objects]) -> Objects:
        """The rows of every part, in order."""
        return cls(*(np.concatenate([getattr(o, n) for o in parts]) for n in cls.__dataclass_fields__))


def _number(path: Path, line: int, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DataFileError(path, line, f"field {name!r} is {text!r}, not a number") from None
    if not np.isfinite(value):
        raise DataFileError(path, line, f"field {name!r} is {text!r}, not a finite number")
    return value


# frame, track id, type, truncated, occluded, alpha, [x1 y1 x2 y2 h w l x y z], (ry, score)
_Row = tuple[int, int, str, float, float, float, list[float], tuple[float, float]]


def _objects(rows: list[_Row]) -> Objects:
    n = len(rows)
    numbers = np.array([r[6] for r in rows], float).reshape(n, 10)  # x1 y1 x2 y2 h w l x y z
    return Objects(
        frame=np.array([r[0] for r in rows], np.int64),
        track_id=np.array([r[1] for r in rows], np.int64),
        type=np.array([r[2] for r in rows], dtype=str),
        truncated=np.array([r[3] for r in rows], float),
        occluded=np.array([r[4] for r in rows], float),
        alpha=np.array([r[5] for r in rows], float),
        box2d=numbers[:, 0:4],
        hwl=numbers[:, 4:7],
        bottom=numbers[:, 7:10],
        ry=np.array([r[7][0] for r in rows], float) if n else np.empty(0),
        score=np.array([r[7][1] for r in rows], float) if n else np.empty(0),
    )


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFileError(path, None, f"cannot read: {exc}") from exc
    for number, line in enumerate(text.splitlines(), 1):
        if line.strip():
            yield number, line


def _read_tracking(path: Path, with_score: bool) -> Objects:
    names = _RESULT_FIELDS if with_score else _LABEL_FIELDS
    rows: list[_Row] = []
    for number, line in _lines(path):
        fields = line.split()
        if len(fields) != len(names):
            raise DataFileError(
                path, number, f"{len(fields)} fields, a line has {len(names)}: {' '.join(names)}"
            )
        values = {name: fields[i] for i, name in enumerate(names)}
        n = {name: _number(path, number, name, values[name]) for name in names if name != "type"}
        for name in ("frame", "track_id"):
            if n[name] != int(n[name]) or (name == "frame" and n[name] < 0):
                raise DataFileError(path, number, f"field {name!r} is {values[name]!r}, not a whole number")
        rows.append(
            (
                int(n["frame"]),
                int(n["track_id"]),
                values["type"],
                n["truncated"],
                n["occluded"],
                n["alpha"],
                [n[k] for k in ("x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z")],
                (n["ry"], n["score"] if with_score else np.nan),
            )
        )
    return _objects(rows)


def read_labels(path: Path) -> Objects:
    """A KITTI tracking label file (``label_02/NNNN.txt``)."""
    return _read_tracking(path, with_score=False)


def read_results(path: Path) -> Objects:
    """A tracking results file (the labels' columns and a score)."""
    return _read_tracking(path, with_score=True)


def read_pointrcnn(path: Path) -> Objects:
    """A PointRCNN detection file (``<Class>/NNNN.txt``); ``track_id`` is −1 and ``truncated`` 0."""
    rows: list[_Row] = []
    for number, line in _lines(path):
        fields = [f.strip() for f in line.split(",")]
        if len(fields) != len(_POINTRCNN_FIELDS):
            raise DataFileError(
                path,
                number,
                f"{len(fields)} fields, a line has {len(_POINTRCNN_FIELDS)}: {','.join(_POINTRCNN_FIELDS)}",
            )
        n = {name: _number(path, number, name, fields[i]) for i, name in enumerate(_POINTRCNN_FIELDS)}
        if n["frame"] != int(n["frame"]) or n["frame"] < 0:
            raise DataFileError(path, number, f"field 'frame' is {fields[0]!r}, not a frame number")
        kind = POINTRCNN_TYPES.get(int(n["type"])) if n["type"] == int(n["type"]) else None
        if kind is None:
            raise DataFileError(
                path, number, f"field 'type' is {fields[1]!r}: 1 pedestrian, 2 car, 3 cyclist"
            )
        if min(n["h"], n["w"], n["l"]) <= 0:
            raise DataFileError(path, number, "the box's h, w and l must be positive")
        rows.append(
            (
                int(n["frame"]),
                -1,
                kind,
                0.0,
                0.0,
                n["alpha"],
                [n[k] for k in ("x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z")],
                (n["ry"], n["score"]),
            )
        )
    return _objects(rows)


def write_results(path: Path, objects: Objects) -> None:
    """``objects`` in the results format, frame by frame."""
    lines = []
    for i in np.lexsort((objects.track_id, objects.frame)):
        x1, y1, x2, y2 = objects.box2d[i]
        h, w, length = objects.hwl[i]
        x, y, z = objects.bottom[i]
        lines.append(
            f"{objects.frame[i]} {objects.track_id[i]} {objects.type[i]} 0 0 {objects.alpha[i]:.6f} "
            f"{x1:.4f} {y1:.4f} {x2:.4f} {y2:.4f} {h:.6f} {w:.6f} {length:.6f} "
            f"{x:.6f} {y:.6f} {z:.6f} {objects.ry[i]:.6f} {objects.score[i]:.6f}"
        )
    path.write_text("".join(f"{line}\n" for line in lines))


def sequences(folder: Path) -> list[str]:
    """The sequence names (``NNNN``) of the ``NNNN.txt`` files in ``folder``, sorted."""
    return sorted(p.stem for p in folder.glob("*.txt"))
