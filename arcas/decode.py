"""``arcas decode CAPTURE --out DIR``: one file per revolution of a Velodyne pcap/pcapng capture.

``--format csv`` (default), ``pcd``, ``ply`` or ``npy`` write ``scan_0000.<ext>``, … into DIR;
``--format mcap`` writes one ``foxglove.PointCloud`` per revolution (frame ``lidar/<sensor>``) with
foxglove-sdk's MCAP writer: into ``--out FILE.mcap`` as one file, or with ``--out DIR`` one file per
revolution like the others.
"""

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

from arcas.pointfiles import WRITERS
from services.lidar_ingest.assembler import Scan
from services.lidar_ingest.offline import capture_sources, decode_capture
from services.lidar_ingest.pipeline import scan_points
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
    parser.add_argument(
        "--out", type=Path, help="directory for scan_0000.<ext>, ... or FILE.mcap (default: write none)"
    )
    parser.add_argument(
        "--format",
        choices=["csv", "pcd", "ply", "npy", "mcap"],
        default="csv",
        help="csv (text), pcd / ply (binary, for PCL, Open3D, CloudCompare), npy (every field), mcap "
        "(foxglove.PointCloud per revolution, for the Foxglove app)",
    )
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


class McapClouds:
    """Revolutions as ``foxglove.PointCloud`` messages in an MCAP file (foxglove-sdk's writer)."""

    def __init__(self, path: Path, sensor: str) -> None:
        import foxglove
        from foxglove.channels import PointCloudChannel

        self.context = foxglove.Context()
        self.writer = foxglove.open_mcap(path, allow_overwrite=True, context=self.context)
        self.channel = PointCloudChannel(f"/arcas/{sensor}/cloud", context=self.context)
        self.frame = f"lidar/{sensor}"

    def add(self, scan: Scan) -> None:
        from services.foxglove.core import points_message

        points = scan_points(scan)
        self.channel.log(
            points_message(points, self.frame, scan.start_s, len(points)), log_time=int(scan.start_s * 1e9)
        )

    def close(self) -> None:
        self.writer.close()


def _write_file(directory: Path, index: int, scan: Scan, fmt: str) -> str:
    name = f"scan_{index:04d}.{fmt}"
    if fmt == "csv":
        _write(directory, index, scan)
    elif fmt == "mcap":
        clouds = McapClouds(directory / name, "capture")
        clouds.add(scan)
        clouds.close()
    else:
        WRITERS[fmt](directory / name, scan_points(scan))
    return name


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
    one_mcap = args.format == "mcap" and args.out is not None and args.out.suffix == ".mcap"
    for ip, port in chosen:
        report: dict[str, object] = {}
        directory = args.out
        clouds = None
        if one_mcap:  # every revolution into one file (one file per sensor when there are several)
            target = args.out if len(chosen) == 1 else args.out.with_name(f"{args.out.stem}_{ip}_{port}.mcap")
            target.parent.mkdir(parents=True, exist_ok=True)
            clouds, directory = McapClouds(target, "capture"), None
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
            if clouds is not None:
                clouds.add(scan)
            if directory is None:
                continue
            name = _write_file(directory, index, scan, args.format)
            if not args.json:
                print(
                    f"{name}  points={len(scan.points):6d}  packets={scan.packets:4d}  "
                    f"coverage={scan.coverage * 100:5.1f}%  "
                    f"{'complete' if scan.complete else 'incomplete'}  {scan.return_mode}"
                )
        if clouds is not None:
            clouds.close()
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
