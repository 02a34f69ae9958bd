"""``arcas eval-calibration --seeds 1-20``: calibration and group-sync errors on walks with known truth.

``--advio DIR``: the calibration core against real AR tracking instead (``DIR/advio-NN/`` as the ADVIO
layout: ground truth, ARKit, ARCore): placement error while calibrated beside the oracle and the
calibrate-once baseline, per sequence and in total (``evaluation.advio``)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from arcas.eval_cli import parse_seeds, without_nan
from arcas.progress import bar


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas eval-calibration", description=__doc__)
    parser.add_argument("--seeds", default="1-20", help="seeds, e.g. 1-20")
    parser.add_argument("--advio", type=Path, help="a folder of advio-NN/ sequences: real AR tracking")
    parser.add_argument("--devices", default="arkit,arcore", help="--advio: which phones play headsets")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.advio is not None:
        return _advio(args)
    from evaluation.calibration import CASES, evaluate

    seeds = parse_seeds(args.seeds)
    with bar(len(CASES) * len(seeds), "trials", args.json) as progress:
        report = evaluate(seeds, tick=progress.update)
    if args.json:
        print(json.dumps(report))
    else:
        for case, entry in report.items():
            print(f"{case:14s} " + " ".join(f"{k}={v}" for k, v in entry.items()))
    return 0


def _advio(args: argparse.Namespace) -> int:
    from evaluation.advio import DEVICES, evaluate_advio
    from shared.errors import DataFileError

    devices = tuple(d.strip() for d in args.devices.split(",") if d.strip())
    unknown = sorted(set(devices) - set(DEVICES))
    if unknown or not devices:
        sys.stderr.write(
            f"arcas eval-calibration: --devices: {', '.join(unknown)} unknown; {', '.join(DEVICES)}\n"
        )
        return 2
    runs = sum((seq / DEVICES[d]).is_file() for seq in args.advio.glob("advio-*") for d in devices)
    try:
        with bar(runs, "phone runs", args.json) as progress:
            report = evaluate_advio(
                args.advio, devices=devices, seed=parse_seeds(args.seeds)[0], tick=progress.update
            )
    except DataFileError as exc:
        sys.stderr.write(f"arcas eval-calibration: {exc}\n")
        return 2

    cleaned: dict[str, Any] = without_nan(report, digits=4)  # type: ignore[assignment]
    if args.json:
        print(json.dumps(cleaned))
    else:
        for name, entry in [*cleaned["sequences"].items(), ("total", cleaned["total"])]:
            print(f"{name:10s} " + " ".join(f"{k}={v}" for k, v in entry.items()))
    return 0
