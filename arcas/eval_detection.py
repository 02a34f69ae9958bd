"""``arcas eval-detection --scene busy --seeds 1-3``: detection quality against simulator truth."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from services.detector.evaluation import evaluate
from shared.errors import ConfigError
from simulator.scene import load_scene


def parse_seeds(text: str) -> list[int]:
    """``1-10``, ``3`` or ``1,4,7``."""
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds += list(range(int(low), int(high or low) + 1))
    return seeds


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas eval-detection", description=__doc__)
    parser.add_argument("--scene", default="busy", help="shipped scene or YAML file")
    parser.add_argument("--seeds", default="1-3", help="seeds, e.g. 1-10")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per seed")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        scene = load_scene(args.scene)
    except ConfigError as exc:
        sys.stderr.write(f"arcas eval-detection: {exc}\n")
        return 2
    result = evaluate(scene, parse_seeds(args.seeds), args.duration)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{scene.name} seeds {args.seeds}: recall {result['recall']}, precision {result['precision']}, "
            f"centre error {result['center_error_m']} m, class accuracy {result['class_accuracy']}"
        )
    return 0
