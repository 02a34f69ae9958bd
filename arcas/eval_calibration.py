"""``arcas eval-calibration --seeds 1-20``: calibration and group-sync errors on walks with known truth."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

from arcas.eval_cli import parse_seeds


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas eval-calibration", description=__doc__)
    parser.add_argument("--seeds", default="1-20", help="seeds, e.g. 1-20")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from evaluation.calibration import evaluate

    report = evaluate(parse_seeds(args.seeds))
    if args.json:
        print(json.dumps(report))
    else:
        for case, entry in report.items():
            print(f"{case:14s} " + " ".join(f"{k}={v}" for k, v in entry.items()))
    return 0
