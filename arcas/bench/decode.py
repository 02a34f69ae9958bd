"""Decoder throughput: our pipeline (validate, assemble, decode per revolution) vs velodyne-decoder.

Both decode the same packets of a real capture in the same process, alternating rounds so machine noise
hits both alike. ``velodyne-decoder``'s ``StreamDecoder.decode(stamp, bytes)`` gets ``bytes`` (its fast
path). Reported: median packets/s of each over the rounds, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

from services.lidar_ingest.offline import data_packets
from services.lidar_ingest.pipeline import SensorPipeline
from shared.velodyne import MODELS, model_for_product

DEFAULT_CAPTURE = (
    Path(__file__).resolve().parents[2].parent / "shared/testdata/velodyne/vlp16_einride_strongest.pcap"
)


def _ours(packets: list[bytes], model_name: str, period_s: float, repeat: int) -> float:
    model = MODELS[model_name]
    started = time.perf_counter()
    for _ in range(repeat):
        pipeline = SensorPipeline("bench", model, lambda reason, detail: None)
        for i, payload in enumerate(packets):
            pipeline.feed(payload, i * period_s)
        pipeline.finish()
    return len(packets) * repeat / (time.perf_counter() - started)


def _baseline(packets: list[bytes], model_name: str, period_s: float, repeat: int) -> float:
    import velodyne_decoder as vd

    config = vd.Config(model=getattr(vd.Model, model_name.replace("-", "")), min_range=0.3)
    started = time.perf_counter()
    for _ in range(repeat):
        decoder = vd.StreamDecoder(config)
        for i, payload in enumerate(packets):
            decoder.decode(i * period_s, payload)
        decoder.finish()
    return len(packets) * repeat / (time.perf_counter() - started)


def run(capture: Path, rounds: int = 7, min_packets: int = 20_000) -> dict[str, object]:
    packets = data_packets(capture)
    if not packets:
        raise SystemExit(f"{capture} holds no Velodyne data packets")
    model = model_for_product(packets[0][-1])
    model_name = model.name if model else "VLP-16"
    period = MODELS[model_name].packet_period_s
    repeat = max(1, min_packets // len(packets))
    _ours(packets[:200], model_name, period, 1)  # JIT / cache load outside the timing
    ours, base = [], []
    for _ in range(rounds):
        ours.append(_ours(packets, model_name, period, repeat))
        base.append(_baseline(packets, model_name, period, repeat))
    ours_pps, base_pps = statistics.median(ours), statistics.median(base)
    return {
        "capture": str(capture),
        "model": model_name,
        "packets_per_round": len(packets) * repeat,
        "rounds": rounds,
        "packets_per_s": round(ours_pps),
        "baseline_packets_per_s": round(base_pps),
        "ratio": round(ours_pps / base_pps, 2),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench decode", description=__doc__)
    parser.add_argument(
        "--capture", type=Path, default=DEFAULT_CAPTURE, help="pcap/pcapng of Velodyne packets"
    )
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = run(args.capture, args.rounds)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"ours {result['packets_per_s']} packets/s, velodyne-decoder {result['baseline_packets_per_s']} "
            f"packets/s: {result['ratio']}x ({result['model']}, {result['rounds']} rounds)"
        )
    return 0
