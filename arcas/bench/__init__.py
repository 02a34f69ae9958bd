"""``arcas bench NAME``: benchmarks of the real code paths, each against a baseline measured in the same run.

arcas bench decode --capture FILE [--json]     decoder packets/s vs velodyne-decoder StreamDecoder
arcas bench ingest --rate 1508 --duration 60   UDP -> lidar_ingest process -> bus: loss and latency
arcas bench sim [--scene busy]                 simulator speed as a factor of real time, one core
arcas bench detector                           detector ms per revolution vs clustering all non-ground points
arcas bench tracker                            tracker ms per update, 50 tracks x 50 detections
arcas bench gateway --clients 100 --duration 60   headset gateway: bus -> hazards on 100 sockets vs a relay
arcas bench e2e --rate 10 --duration 30          last packet of a revolution -> hazards at a headset, by stage
arcas bench capacity --sensors 8 --duration 60   N LiDARs, a detector each, 20 headsets: drops, e2e, CPU
arcas bench hazards --headsets 20 --targets 40   the hazards update with the site's paths vs without
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

BENCHES = {
    "decode": "arcas.bench.decode",
    "ingest": "arcas.bench.ingest",
    "sim": "arcas.bench.sim",
    "detector": "arcas.bench.detector",
    "tracker": "arcas.bench.tracker",
    "gateway": "arcas.bench.gateway",
    "e2e": "arcas.bench.e2e",
    "capacity": "arcas.bench.capacity",
    "hazards": "arcas.bench.hazards",
}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in BENCHES:
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    bench_main = importlib.import_module(BENCHES[argv[0]]).main
    return int(bench_main(argv[1:]))
