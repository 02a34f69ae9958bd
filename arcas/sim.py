"""``arcas sim SCENE``: a scene as real Velodyne packets (pcap or live UDP) plus ground truth.

    arcas sim ped_scooter --seed 1 --duration 20 --out cap.pcap --truth truth.csv
    arcas sim busy --udp 127.0.0.1:2368 --loop        # a live sensor at real time, for lidar_ingest

SCENE is a shipped scene (ped_scooter, ped_vehicle, busy) or a path to a YAML file.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from shared.errors import ConfigError
from simulator.outputs import PcapWriter, UdpSender
from simulator.run import Sink, simulate
from simulator.scene import load_scene, shipped_scenes
from simulator.truth import TruthWriter


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="arcas sim", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("scene", help=f"shipped scene ({', '.join(shipped_scenes())}) or a YAML file")
    parser.add_argument(
        "--seed", type=int, default=1, help="trial seed: speeds drawn per seed (deterministic)"
    )
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of scenario")
    parser.add_argument("--out", type=Path, help="write a pcap of the sensor's packets")
    parser.add_argument(
        "--truth", type=Path, help="write ground truth CSV (and <name>_pairs.csv with TTC/EIP)"
    )
    parser.add_argument("--udp", metavar="HOST:PORT", help="send packets over UDP at real time")
    parser.add_argument(
        "--loop", action="store_true", help="with --udp: play the scene again, next seed, forever"
    )
    parser.add_argument("--sensor", help="sensor id, for a scene with several (default: the first)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scene = load_scene(args.scene)
    except ConfigError as exc:
        sys.stderr.write(f"arcas sim: {exc}\n")
        return 2
    if not (args.out or args.udp or args.truth):
        sys.stderr.write("arcas sim: give --out, --udp or --truth\n")
        return 2
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    seed = args.seed
    try:
        while True:
            sinks: list[Sink] = []
            pcap = PcapWriter(args.out) if args.out else None
            udp = None
            if args.udp:
                host, _, port = args.udp.rpartition(":")
                udp = UdpSender(host or "127.0.0.1", int(port))
            sinks = [s for s in (pcap, udp) if s is not None]
            truth = TruthWriter(args.truth) if args.truth else None
            # a live run starts now; a file run starts at the same instant for a given seed
            start = time.time() + 0.2 if udp else 1_700_000_000.0
            summary = simulate(scene, seed, args.duration, start, sinks, truth, args.sensor)
            for sink in (pcap, udp, truth):
                if sink is not None:
                    sink.close()
            conflicts = (
                ", ".join(f"{a}/{b} min TTC {t:.2f} s" for (a, b), t in summary.min_ttc_s.items()) or "none"
            )
            print(
                f"{scene.name} seed {seed}: {summary.packets} packets, {summary.revolutions} revolutions; "
                f"visible points {summary.visible_points}; conflicts: {conflicts}",
                flush=True,
            )
            if not (args.loop and udp):
                return 0
            seed += 1
    except KeyboardInterrupt:
        return 0
