"""``arcas``: one command for every ARCAS process and tool.

arcas up                     router + all services, with liveliness and restarts
arcas router                 an embedded Zenoh router
arcas status [--json]        who is alive on a site, with counters
arcas view                   the live panel of arcas up, from any machine on the router
arcas headset [options]      a reference headset client of the tcp_gateway
arcas eval-calibration       calibration and group-sync errors on seeded walks
arcas detect CAPTURE         the detector over a Velodyne pcap, a line per revolution
arcas <service> [settings]   one service (lidar_ingest, detector, tracker, calibration,
                             multi_headset_sync, tcp_gateway); `arcas <service> --help` lists settings
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

from services import SERVICE_NAMES

COMMANDS: dict[str, str] = {
    "up": "arcas.launcher",
    "router": "arcas.router",
    "status": "arcas.status",
    "view": "arcas.view",
    "decode": "arcas.decode",
    "detect": "arcas.detect_capture",
    "bench": "arcas.bench",
    "sim": "arcas.sim",
    "eval_calibration": "arcas.eval_calibration",
    "eval_detection": "arcas.eval_detection",
    "eval_tracking": "arcas.eval_tracking",
    "eval_ttc": "arcas.eval_ttc",
    "headset": "arcas.headset",
}


def resolve(name: str) -> Callable[[Sequence[str]], int] | None:
    """The ``main(argv)`` of a command or service name (``lidar-ingest`` and ``lidar_ingest`` alike)."""
    name = name.replace("-", "_")
    if name in COMMANDS:
        module = COMMANDS[name]
    elif name in SERVICE_NAMES:
        module = f"services.{name}.service"
    else:
        return None
    main: Callable[[Sequence[str]], int] = importlib.import_module(module).main
    return main


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    command = resolve(argv[0])
    if command is None:
        sys.stderr.write(f"arcas: unknown command {argv[0]!r}\n{__doc__}\n")
        return 2
    return command(argv[1:])
