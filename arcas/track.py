"""``arcas track``: the tracker (the service's core, unchanged) offline, on anyone's detections.

    arcas track --format kitti --detections DIR --calib DIR --out DIR [--seqs 0000,0002]
                [--classes Car,Pedestrian,Cyclist] [--config FILE.yaml] [--json]
    arcas track --format csv --detections FILE.csv --out FILE.csv [--config FILE.yaml] [--json]

KITTI: ``DIR/<Class>/<seq>.txt`` in the PointRCNN/AB3DMOT CSV layout, ``--calib DIR/<seq>.txt``;
writes ``OUT/<seq>.txt`` in KITTI tracking results format with a score, camera frame, one tracker per
class (``evaluation.kitti.track`` says what is written and the score). ``--format kitti-labels``: the
label files themselves as detections (score 1): what the tracker does with perfect detections.
``--baseline`` (KITTI): the reference tracker of ``evaluation.kitti.baseline`` instead, the yardstick
of the README's KITTI table.

CSV: ``t_s,class,score,x,y,z,length,width,height,yaw`` in the site frame (metres, radians; class
pedestrian, cyclist, car or unknown), one detection list per distinct ``t_s``; writes every track
after each list (``arcas.track_csv``).

``--config``: the tracker service's settings file; for KITTI the default is the shipped
``config/tracker-kitti.yaml`` (``--service-defaults``: the service's own settings instead). Prints
``frames``, ``seconds`` and ``frames_per_s`` (``--json``: as one JSON object).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from arcas.track_csv import track_csv
from evaluation.kitti.baseline import baseline_sequence
from evaluation.kitti.files import CLASSES, Objects, read_labels, read_pointrcnn, write_results
from evaluation.kitti.frames import Calibration
from evaluation.kitti.track import Written, track_sequence
from services.tracker.core import TrackerSettingsCore
from services.tracker.settings import TrackerSettings
from shared.errors import ArcasError, ConfigError, DataFileError
from shared.service.settings import load_settings

KITTI_CONFIG = Path(__file__).resolve().parents[1] / "config" / "tracker-kitti.yaml"


def _settings(args: argparse.Namespace) -> TrackerSettingsCore:
    """``--config``; else, for KITTI, the shipped KITTI file (``--service-defaults``: the service's own)."""
    config = args.config
    if config is None and args.format != "csv" and not args.service_defaults:
        config = KITTI_CONFIG
        if not config.is_file():
            raise ConfigError(
                f"{config} is not here (an installed copy without the repository): give --config"
            )
    if config is None:
        return TrackerSettingsCore()
    return load_settings(TrackerSettings, ["--config", str(config)], "arcas track").core()


def _labels_as_detections(labels: Objects, classes: tuple[str, ...]) -> Objects:
    """Label boxes as detections (perfect ones: score 1, no id): what the tracker alone can do."""
    kept = labels.take(np.flatnonzero(np.isin(labels.type, classes)))
    return dataclasses.replace(kept, score=np.ones(len(kept)), track_id=np.full(len(kept), -1))


def _kitti(args: argparse.Namespace, settings: TrackerSettingsCore) -> int:
    if args.calib is None:
        raise ConfigError("--format kitti needs --calib DIR (one <seq>.txt per sequence)")
    classes = tuple(c.strip() for c in args.classes.split(",") if c.strip())
    unknown = sorted(set(classes) - set(CLASSES))
    if unknown:
        raise ConfigError(f"--classes: {', '.join(unknown)} unknown; KITTI's are {', '.join(CLASSES)}")
    if not args.detections.is_dir():
        raise ConfigError(f"--detections {args.detections} is not a folder of <Class>/<seq>.txt files")
    labels = args.format == "kitti-labels"
    if labels:
        found = sorted(p.stem for p in args.detections.glob("*.txt"))
    else:
        found = sorted({p.stem for c in classes for p in (args.detections / c).glob("*.txt")})
    seqs = [s.strip() for s in args.seqs.split(",")] if args.seqs else found
    if not seqs:
        raise ConfigError(
            f"no <Class>/<seq>.txt detection files in {args.detections} for {', '.join(classes)}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    frames = 0
    for seq in seqs:
        if labels:
            parts = [_labels_as_detections(read_labels(args.detections / f"{seq}.txt"), classes)]
        else:
            parts = [
                read_pointrcnn(p) for c in classes if (p := args.detections / c / f"{seq}.txt").is_file()
            ]
        if not parts:
            raise ConfigError(f"sequence {seq}: no detections in {args.detections}/<Class>/{seq}.txt")
        detections = Objects.concatenate(parts)
        calib = Calibration.read(args.calib / f"{seq}.txt")
        n_frames = int(detections.frame.max(initial=-1)) + 1
        if args.baseline:
            tracked = baseline_sequence(detections, calib, n_frames, classes)
        else:
            written = Written(tuple(s.strip() for s in args.write.split(",")), not args.write_unmatched)
            tracked = track_sequence(detections, calib, n_frames, settings, classes, written)
        write_results(args.out / f"{seq}.txt", tracked)
        frames += n_frames
    return frames


def _csv(args: argparse.Namespace, settings: TrackerSettingsCore) -> int:
    return track_csv(args.detections, args.out, settings)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas track", description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument(
        "--format",
        choices=("kitti", "kitti-labels", "csv"),
        required=True,
        help="kitti-labels: --detections is a label_02 folder, its boxes tracked as perfect detections",
    )
    parser.add_argument("--detections", type=Path, required=True, help="kitti: a folder; csv: a file")
    parser.add_argument("--calib", type=Path, help="kitti: the folder of <seq>.txt calibration files")
    parser.add_argument("--out", type=Path, required=True, help="kitti: a folder; csv: a file")
    parser.add_argument("--seqs", help="kitti: sequences, e.g. 0000,0002 (default: every one found)")
    parser.add_argument("--classes", default="Car,Pedestrian,Cyclist", help="kitti: classes to track")
    parser.add_argument(
        "--config",
        type=Path,
        help="the tracker's settings (YAML, as the service reads); kitti: config/tracker-kitti.yaml",
    )
    parser.add_argument(
        "--service-defaults",
        action="store_true",
        help="kitti: the tracker service's default settings (a fixed sensor's) instead of the KITTI file",
    )
    parser.add_argument(
        "--baseline",
        action="store_true",
        help="kitti: the reference tracker instead (the first AB3DMOT as its paper describes it), to compare",
    )
    parser.add_argument(
        "--write",
        default="confirmed",
        help="kitti: the track states written after each frame (confirmed, tentative, coasting)",
    )
    parser.add_argument(
        "--write-unmatched",
        action="store_true",
        help="kitti: also the tracks no detection updated in the frame (their predicted box)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if not set(args.write.split(",")) <= {"confirmed", "tentative", "coasting"}:
        parser.error("--write: a comma-separated list of confirmed, tentative, coasting")
    start = time.perf_counter()
    try:
        settings = _settings(args)
        frames = (_csv if args.format == "csv" else _kitti)(args, settings)
    except (DataFileError, ConfigError) as exc:
        sys.stderr.write(f"arcas track: {exc}\n")
        return 2
    except (ArcasError, OSError) as exc:
        sys.stderr.write(f"arcas track: {exc}\n")
        return 1
    seconds = time.perf_counter() - start
    result = {"frames": frames, "seconds": round(seconds, 3), "frames_per_s": round(frames / seconds, 1)}
    print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
    return 0
