"""``arcas eval-ttc --trials 30 --seed 1``: the paper's Table I (TTC per scenario and condition), simulated.

Conditions: A unaided eye, B AR + LiDAR (through the real detection pipeline), C AR + multi-headset
sharing. See ``evaluation/ttc.py`` for the awareness and reaction model.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from arcas.progress import bar


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas eval-ttc", description=__doc__)
    parser.add_argument("--trials", type=int, default=30, help="seeded trials per scenario and condition")
    parser.add_argument("--seed", type=int, default=1, help="first seed (trial k uses seed + k)")
    parser.add_argument("--scenes", nargs="+", default=["ped_scooter", "ped_vehicle"])
    parser.add_argument("--reaction", type=float, default=1.5, help="perception-reaction time, seconds")
    parser.add_argument("--human-fov", type=float, default=120.0, help="unaided field of view, degrees")
    parser.add_argument(
        "--awareness",
        choices=["alert", "shown"],
        default="alert",
        help="what makes a wearer aware in B and C: alert = a box in view or an arrow at a risk above low "
        "(default); shown = any box in view or arrow, however far",
    )
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--plot",
        type=Path,
        metavar="DIR",
        help="write DIR/<scenario>.png: paths, occluders and where each party became aware per condition",
    )
    parser.add_argument(
        "--realtime",
        type=int,
        nargs="?",
        const=3,
        metavar="N",
        help="instead: play N trials per scenario (default 3, after a warm-up) of condition B through the "
        "real processes — router, seven services, UDP from the simulator, a headset on the gateway — and "
        "compare each awareness time with the simulated-time path (about (N + 1) × 22 s per scenario)",
    )
    args = parser.parse_args(argv)
    from evaluation.ttc import CONDITIONS, ExperimentSettings, TrialResult, evaluate
    from simulator.scene import load_scene

    if args.realtime is not None:
        return _realtime(args)

    if args.plot is not None:
        from evaluation.ttc_plot import PlotUnavailable, pyplot

        try:
            pyplot()  # before minutes of trials, not after
        except PlotUnavailable as exc:
            sys.stderr.write(f"arcas eval-ttc: {exc}\n")
            return 2
    settings = ExperimentSettings(
        perception_reaction_s=args.reaction, human_fov_deg=args.human_fov, awareness=args.awareness
    )
    scenes = {s: load_scene(s) for s in args.scenes}
    details: dict[str, dict[str, list[TrialResult]]] = {}
    with bar(len(scenes) * len(CONDITIONS) * args.trials, "trials", args.json) as progress:
        report = evaluate(scenes, args.trials, args.seed, settings, details, tick=progress.update)
    if args.plot is not None:
        from evaluation.ttc_plot import plot_scenario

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


def _realtime(args: argparse.Namespace) -> int:
    from arcas.realtime_ttc import realtime_trials
    from evaluation.ttc import ExperimentSettings
    from simulator.scene import load_scene

    settings = ExperimentSettings(
        perception_reaction_s=args.reaction, human_fov_deg=args.human_fov, awareness=args.awareness
    )
    report = {}
    for name in args.scenes:
        sys.stderr.write(f"{name}: a warm-up trial, then {args.realtime} through the processes\n")
        report[name] = realtime_trials(
            load_scene(name),
            args.seed,
            args.realtime,
            settings,
            say=lambda line: sys.stderr.write(line + "\n"),
        )
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{'scenario':12s} {'seed':>4s}  {'aware at [s]: simulated':>24s} {'realtime':>9s} {'Δ':>7s}"
          f"  {'pedestrian TTC [s]: simulated':>30s} {'realtime':>9s}")  # fmt: skip
    for name, result in report.items():
        for row in result["trials"]:

            def cell(value: object, width: int) -> str:
                return f"{value:>{width}.3f}" if isinstance(value, float) else f"{'n/a':>{width}s}"

            print(
                f"{name:12s} {row['seed']:>4d}  {cell(row['simulated_aware_s'], 24)} "
                f"{cell(row['realtime_aware_s'], 9)} {cell(row['delta_s'], 7)}  "
                f"{cell(row['simulated_pedestrian_ttc_s'], 30)} {cell(row['realtime_pedestrian_ttc_s'], 9)}"
            )
        print(
            f"{name}: {result['compared']} of {len(result['trials'])} compared, |Δ| p50 "
            f"{result['abs_delta_p50_s']} s, max {result['abs_delta_max_s']} s; "
            f"wearer calibrated with rmse {result['calibration_rmse_m']} m"
        )
    return 0
