"""``arcas survey CAPTURE|udp://HOST:PORT --model M [--seconds 10] [--out site.yaml]``: a sensor's pose from
its own data (arcas.site.survey), printed, and written into a site file's sensor (height, roll, pitch;
yaw only with ``--heading-deg``; x and y left as they are)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from shared.errors import ConfigError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="arcas survey", description=__doc__)
    parser.add_argument("source", help="a capture (pcap, pcapng) or udp://HOST:PORT of a live sensor")
    parser.add_argument("--model", default="auto", choices=["auto", "VLP-16", "VLP-32C", "HDL-32E"])
    parser.add_argument(
        "--seconds", type=float, default=10.0, help="how much of the data to use (default 10)"
    )
    parser.add_argument("--heading-deg", type=float, help="the sensor's yaw in the site frame, if known")
    parser.add_argument("--out", type=Path, help="the site file to write the pose into")
    parser.add_argument("--sensor", default="vlp16", help="the sensor's id in the site file (default vlp16)")
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from arcas.site.survey import clouds_of, learn_static, survey

    try:
        source = args.source
        if not source.startswith("udp://") and not Path(source.removeprefix("pcap://")).is_file():
            raise ConfigError(f"{source}: no such capture file (or give udp://HOST:PORT)")
        clouds = clouds_of(source, args.model, args.seconds)
        if not clouds:
            raise ConfigError(f"{source}: no revolution of a known Velodyne model in it")
        result = survey(learn_static(clouds), heading_deg=args.heading_deg)
        if args.out is not None and not result.refused:
            from arcas.site.sitefile import update_pose

            fields = {"z_m": result.height_m, "roll_deg": result.roll_deg, "pitch_deg": result.pitch_deg}
            if args.heading_deg is not None:
                fields["yaw_deg"] = args.heading_deg
            update_pose(
                args.out, args.sensor, {k: float(v) for k, v in fields.items() if v is not None}, args.model
            )
    except ConfigError as exc:
        sys.stderr.write(f"arcas survey: {exc}\n")
        return 2
    out = result.as_json()
    if args.json:
        print(json.dumps(out))
    elif result.refused or result.height_m is None or result.residual_m is None:
        print(f"refused: {result.reason}")
    else:
        print(
            f"height {result.height_m:.3f} m, roll {result.roll_deg:.2f}°, pitch {result.pitch_deg:.2f}° "
            f"(ground: {result.ground_inliers} points, {result.ground_share:.0%} of the static returns, "
            f"rms {result.residual_m * 100:.1f} cm; {result.revolutions} revolutions)"
        )
    for warning in result.warnings:
        sys.stderr.write(f"arcas survey: {warning}\n")
    if args.out is not None and not result.refused:
        sys.stderr.write(f"arcas survey: sensor {args.sensor} written into {args.out}\n")
    return 1 if result.refused else 0
