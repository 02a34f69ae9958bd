"""``arcas view``: the live panel of ``arcas up`` from any machine that reaches the site's router.

Services alive, LiDAR rate and background, tracks, each headset's calibration and (with
``--headset-log``, written by ``arcas sim --headsets``) what the simulated headsets show. Under
``docker compose up`` the ``view`` container runs it, one line per change.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from arcas.live_view import watch
from arcas.status import add_site_options, site_settings
from services import SERVICE_NAMES
from shared.bus import open_bus
from shared.errors import ArcasError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="arcas view", description=__doc__)
    add_site_options(parser)
    parser.add_argument(
        "--expect",
        nargs="+",
        default=list(SERVICE_NAMES),
        metavar="NAME",
        help="processes that should be alive (default: every service)",
    )
    parser.add_argument("--headset-log", type=Path, metavar="FILE.jsonl", help="what simulated headsets show")
    parser.add_argument(
        "--view",
        choices=["auto", "live", "lines"],
        default="auto",
        help="live: a panel redrawn in place; lines: one line per change (auto: live on a terminal)",
    )
    parser.add_argument("--duration", type=float, help="stop after this many seconds (default: Ctrl-C)")
    parser.add_argument(
        "--connect-timeout",
        type=float,
        default=10.0,
        help="seconds to reach the router (default: %(default)s)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    started = time.monotonic()
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()

    def say(text: str) -> None:
        print(f"[{time.monotonic() - started:6.1f}s] {text}", flush=True)

    live = args.view == "live" or (args.view == "auto" and sys.stdout.isatty())
    settings = site_settings(
        args,
        connect_timeout_ms=int(args.connect_timeout * 1000),
        exit_on_connect_failure=True,  # a clear error, not a silent wait for a router that is not there
    )
    try:
        with open_bus(settings) as bus:
            watch(bus, args.site, args.expect, args.headset_log, live, stop, say, started)
    except ArcasError as exc:
        sys.stderr.write(f"arcas view: {exc}\n")
        return 1
    return 0
