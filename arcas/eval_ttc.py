"""``arcas eval-ttc --trials 30 --seed 1``: the paper's Table I (TTC per scenario and condition), simulated.

Conditions: A unaided eye, B AR + LiDAR (through the real detection pipeline), C AR + multi-headset
sharing. See ``simulator/experiment.py`` for the awareness and reaction model.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas eval-ttc", description=__doc__)
    parser.add_argument("--trials", type=int, default=30, help="seeded trials per scenario and condition")
    parser.add_argument("--seed", type=int, default=1, help="first seed (trial k uses seed + k)")
    parser.add_argument("--scenes", nargs="+", default=["ped_scooter", "ped_vehicle"])
    parser.add_argument("--reaction", type=float, default=1.5, help="perception-reaction time, seconds")
    parser.add_argument("--human-fov", type=float, default=120.0, help="unaided field of view, degrees")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--plot",
        type=Path,
        metavar="DIR",
        help="write DIR/<scenario>.png: paths, occluders and where each party became aware per condition",
    )
    args = parser.parse_args(argv)
    from simulator.experiment import CONDITIONS, ExperimentSettings, TrialResult, evaluate
    from simulator.scene import load_scene

    if args.plot is not None:
        from simulator.plot import PlotUnavailable, _pyplot

        try:
            _pyplot()  # before minutes of trials, not after
        except PlotUnavailable as exc:
            sys.stderr.write(f"arcas eval-ttc: {exc}\n")
            return 2
    settings = ExperimentSettings(perception_reaction_s=args.reaction, human_fov_deg=args.human_fov)
    scenes = {s: load_scene(s) for s in args.scenes}
    details: dict[str, dict[str, list[TrialResult]]] = {}
    report = evaluate(scenes, args.trials, args.seed, settings, details)
    if args.plot is not None:
        from simulator.plot import plot_scenario

        for name, played in scenes.items():
            rows = report[name]
            assert isinstance(rows, dict)
            written = plot_scenario(played, details[name], rows, args.plot / f"{name}.png")
            sys.stderr.write(f"wrote {written}\n")
    if args.json:
        print(json.dumps(report))
        return 0
    header = f"{'scenario / condition':34s} {'pedestrian TTC [s]':>22s} {'other party TTC [s]':>22s}"
    print(f"{header}   paper (ped, other)")
    names = {"A": "Unaided eye (baseline)", "B": "AR + LiDAR detection", "C": "AR + multi-headset sharing"}
    for scene, rows in report.items():
        print(scene)
        for condition in CONDITIONS:
            r = rows[condition]  # type: ignore[index]

            def fmt(mean: object, sd: object) -> str:
                return "n/a" if mean is None else f"{mean:.3f} ± {sd if sd is not None else 0:.3f}"

            print(
                f"  {names[condition]:32s} {fmt(r['pedestrian_ttc_mean_s'], r['pedestrian_ttc_sd_s']):>22s}"
                f" {fmt(r['other_ttc_mean_s'], r['other_ttc_sd_s']):>22s}"
                f"   ({r['paper_pedestrian_ttc_mean_s']}, {r['paper_other_ttc_mean_s']})"
            )
    return 0
