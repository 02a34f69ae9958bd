"""``arcas eval-ttc --trials 30 --seed 1``: the paper's Table I (TTC per scenario and condition), simulated.

Conditions: A unaided eye, B AR + LiDAR (through the real detection pipeline), C AR + multi-headset
sharing. See ``evaluation/ttc.py`` for the awareness and reaction model. B predicts along the site's
paths, learned first from ``--train-trials`` trials of each scene (seeds from 1,000,001; ``--no-paths``:
without them); per scenario and condition also the missed conflicts, PET and DRAC; and the false
alerts per hour in ordinary traffic, ``no_conflict`` (``evaluation/false_alerts.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from arcas.progress import bar

TRAIN_SEED = 1_000_001  # the trials the site's paths are learned from: far from any evaluated seed
NO_CONFLICT_TRIAL_S = 60.0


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
    parser.add_argument(
        "--no-paths",
        action="store_true",
        help="B without the site's learned paths: the straight-line and constant-turn prediction alone",
    )
    parser.add_argument(
        "--train-trials",
        type=int,
        default=10,
        metavar="N",
        help="trials per scene whose tracks the paths are learned from, seeds %(default)s apart from the "
        f"evaluated ones (from {TRAIN_SEED}; default %(default)s)",
    )
    parser.add_argument(
        "--no-conflict-trials",
        type=int,
        default=60,
        metavar="N",
        help="60 s trials of the no_conflict scene whose false alerts are counted (default 60: an hour; "
        "0: none)",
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
        "real processes — router, the services, UDP from the simulator, a headset on the gateway — and "
        "compare each awareness time with the simulated-time path (about (N + 1) × 22 s per scenario)",
    )
    args = parser.parse_args(argv)
    from evaluation.false_alerts import evaluate_no_conflict
    from evaluation.ttc import CONDITIONS, ExperimentSettings, TrialResult, evaluate, learn_paths
    from shared.schemas import PathSet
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
    quiet = load_scene("no_conflict") if args.no_conflict_trials > 0 else None
    paths: dict[str, PathSet] = {}
    if not args.no_paths and args.train_trials > 0:
        learning = {**scenes, **({"no_conflict": quiet} if quiet is not None else {})}
        train = range(TRAIN_SEED, TRAIN_SEED + args.train_trials)
        with bar(len(learning) * args.train_trials, "trials learned from", args.json) as progress:
            for name, scene in learning.items():
                duration = NO_CONFLICT_TRIAL_S if name == "no_conflict" else settings.duration_s
                paths[name] = learn_paths(
                    scene, train, dataclasses.replace(settings, duration_s=duration), progress.update
                )
    details: dict[str, dict[str, list[TrialResult]]] = {}
    with bar(len(scenes) * len(CONDITIONS) * args.trials, "trials", args.json) as progress:
        report = evaluate(scenes, args.trials, args.seed, settings, details, progress.update, paths)
    if quiet is not None:
        with bar(args.no_conflict_trials, "no_conflict trials", args.json) as progress:
            report["no_conflict"] = evaluate_no_conflict(
                quiet, args.no_conflict_trials, args.seed, settings, paths.get("no_conflict"),
                NO_CONFLICT_TRIAL_S, progress.update,
            )  # fmt: skip
    report["paths_learned"] = {
        name: {"paths": len(found.paths), "tracks_learned": found.tracks_learned}
        for name, found in paths.items()
    }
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
    print(f"{header} {'missed':>6s} {'PET [s]':>8s} {'DRAC [m/s²]':>11s}   paper (ped, other)")
    names = {"A": "Unaided eye (baseline)", "B": "AR + LiDAR detection", "C": "AR + multi-headset sharing"}
    for scene in scenes:
        rows = report[scene]
        print(scene + ("" if args.no_paths or scene not in paths else " (B with the learned paths)"))
        for condition in CONDITIONS:
            r = rows[condition]  # type: ignore[index]

            def fmt(mean: object, sd: object) -> str:
                return "n/a" if mean is None else f"{mean:.3f} ± {sd if sd is not None else 0:.3f}"

            def num(value: object, width: int) -> str:
                return f"{value:>{width}.3f}" if isinstance(value, float) else f"{'n/a':>{width}s}"

            print(
                f"  {names[condition]:32s} {fmt(r['pedestrian_ttc_mean_s'], r['pedestrian_ttc_sd_s']):>22s}"
                f" {fmt(r['other_ttc_mean_s'], r['other_ttc_sd_s']):>22s} {r['missed_conflicts']:>6d}"
                f" {num(r['pet_mean_s'], 8)} {num(r['drac_mean_mps2'], 11)}"
                f"   ({r['paper_pedestrian_ttc_mean_s']}, {r['paper_other_ttc_mean_s']})"
            )
    quiet_rows = report.get("no_conflict")
    if isinstance(quiet_rows, dict):
        b, c = quiet_rows["B"], quiet_rows["C"]
        line = f"no_conflict ({b['hours']} h): false alerts per hour B {b['false_alerts_per_hour']}"
        if "without_paths" in b:
            line += f" (without the paths {b['without_paths']['false_alerts_per_hour']})"
        print(line + f", C {c['false_alerts_per_hour']}")
    return 0


def _realtime(args: argparse.Namespace) -> int:
    from arcas.realtime_ttc import realtime_trials
    from evaluation.ttc import ExperimentSettings, path_learner
    from simulator.scene import load_scene

    settings = ExperimentSettings(
        perception_reaction_s=args.reaction, human_fov_deg=args.human_fov, awareness=args.awareness
    )
    report = {}
    for name in args.scenes:
        scene = load_scene(name)
        learned = None
        if not args.no_paths and args.train_trials > 0:
            sys.stderr.write(f"{name}: learning the paths from {args.train_trials} trials\n")
            learned = path_learner(scene, range(TRAIN_SEED, TRAIN_SEED + args.train_trials), settings)
        sys.stderr.write(f"{name}: a warm-up trial, then {args.realtime} through the processes\n")
        report[name] = realtime_trials(
            scene,
            args.seed,
            args.realtime,
            settings,
            say=lambda line: sys.stderr.write(line + "\n"),
            learned=learned,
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
            f"{name}: {result['compared']} of {len(result['trials'])} compared "
            f"({result['within_0_2_s']} within 0.2 s), |Δ| p50 "
            f"{result['abs_delta_p50_s']} s, max {result['abs_delta_max_s']} s; "
            f"wearer calibrated with rmse {result['calibration_rmse_m']} m"
        )
    return 0
