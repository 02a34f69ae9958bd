"""``arcas sim SCENE``: a scene as real Velodyne packets (pcap, live UDP, or the bus) plus ground truth.

    arcas sim ped_scooter --seed 1 --duration 20 --out cap.pcap --truth truth.csv
    arcas sim busy --udp 127.0.0.1:2368 --loop          # a live sensor at real time, for lidar_ingest
    arcas sim busy --bus tcp/127.0.0.1:7447 --loop      # packets and clouds straight onto the bus

SCENE is a shipped scene (ped_scooter, ped_vehicle, busy) or a path to a YAML file.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

from arcas.progress import bar
from shared.bus import Bus, BusSettings, open_bus
from shared.errors import ConfigError
from simulator.bus_sink import BusSink
from simulator.headsets import SimulatedHeadsets
from simulator.motion import trial
from simulator.outputs import Pacer, PcapWriter, UdpSender
from simulator.run import Sink, simulate
from simulator.scene import Scene, SensorSpec, load_scene, shipped_scenes
from simulator.truth import TruthWriter

FILE_EPOCH_S = 1_700_000_000.0  # file output starts at one fixed instant, so a seed gives the same bytes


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
        "--bus", metavar="ENDPOINT", help="publish packets and clouds to this Zenoh router, real time"
    )
    parser.add_argument("--site", default="demo", help="site id of the --bus keys")
    parser.add_argument(
        "--loop", action="store_true", help="live output: play again with the next seed, forever"
    )
    parser.add_argument("--sensor", help="sensor id, for a scene with several (default: the first)")
    parser.add_argument(
        "--epoch",
        type=float,
        metavar="UNIX_S",
        help="live: trial k starts at UNIX_S + k × (duration + 1 s), so several processes (one per sensor "
        "of a scene) play the same world at the same time",
    )
    parser.add_argument(
        "--headsets",
        metavar="HOST:PORT",
        help="live output: agents that wear a headset connect to this tcp_gateway as reference headsets",
    )
    parser.add_argument(
        "--headset-token",
        default=os.environ.get("ARCAS_HEADSET_TOKEN", ""),
        help="the token the gateway has for them (default: $ARCAS_HEADSET_TOKEN, which keeps it out of ps)",
    )
    parser.add_argument("--headset-log", type=Path, help="append what each headset would show (JSON lines)")
    parser.add_argument(
        "--headset-ca", type=Path, help="the headsets connect over TLS, checked against this CA"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scene = load_scene(args.scene)
    except ConfigError as exc:
        sys.stderr.write(f"arcas sim: {exc}\n")
        return 2
    if not (args.out or args.udp or args.truth or args.bus):
        sys.stderr.write("arcas sim: give --out, --udp, --bus or --truth\n")
        return 2
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        with ExitStack() as stack:
            bus = (
                stack.enter_context(open_bus(BusSettings(site=args.site, connect=[args.bus])))
                if args.bus
                else None
            )
            return _run(args, scene, bus)
    except KeyboardInterrupt:
        return 0


def _run(args: argparse.Namespace, scene: Scene, bus: Bus | None) -> int:
    spec = next((s for s in scene.sensors if s.id == args.sensor), None) if args.sensor else scene.sensors[0]
    if spec is None:
        sys.stderr.write(f"arcas sim: scene {scene.name} has no sensor {args.sensor!r}\n")
        return 2
    live = bool(args.udp or bus)
    seed = args.seed
    headsets = None
    if args.headsets and live:
        headsets = SimulatedHeadsets(
            scene, args.headsets, args.headset_token, args.headset_log, ca_file=args.headset_ca
        )
        headsets.start()
    try:
        return _play(args, scene, bus, spec, live, seed, headsets)
    finally:
        if headsets is not None:
            headsets.stop()


def _play(
    args: argparse.Namespace,
    scene: Scene,
    bus: Bus | None,
    spec: SensorSpec,
    live: bool,
    seed: int,
    headsets: SimulatedHeadsets | None,
) -> int:
    k = 0  # the trial
    while True:
        host, _, port = (args.udp or "").rpartition(":")
        outputs: list[Sink | TruthWriter | None] = [
            PcapWriter(args.out) if args.out else None,
            UdpSender(host or "127.0.0.1", int(port)) if args.udp else None,
            Pacer() if bus is not None and not args.udp else None,  # the bus gets packets at their time
            BusSink(bus, spec) if bus is not None else None,
        ]
        sinks: list[Sink] = [s for s in outputs if s is not None]  # type: ignore[misc]
        truth = TruthWriter(args.truth) if args.truth else None
        start = time.time() + 0.2 if live else FILE_EPOCH_S
        if live and args.epoch is not None:
            start = args.epoch + k * (args.duration + 1.0)
        if headsets is not None:
            headsets.set_trial(trial(scene, seed), start, seed)
        with bar(round(args.duration), "simulated s", json_output=False, enabled=not live) as progress:
            summary = simulate(scene, seed, args.duration, start, sinks, truth, spec.id, tick=progress.update)
        for sink in [*sinks, truth]:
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
        if not (args.loop and live):
            return 0
        seed += 1
        k += 1
