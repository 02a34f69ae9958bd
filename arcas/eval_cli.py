"""What ``arcas eval-detection`` and ``arcas eval-tracking`` share: scene, seeds, duration, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence

from arcas.progress import bar
from shared.errors import ConfigError, DataFileError
from simulator.scene import load_scene
from simulator.shapes import SHAPES

Evaluate = Callable[..., dict[str, object]]  # (scene, seeds, duration, **options)


def parse_seeds(text: str) -> list[int]:
    """``1-10``, ``3`` or ``1,4,7``."""
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds += list(range(int(low), int(high or low) + 1))
    return seeds


def without_nan(value: object, digits: int | None = None) -> object:
    """``value`` for JSON, which has no NaN: a figure with no samples (MOTA of a run with no truth in
    view) is null; floats rounded to ``digits`` when given."""
    if isinstance(value, float):
        return None if math.isnan(value) else (round(value, digits) if digits is not None else value)
    if isinstance(value, dict):
        return {k: without_nan(v, digits) for k, v in value.items()}
    if isinstance(value, list):
        return [without_nan(v, digits) for v in value]
    return value


def run_evaluation(
    prog: str,
    description: str,
    argv: Sequence[str] | None,
    evaluate: Callable[[], Evaluate],
    flags: dict[str, str] | None = None,
) -> int:
    """Parse the shared options, load the scene, run ``evaluate()`` (imported late) and print the result.
    ``flags``: the evaluation's own on/off options (name -> help), passed to it as keyword arguments."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    for name, text in (flags or {}).items():
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name, action="store_true", help=text)
    parser.add_argument("--scene", default="busy", help="shipped scene or YAML file")
    parser.add_argument("--seeds", default="1-3", help="seeds, e.g. 1-10")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per seed")
    parser.add_argument(
        "--trajectories",
        metavar="DIR",
        help="recorded trajectories the scene's recorded agents replay (VRU layout, obsmat.txt files); "
        "default: the shared set beside the checkout",
    )
    parser.add_argument(
        "--trajectory-split",
        choices=("all", "a", "b"),
        help="replay only one half of the recordings (split by file), e.g. tune on a and report on b",
    )
    parser.add_argument(
        "--shapes",
        choices=SHAPES,
        help="road users as articulated bodies, riders and cars, or as plain boxes (default: the scene's, "
        "articulated in every shipped scene)",
    )
    parser.add_argument(
        "--mixed-pixels",
        type=float,
        metavar="SHARE",
        help="share of beams straddling a depth edge that return a range between the two surfaces, "
        "on every sensor (default: the scene's, 0.3 in the shipped scenes but two_sensors)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        scene = load_scene(args.scene)
        if args.shapes is not None:
            scene = scene.model_copy(update={"shapes": args.shapes})
        if args.mixed_pixels is not None:
            if not 0.0 <= args.mixed_pixels <= 1.0:
                raise ConfigError(f"--mixed-pixels must be a share from 0 to 1, got {args.mixed_pixels}")
            sensors = [s.model_copy(update={"mixed_pixel_share": args.mixed_pixels}) for s in scene.sensors]
            scene = scene.model_copy(update={"sensors": sensors})
        recorded = {
            k: v
            for k, v in (("folder", args.trajectories), ("split", args.trajectory_split))
            if v is not None
        }
        if recorded:
            if scene.recorded is None:
                raise ConfigError(
                    f"scene {scene.name!r} has no recorded agents (--trajectories, --trajectory-split)"
                )
            scene = scene.model_copy(update={"recorded": scene.recorded.model_copy(update=recorded)})
        options = {name: getattr(args, name) for name in flags or {}}
        seeds = parse_seeds(args.seeds)
        run = evaluate()
        with bar(len(seeds), "seeds", args.json) as progress:
            result = run(scene, seeds, args.duration, tick=progress.update, **options)
    except (ConfigError, DataFileError) as exc:
        sys.stderr.write(f"{prog}: {exc}\n")
        return 2
    result = without_nan(result)  # type: ignore[assignment]
    print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
    return 0
