"""``arcas decode CAPTURE --out DIR``: one CSV per revolution of a Velodyne pcap/pcapng capture."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from services.lidar_ingest.offline import decode_capture
from shared.errors import ConfigError

CSV_HEADER = "x,y,z,intensity,ring,azimuth_deg,time_s,return_type"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="arcas decode", description=__doc__)
    parser.add_argument("capture", type=Path, help="pcap or pcapng file of Velodyne UDP packets")
    parser.add_argument(
        "--model",
        default="auto",
        choices=["auto", "VLP-16", "VLP-32C", "HDL-32E"],
        help="laser table (default: from the packets' timing and product byte, warning when they disagree)",
    )
    parser.add_argument("--out", type=Path, help="directory for scan_0000.csv, ... (default: write none)")
    parser.add_argument(
        "--json", action="store_true", help='print {"model", "revolutions", "points", "warnings"} only'
    )
    parser.add_argument(
        "--cut-azimuth", type=float, default=0.0, help="rotor azimuth where revolutions start (deg)"
    )
    parser.add_argument("--min-range", type=float, default=0.3, help="metres")
    parser.add_argument(
        "--max-range", type=float, default=None, help="metres (default: the model's rated range)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level="WARNING", format="%(levelname)s: %(message)s", stream=sys.stderr)
    if not args.capture.is_file():
        sys.stderr.write(f"arcas decode: {args.capture} does not exist\n")
        return 2
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    rejections: Counter[str] = Counter()
    report: dict[str, object] = {}
    count = points = 0
    try:
        for scan in decode_capture(
            args.capture, args.model, args.cut_azimuth, args.min_range, args.max_range, rejections, report
        ):
            p = scan.points
            index, count, points = count, count + 1, points + len(p)
            if args.out is None:
                continue
            table = np.column_stack(
                [
                    p.xyz.astype(np.float64),
                    p.intensity,
                    p.ring,
                    p.azimuth / 100.0,
                    p.time_s - scan.start_s,
                    p.return_type,
                ]
            )
            name = f"scan_{index:04d}.csv"
            np.savetxt(
                args.out / name,
                table,
                delimiter=",",
                header=CSV_HEADER,
                comments="",
                fmt=["%.4f", "%.4f", "%.4f", "%d", "%d", "%.2f", "%.7f", "%d"],
            )
            if not args.json:
                print(
                    f"{name}  points={len(p):6d}  packets={scan.packets:4d}  "
                    f"coverage={scan.coverage * 100:5.1f}%  "
                    f"{'complete' if scan.complete else 'incomplete'}  {scan.return_mode}"
                )
    except ConfigError as exc:
        sys.stderr.write(f"arcas decode: {exc}\n")
        return 2
    if args.json:
        print(json.dumps({**report, "revolutions": count, "points": points, "not_decoded": dict(rejections)}))
        return 0
    others = ", ".join(f"{k}={v}" for k, v in sorted(rejections.items())) or "none"
    where = f"written to {args.out}" if args.out is not None else "decoded (--out writes them)"
    print(f"{count} revolutions of {report.get('model')} {where}; not decoded: {others}")
    return 0
