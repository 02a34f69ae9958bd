"""``arcas eval-tracking --scene busy --seeds 1-3``: MOT metrics of the chain against simulator truth."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from arcas.eval_detection import parse_seeds
from shared.errors import ConfigError
from simulator.scene import load_scene


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas eval-tracking", description=__doc__)
    parser.add_argument("--scene", default="busy", help="shipped scene or YAML file")
    parser.add_argument("--seeds", default="1-3", help="seeds, e.g. 1-10")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per seed")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        scene = load_scene(args.scene)
    except ConfigError as exc:
        sys.stderr.write(f"arcas eval-tracking: {exc}\n")
        return 2
    from services.tracker.evaluation import evaluate  # motmetrics is a dev dependency

    result = evaluate(scene, parse_seeds(args.seeds), args.duration)
    print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
    return 0
