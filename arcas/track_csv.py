"""``arcas track --format csv``: detections from any detector as CSV in, tracks as CSV out.

In: a header line, then one detection a line, in the site frame (metres, radians):

    t_s,class,score,x,y,z,length,width,height,yaw

``class`` is pedestrian, cyclist, car or unknown; ``(x, y, z)`` the box's centre; ``yaw`` the heading of
its length axis from x, counter-clockwise; rows with the same ``t_s`` are one detection list (one
revolution), applied in time order. One tracker takes every class, as the service does.

Out: every track after each list (tentative ones too: filter on ``state``):

    t_s,track_id,class,state,score,x,y,z,vx,vy,vz,length,width,height,yaw
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from services.tracker.core import Tracker, TrackerSettingsCore
from shared.errors import DataFileError
from shared.schemas import Box, Detection, DetectionList

IN_FIELDS = ("t_s", "class", "score", "x", "y", "z", "length", "width", "height", "yaw")
OUT_FIELDS = (
    "t_s", "track_id", "class", "state", "score", "x", "y", "z", "vx", "vy", "vz",
    "length", "width", "height", "yaw",
)  # fmt: skip
CLASSES = ("pedestrian", "cyclist", "car", "unknown")
SENSOR_ID = "csv"


def read_detections(path: Path) -> list[DetectionList]:
    """The file's detection lists in time order; a bad line is a ``DataFileError`` (file, line, field)."""
    try:
        handle = path.open(newline="")
    except OSError as exc:
        raise DataFileError(path, None, f"cannot read: {exc}") from exc
    by_time: dict[float, list[Detection]] = {}
    with handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DataFileError(
                path, 1, f"empty; the first line is the header {','.join(IN_FIELDS)}"
            ) from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise DataFileError(path, 1, f"not CSV: {exc}") from exc
        missing = [f for f in IN_FIELDS if f not in header]
        if missing:
            raise DataFileError(
                path, 1, f"the header lacks {', '.join(missing)} (it needs {','.join(IN_FIELDS)})"
            )
        column = {name: header.index(name) for name in IN_FIELDS}
        try:
            for row in reader:
                line = reader.line_num
                if not any(cell.strip() for cell in row):
                    continue
                if len(row) != len(header):
                    raise DataFileError(path, line, f"{len(row)} fields, the header has {len(header)}")
                values: dict[str, float] = {}
                for name in IN_FIELDS:
                    if name == "class":
                        continue
                    text = row[column[name]].strip()
                    try:
                        values[name] = float(text)
                    except ValueError:
                        raise DataFileError(path, line, f"field {name!r} is {text!r}, not a number") from None
                    if not math.isfinite(values[name]):
                        raise DataFileError(path, line, f"field {name!r} is {text!r}, not a finite number")
                kind = row[column["class"]].strip().lower()
                if kind not in CLASSES:
                    raise DataFileError(
                        path, line, f"field 'class' is {kind!r}, not one of {', '.join(CLASSES)}"
                    )
                size = (values["length"], values["width"], values["height"])
                if min(size) <= 0:
                    raise DataFileError(path, line, "length, width and height must be positive")
                by_time.setdefault(values["t_s"], []).append(
                    Detection(
                        box=Box(
                            center_m=(values["x"], values["y"], values["z"]),
                            size_m=size,
                            yaw_rad=values["yaw"],
                        ),
                        num_points=0,
                        object_class=kind,  # type: ignore[arg-type]
                        class_confidence=1.0,
                        score=values["score"],
                        sensor_id=SENSOR_ID,
                    )
                )
        except (csv.Error, UnicodeDecodeError) as exc:
            raise DataFileError(path, reader.line_num, f"not CSV: {exc}") from exc
    return [
        DetectionList(stamp_s=t, frame_id="site", sensor_id=SENSOR_ID, scan_index=i, detections=dets)
        for i, (t, dets) in enumerate(sorted(by_time.items()))
    ]


def track_csv(detections: Path, out: Path, settings: TrackerSettingsCore) -> int:
    """Track the file's detections and write the tracks; the number of detection lists."""
    lists = read_detections(detections)
    tracker = Tracker(settings)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(OUT_FIELDS)
        for detection_list in lists:
            tracks = tracker.update(detection_list)
            for tr in tracks.tracks:
                box = tr.box
                numbers = (*tr.position_m, *tr.velocity_mps, *box.size_m, box.yaw_rad)
                writer.writerow(
                    [
                        f"{detection_list.stamp_s:.6f}",
                        tr.track_id,
                        tr.object_class,
                        tr.state,
                        f"{tr.score:.6f}",
                    ]
                    + [f"{v:.4f}" for v in numbers]
                )
    return len(lists)
