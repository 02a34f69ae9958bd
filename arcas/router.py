"""``arcas router``: a real Zenoh router inside this process (the Rust core of the eclipse-zenoh wheel).

It reads the same JSON5 file as the ``eclipse/zenoh`` container, so local and Docker runs route alike,
and it holds a liveliness token and a status queryable like every service.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from arcas.paths import default_router_config
from shared.bus import BusSettings, StatusBoard, open_bus
from shared.bus.settings import secure
from shared.errors import ArcasError
from shared.service.runner import configure_logging
from shared.service.watchdog import Watchdog
from shared.topics import DEFAULT_SITE

log = logging.getLogger("arcas.router")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="arcas router",
        description="Run an embedded Zenoh router (no zenohd needed). Services connect to its endpoint.",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=default_router_config(),
        metavar="FILE.json5",
        help="Zenoh JSON5 router config (default: config/zenoh-router.json5, also used by docker-compose)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; replaces the config's endpoints)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        default=[],
        help="another router to link with, e.g. tcp/10.0.0.2:7447 (repeatable)",
    )
    parser.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="mutual TLS and access control (config/zenoh-router-secure.json5) with the certificates of "
        "`arcas certs init DIR`; endpoints are then tls/HOST:PORT",
    )
    parser.add_argument("--site", default=DEFAULT_SITE, help="site id for the router's own alive/status keys")
    parser.add_argument("--instance", default="0", help="instance id for the router's own alive/status keys")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return parser


def router_settings(args: argparse.Namespace) -> BusSettings:
    if args.secure is None:
        return BusSettings(
            site=args.site,
            mode="router",
            connect=args.connect,
            listen=args.listen or [],
            config_file=args.config,
        )
    config = args.config if args.config != default_router_config() else default_router_config(secure=True)
    return BusSettings(
        site=args.site,
        mode="router",
        connect=args.connect,
        listen=args.listen or [],
        config_file=config,
        **secure(args.secure, "router"),
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level, "router", args.instance)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        settings = router_settings(args)
        with open_bus(settings) as bus:
            board = StatusBoard("router", args.instance)
            board.set_state(listen=args.listen or "from config", config=str(args.config))
            bus.serve_status(board)
            bus.declare_alive("router", args.instance)
            log.info("router up (listen=%s, config=%s)", args.listen or "from config", args.config)
            watchdog = Watchdog(timeout_s=3.0)
            board.watch_with(watchdog.stalled)
            while not stop.wait(0.2):
                watchdog.tick()
            watchdog.close()
    except (ArcasError, ValueError) as exc:
        sys.stderr.write(f"arcas router: {exc}\n")
        return 1
    log.info("router stopped")
    return 0
