"""Simulator speed: seconds of a 10 Hz VLP-16 synthesised per second of one core.

The whole path runs: agent motion, ray casting of every firing, noise, packet encoding (no sink, so
disk speed does not count). Baseline: real time itself (factor 1.0 = just keeps up).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence

from simulator.lidar import SimulatedLidar
from simulator.motion import trial
from simulator.scene import load_scene


def run(scene_name: str = "busy", seconds: float = 5.0, rounds: int = 3) -> dict[str, object]:
    scene = load_scene(scene_name)
    spec = scene.sensors[0].model_copy(update={"rpm": 600.0, "model": "VLP-16"})
    lidar = SimulatedLidar(scene, spec, trial(scene, 1), seed=1)
    lidar.packets(0.0, 8)  # compile / load the kernel outside the timing
    factors = []
    for r in range(rounds):
        started = time.perf_counter()
        packets = sum(len(c.payloads) for c in lidar.stream(r * seconds, seconds))
        factors.append(seconds / (time.perf_counter() - started))
    return {
        "scene": scene_name,
        "model": "VLP-16",
        "rpm": 600,
        "simulated_s_per_round": seconds,
        "packets_per_round": packets,
        "rounds": rounds,
        "realtime_factor": round(statistics.median(factors), 2),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench sim", description=__doc__)
    parser.add_argument("--scene", default="busy")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = run(args.scene, args.seconds)
    print(json.dumps(result) if args.json else f"{result['realtime_factor']}x real time ({result['scene']})")
    return 0
