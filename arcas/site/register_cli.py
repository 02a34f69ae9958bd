"""``arcas register --sensor a=CAPTURE_A --sensor b=CAPTURE_B [--initial b=X,Y,YAW] --out site.yaml``:
every sensor's pose in the first one's site frame (arcas.site.register). The first sensor keeps the
pose the site file gives it (else its survey's height and tilt at the origin); each other is placed
by registration to it, and written into the site file with its fitness, RMSE and constraints."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shared.errors import ConfigError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="arcas register", description=__doc__)
    parser.add_argument(
        "--sensor", action="append", required=True, metavar="ID=CAPTURE", help="a sensor and its capture (2+)"
    )
    parser.add_argument(
        "--initial", action="append", default=[], metavar="ID=X,Y,YAW", help="a guess of a sensor's pose"
    )
    parser.add_argument("--model", default="auto", choices=["auto", "VLP-16", "VLP-32C", "HDL-32E"])
    parser.add_argument("--seconds", type=float, default=10.0, help="how much of each capture to use")
    parser.add_argument("--out", type=Path, help="the site file to write the poses into")
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    return parser


def _pairs(values: list[str], what: str) -> dict[str, str]:
    out = {}
    for value in values:
        name, sep, rest = value.partition("=")
        if not sep or not name or not rest:
            raise ConfigError(f"{what} {value!r}: give ID=VALUE")
        out[name] = rest
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from arcas.site import register as reg
    from arcas.site.sitefile import SensorPose, load, update_pose
    from arcas.site.survey import clouds_of, learn_static, survey

    try:
        captures = _pairs(args.sensor, "--sensor")
        if len(captures) < 2:
            raise ConfigError("give two sensors or more: --sensor a=CAPTURE --sensor b=CAPTURE")
        guesses = {}
        for name, text in _pairs(args.initial, "--initial").items():
            try:
                x, y, yaw = (float(v) for v in text.split(","))
            except ValueError:
                raise ConfigError(f"--initial {name}={text}: give X,Y,YAW (metres, degrees)") from None
            guesses[name] = (x, y, yaw)
        statics = {}
        for name, capture in captures.items():
            if not Path(capture).is_file():
                raise ConfigError(f"--sensor {name}={capture}: no such capture file")
            statics[name] = learn_static(clouds_of(capture, args.model, args.seconds))
            if len(statics[name].points) == 0:
                raise ConfigError(f"{capture}: no revolution of a known Velodyne model in it")
        names = list(captures)
        reference = names[0]
        site = load(args.out) if args.out is not None and args.out.exists() else None
        known = next((s.pose for s in site.sensors if s.id == reference), None) if site is not None else None
        if known is None:  # the origin under the reference sensor, levelled by its survey
            first = survey(statics[reference])
            known = SensorPose(
                z_m=first.height_m or 0.0, roll_deg=first.roll_deg or 0.0, pitch_deg=first.pitch_deg or 0.0
            )
        pose = known.as_pose()
        from scipy.spatial.transform import Rotation

        reference_to_site = reg.matrix(Rotation.from_quat(pose.orientation_xyzw).as_matrix(), pose.position_m)
        report: dict[str, Any] = {"reference": reference, "sensors": {}, "refused": False}
        placements: dict[str, dict[str, float]] = {}
        for name in names[1:]:
            initial = None
            if name in guesses:  # a guess in the site frame, as a guess of name -> reference
                x, y, yaw = guesses[name]
                initial = np.linalg.inv(reference_to_site) @ reg.yaw_guess(x, y, yaw, z=known.z_m)
            result = reg.register(statics[name].points, statics[reference].points, initial)
            in_site = reg.pose_of(result.transform, reference_to_site)
            placed = SensorPose.from_matrix(in_site[:3, :3], in_site[:3, 3])
            report["sensors"][name] = {
                "position_m": [round(v, 4) for v in (placed.x_m, placed.y_m, placed.z_m)],
                "yaw_deg": round(placed.yaw_deg, 4),
                "roll_deg": round(placed.roll_deg, 4),
                "pitch_deg": round(placed.pitch_deg, 4),
                "fitness": round(result.fitness, 4),
                "rmse_m": round(result.rmse_m, 4) if math.isfinite(result.rmse_m) else None,
                "see_through": round(result.see_through, 4),
                "constraint": result.constraint,
                "coarse": result.coarse,
                "refused": result.refused,
                "reason": result.reason,
            }
            report["refused"] = report["refused"] or result.refused
            placements[name] = placed.model_dump()
        if args.out is not None and not report["refused"]:  # all of them, or none: the reference first
            model = None if args.model == "auto" else args.model
            for name, fields in {reference: known.model_dump(), **placements}.items():
                update_pose(args.out, name, fields, model)
    except ConfigError as exc:
        sys.stderr.write(f"arcas register: {exc}\n")
        return 2
    if args.json:
        print(json.dumps(report))
    else:
        for name, r in report["sensors"].items():
            if r["refused"]:
                print(f"{name}: refused: {r['reason']}")
            else:
                x, y, z = r["position_m"]
                print(
                    f"{name}: at ({x:.3f}, {y:.3f}, {z:.3f}) m, yaw {r['yaw_deg']:.2f}°, "
                    f"roll {r['roll_deg']:.2f}°, pitch {r['pitch_deg']:.2f}° (fitness {r['fitness']:.2f}, "
                    f"rms {r['rmse_m'] * 100:.1f} cm, weakest {r['constraint']})"
                )
    return 1 if report["refused"] else 0
