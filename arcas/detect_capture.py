"""``arcas detect-capture CAPTURE``: the detector over every revolution of a Velodyne pcap/pcapng capture.

One line per revolution: points, whether it is complete, the background model's state, the detections
(by class), and how much of the scene changed since the revolution before — the share of ring × azimuth
cells seen in both whose range moved by more than 0.3 m. A roadside sensor's static scene changes in
well under 1 % of its cells; a sensor on a moving vehicle changes everywhere, and then everything is
foreground (the background model is for a fixed sensor).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from services.detector.background import BackgroundSettings
from services.detector.core import Detector, DetectorSettingsCore
from services.detector.occlusion import range_image
from services.lidar_ingest.offline import capture_clouds
from shared.errors import ConfigError

CHANGED_BY_M = 0.3


def revolutions(capture: Path, model: str = "auto", learn_s: float = 0.35) -> Iterator[dict[str, object]]:
    detector = Detector(DetectorSettingsCore(background=BackgroundSettings(learn_s=learn_s)))
    previous: np.ndarray | None = None
    for index, cloud in enumerate(capture_clouds(capture, model)):
        detections = detector.detect(cloud)
        background = detector.sensors[cloud.sensor_id].background
        pts = cloud.points
        cell = background.cells(pts["ring"], pts["azimuth_deg"])
        image = range_image(
            cell, np.sqrt(pts["x"] ** 2 + pts["y"] ** 2 + pts["z"] ** 2), background.rings, background.bins
        )
        changed = None
        if previous is not None:
            both = np.isfinite(image) & np.isfinite(previous)
            if both.any():
                changed = round(float((np.abs(image[both] - previous[both]) > CHANGED_BY_M).mean()), 4)
        previous = image
        yield {
            "revolution": index,
            "points": len(pts),
            "complete": cloud.complete,
            "background": background.state,
            "detections": len(detections.detections),
            "classes": dict(Counter(d.object_class for d in detections.detections)),
            "changed_fraction": changed,
        }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas detect-capture", description=__doc__)
    parser.add_argument("capture", type=Path, help="pcap or pcapng file of Velodyne UDP packets")
    parser.add_argument("--model", default="auto", choices=["auto", "VLP-16", "VLP-32C", "HDL-32E"])
    parser.add_argument("--learn-s", type=float, default=0.35, help="seconds that teach the background")
    parser.add_argument("--json", action="store_true", help="one JSON object per revolution")
    args = parser.parse_args(argv)
    if not args.capture.is_file():
        sys.stderr.write(f"arcas detect: {args.capture} does not exist\n")
        return 2
    try:
        for row in revolutions(args.capture, args.model, args.learn_s):
            if args.json:
                print(json.dumps(row))
            else:
                changed = "-" if row["changed_fraction"] is None else f"{row['changed_fraction']:.1%}"
                partial = "" if row["complete"] else " (partial)"
                print(
                    f"{row['revolution']:4d}  {row['points']:6d} points{partial:10s}  {row['background']:8s}"
                    f"  {row['detections']:3d} detections {row['classes']}  changed {changed}"
                )
    except ConfigError as error:
        sys.stderr.write(f"arcas detect: {error}\n")
        return 2
    return 0
