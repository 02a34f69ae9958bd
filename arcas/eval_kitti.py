"""``arcas eval-kitti --results DIR --labels DIR [--seqs 0000,0002] [--json]``: KITTI 3D MOT scores.

``DIR/<seq>.txt`` results (KITTI tracking format with a score) against ``label_02``-style labels, per
class, as ``evaluation.kitti.score`` defines them (3D IoU ≥ 0.25, the best-MOTA threshold, sAMOTA and
AMOTA over 40 recall levels). ``--json``: ``{"Car": {"MOTA", "MOTP", "sAMOTA", "AMOTA", "IDS", "FRAG",
"FP", "FN", "TP", "GT", "best_threshold"}, ...}``, the accuracies as fractions. Sequences: every label
file by default; a sequence without a results file has no output (every label a miss).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from shared.errors import ConfigError, DataFileError


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas eval-kitti", description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--results", type=Path, required=True, help="folder of <seq>.txt results")
    parser.add_argument("--labels", type=Path, required=True, help="folder of <seq>.txt labels (label_02)")
    parser.add_argument("--seqs", help="sequences, e.g. 0000,0002 (default: every label file)")
    parser.add_argument("--classes", default="Car,Pedestrian,Cyclist")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from evaluation.kitti.files import Objects, read_labels, read_results, sequences
    from evaluation.kitti.score import score_class

    try:
        for folder, what in ((args.results, "--results"), (args.labels, "--labels")):
            if not folder.is_dir():
                raise ConfigError(f"{what} {folder} is not a folder")
        seqs = [s.strip() for s in args.seqs.split(",")] if args.seqs else sequences(args.labels)
        if not seqs:
            raise ConfigError(f"no <seq>.txt label files in {args.labels}")
        labels = {seq: read_labels(args.labels / f"{seq}.txt") for seq in seqs}
        results = {
            seq: read_results(p) if (p := args.results / f"{seq}.txt").is_file() else Objects.empty()
            for seq in seqs
        }
        scores = {cls: score_class(labels, results, cls).as_dict() for cls in args.classes.split(",")}
    except (ConfigError, DataFileError, ValueError) as exc:
        sys.stderr.write(f"arcas eval-kitti: {exc}\n")
        return 2
    if args.json:
        print(json.dumps(scores))
        return 0
    keys = ("MOTA", "MOTP", "sAMOTA", "AMOTA", "IDS", "FRAG", "FP", "FN", "best_threshold")
    print(f"{'class':<11}" + "".join(f"{k:>15}" for k in keys))
    for cls, score in scores.items():
        cells = [f"{score[k]:.4f}" if isinstance(score[k], float) else str(score[k]) for k in keys]
        print(f"{cls:<11}" + "".join(f"{c:>15}" for c in cells))
    return 0
