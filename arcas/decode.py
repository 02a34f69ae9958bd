"""``arcas decode CAPTURE --out DIR``: one CSV per revolution of a Velodyne pcap/pcapng capture."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.lidar_ingest.assembler import Scan
from services.lidar_ingest.offline import capture_sources, decode_capture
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
    parser.add_argument("--source-ip", help="decode this sensor's packets only (default: every sensor apart)")
    parser.add_argument("--port", type=int, help="decode packets to this UDP port only")
    return parser


def _write(directory: Path, index: int, scan: Scan) -> str:
    p = scan.points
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
        directory / name,
        table,
        delimiter=",",
        header=CSV_HEADER,
        comments="",
        fmt=["%.4f", "%.4f", "%.4f", "%d", "%d", "%.2f", "%.7f", "%d"],
    )
    return name


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level="WARNING", format="%(levelname)s: %(message)s", stream=sys.stderr)
    if not args.capture.is_file():
        sys.stderr.write(f"arcas decode: {args.capture} does not exist\n")
        return 2
    try:
        found = capture_sources(args.capture)
    except ConfigError as exc:
        sys.stderr.write(f"arcas decode: {exc}\n")
        return 2
    chosen = [
        (ip, port)
        for ip, port, _ in found
        if (args.source_ip is None or ip == args.source_ip) and (args.port is None or port == args.port)
    ]
    if not chosen:
        listed = ", ".join(f"{ip}:{port} ({n} packets)" for ip, port, n in found) or "no data packets"
        sys.stderr.write(f"arcas decode: no sensor in {args.capture} matches; it holds {listed}\n")
        return 2
    warnings = []
    if len(chosen) > 1:  # two sensors mixed in one revolution would make nonsense of both
        text = f"{args.capture.name} holds {len(chosen)} sensors: each is decoded as its own stream"
        warnings.append(text)
        logging.warning("%s", text)
    rejections: Counter[str] = Counter()
    sources: list[dict[str, Any]] = []
    for ip, port in chosen:
        report: dict[str, object] = {}
        directory = args.out
        if directory is not None and len(chosen) > 1:
            directory = directory / f"{ip}_{port}"
        if directory is not None:
            directory.mkdir(parents=True, exist_ok=True)
        count = points = 0
        scans = decode_capture(
            args.capture,
            args.model,
            args.cut_azimuth,
            args.min_range,
            args.max_range,
            rejections,
            report,
            (ip, port),
        )
        for index, scan in enumerate(scans):
            count, points = count + 1, points + len(scan.points)
            if directory is None:
                continue
            name = _write(directory, index, scan)
            if not args.json:
                print(
                    f"{name}  points={len(scan.points):6d}  packets={scan.packets:4d}  "
                    f"coverage={scan.coverage * 100:5.1f}%  "
                    f"{'complete' if scan.complete else 'incomplete'}  {scan.return_mode}"
                )
        sources.append({"source": f"{ip}:{port}", **report, "revolutions": count, "points": points})
    for source in sources:
        warnings += [w for w in source.get("warnings", []) if w not in warnings]
    summary = {
        "model": sources[0]["model"],
        "revolutions": sum(s["revolutions"] for s in sources),
        "points": sum(s["points"] for s in sources),
        "warnings": warnings,
        "sources": sources,
        "not_decoded": dict(rejections),
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    others = ", ".join(f"{k}={v}" for k, v in sorted(rejections.items())) or "none"
    where = f"written to {args.out}" if args.out is not None else "decoded (--out writes them)"
    for s in sources:
        print(f"{s['source']}: {s['revolutions']} revolutions of {s['model']} {where}")
    print(f"not decoded: {others}")
    return 0
