"""``arcas``: one command for every ARCAS process and tool; ``arcas --help`` is made from ``COMMANDS``."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

from services import SERVICE_NAMES
from shared import __version__

# name -> (module with main(argv), one line for the help)
COMMANDS: dict[str, tuple[str, str]] = {
    "up": ("arcas.launcher", "router + all services as processes, watched and restarted, with a live panel"),
    "router": ("arcas.router", "an embedded Zenoh router"),
    "status": ("arcas.status", "who is alive and healthy on a site, with counters"),
    "view": ("arcas.view", "the live panel of arcas up, from any machine on the router"),
    "headset": ("arcas.headset", "a reference headset client of the tcp_gateway"),
    "token": ("shared.headset_protocol.tokens", "headset tokens kept as salted hashes: new, revoke"),
    "certs": ("arcas.certs", "a site's certificate authority and the certificates it signs (TLS)"),
    "sim": ("arcas.sim", "a scene as real Velodyne packets (pcap, UDP, the bus) with ground truth"),
    "record": ("arcas.record", "every message on a site's keys, byte for byte, into an MCAP file"),
    "replay": ("arcas.replay", "a recording's messages back on the bus at their recorded pacing"),
    "decode": ("arcas.decode", "a Velodyne capture decoded into revolutions (CSV, MCAP, PCD, PLY, npy)"),
    "survey": ("arcas.site.survey_cli", "a sensor's height, roll and pitch from its own data (ground plane)"),
    "register": ("arcas.site.register_cli", "several sensors' poses in one site frame from their data (ICP)"),
    "detect_capture": ("arcas.detect_capture", "the detector over a Velodyne capture, a line per revolution"),
    "track": ("arcas.track", "the tracker offline on anyone's detections (KITTI or CSV files)"),
    "bench": ("arcas.bench", "benchmarks against a baseline measured in the same run"),
    "eval_detection": ("arcas.eval_detection", "detection quality on simulated scenes"),
    "eval_tracking": ("arcas.eval_tracking", "tracking quality (CLEAR MOT) on simulated scenes"),
    "eval_calibration": ("arcas.eval_calibration", "calibration and group-sync errors on seeded walks"),
    "eval_ttc": ("arcas.eval_ttc", "the paper's Table I in simulation"),
    "eval_kitti": ("arcas.eval_kitti", "KITTI 3D MOT scores of tracking results against labels"),
}


def usage() -> str:
    width = max(len(n) for n in [*COMMANDS, "<service>"]) + 2
    lines = [f"arcas {__version__}: the ARCAS processes and tools", "", "usage: arcas COMMAND [options]", ""]
    lines += [f"  {name.replace('_', '-'):<{width}}{text}" for name, (_, text) in COMMANDS.items()]
    lines += [
        f"  {'<service>':<{width}}one service: {', '.join(SERVICE_NAMES)}",
        "",
        "arcas COMMAND --help lists a command's options; arcas --version prints the version.",
    ]
    return "\n".join(lines)


# Packages of the optional extras (pyproject.toml), for a one-line answer when one is missing.
EXTRAS = {"matplotlib": "plot", "motmetrics": "eval", "velodyne_decoder": "bench"}

# Old names, still taken for one release with a warning.
RENAMED = {"detect": "detect_capture"}  # two letters from the detector service


def resolve(name: str) -> Callable[[Sequence[str]], int] | None:
    """The ``main(argv)`` of a command or service name (``lidar-ingest`` and ``lidar_ingest`` alike)."""
    name = name.replace("-", "_")
    if name in RENAMED:
        sys.stderr.write(
            f"arcas: '{name}' is now '{RENAMED[name].replace('_', '-')}'; the old name goes next release\n"
        )
        name = RENAMED[name]
    if name in COMMANDS:
        module = COMMANDS[name][0]
    elif name in SERVICE_NAMES:
        module = f"services.{name}.service"
    else:
        return None
    main: Callable[[Sequence[str]], int] = importlib.import_module(module).main
    return main


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        print(f"arcas {__version__}")
        return 0
    command = resolve(argv[0])
    if command is None:
        sys.stderr.write(f"arcas: unknown command {argv[0]!r}\n{usage()}\n")
        return 2
    try:
        return command(argv[1:])
    except ModuleNotFoundError as exc:
        extra = EXTRAS.get((exc.name or "").partition(".")[0])
        if extra is None:
            raise
        sys.stderr.write(f"arcas {argv[0]}: needs {exc.name}: pip install 'arcas[{extra}]'\n")
        return 2
