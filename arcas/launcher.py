"""``arcas up``: the embedded router and every service as separate processes on this machine.

Shows which services are alive (from their liveliness tokens), restarts one that dies, and stops
everything on Ctrl-C or SIGTERM. The same wiring as docker-compose.yml, without Docker.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

from arcas.paths import default_router_config
from arcas.supervisor import Child, Supervisor
from services import SERVICE_NAMES
from shared.bus import BusSettings, open_bus
from shared.topics import DEFAULT_SITE, Topics, parse_alive_key

log = logging.getLogger("arcas.up")

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_LIDAR = "sim://ped_scooter"
SIM_UDP_PORT = 2368


def lidar_wiring(lidar: str) -> tuple[dict[str, str], list[str] | None]:
    """The lidar_ingest environment for ``--lidar``, and the simulator's command when it is simulated."""
    kind, _, rest = lidar.partition("://")
    if kind == "sim":
        source = f"udp://127.0.0.1:{SIM_UDP_PORT}"
        simulator = [
            sys.executable,
            "-m",
            "arcas",
            "sim",
            rest or "ped_scooter",
            "--udp",
            f"127.0.0.1:{SIM_UDP_PORT}",
            "--loop",
            "--duration",
            "20",
        ]
        sensor: dict[str, object] = {"id": "vlp16", "source": source}
    elif kind == "udp":
        sensor, simulator = {"id": "vlp16", "source": lidar}, None
    elif kind == "pcap":
        sensor, simulator = {"id": "vlp16", "model": "auto", "source": lidar, "loop": True}, None
    else:
        raise SystemExit(f"arcas up: --lidar {lidar!r} must be sim://SCENE, udp://HOST:PORT or pcap://FILE")
    return {"ARCAS_LIDAR_INGEST__SENSORS": json.dumps([sensor])}, simulator


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="arcas up",
        description=(
            "Start the Zenoh router and all six ARCAS services as separate processes, show their liveliness, "
            "restart any that dies, and stop them all on Ctrl-C."
        ),
    )
    parser.add_argument("--site", default=DEFAULT_SITE, help="site id used in every key (default: demo)")
    parser.add_argument(
        "--listen",
        default=DEFAULT_LISTEN,
        metavar="ENDPOINT",
        help="endpoint the embedded router listens on and services connect to (default: %(default)s)",
    )
    parser.add_argument(
        "--router-config",
        type=Path,
        default=default_router_config(),
        metavar="FILE.json5",
        help="Zenoh JSON5 config of the embedded router (default: config/zenoh-router.json5)",
    )
    parser.add_argument(
        "--no-router",
        action="store_true",
        help="do not start a router; services connect to --listen, where one must already run",
    )
    parser.add_argument(
        "--services",
        nargs="+",
        choices=SERVICE_NAMES,
        default=list(SERVICE_NAMES),
        metavar="NAME",
        help=f"services to start (default: all of {', '.join(SERVICE_NAMES)})",
    )
    parser.add_argument(
        "--service-config",
        type=Path,
        metavar="FILE.yaml",
        help="YAML settings passed to every service as --config (each reads its own fields)",
    )
    parser.add_argument(
        "--log-level",
        default="WARNING",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="log level of the children (default: %(default)s)",
    )
    parser.add_argument(
        "--lidar",
        default=DEFAULT_LIDAR,
        metavar="SOURCE",
        help=(
            "LiDAR input: sim://SCENE (the simulator sends UDP into lidar_ingest as a sensor would; "
            "default %(default)s), udp://HOST:PORT (a real sensor) or pcap://FILE (a capture, looped)"
        ),
    )
    return parser


def child_commands(args: argparse.Namespace) -> list[tuple[str, list[str], dict[str, str]]]:
    commands: list[tuple[str, list[str], dict[str, str]]] = []
    ingest_env, simulator = lidar_wiring(args.lidar)
    if not args.no_router:
        router = [
            sys.executable,
            "-m",
            "arcas",
            "router",
            "--listen",
            args.listen,
            "--site",
            args.site,
            "--log-level",
            args.log_level,
        ]
        if args.router_config is not None:
            router += ["--config", str(args.router_config)]
        commands.append(("router", router, {}))
    for name in args.services:
        argv = [
            sys.executable,
            "-m",
            f"services.{name}",
            "--bus.site",
            args.site,
            "--bus.connect",
            args.listen,
            "--instance",
            "0",
            "--log_level",
            args.log_level,
        ]
        if args.service_config is not None:
            argv += ["--config", str(args.service_config)]
        commands.append((name, argv, ingest_env if name == "lidar_ingest" else {}))
    if simulator is not None and "lidar_ingest" in args.services:
        commands.append(("simulator", simulator, {}))
    return commands


def _tcp_host_port(endpoint: str) -> tuple[str, int] | None:
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        return None
    return host.strip("[]") or "127.0.0.1", int(port)


def wait_for_port(endpoint: str, timeout_s: float) -> bool:
    target = _tcp_host_port(endpoint)
    if target is None:
        return True
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(target, timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class AliveView:
    """The set of alive (service, instance) pairs, fed by a liveliness subscriber with history."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.alive: set[tuple[str, str]] = set()
        self.changes: list[tuple[str, str, bool]] = []

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            _, service, instance = parse_alive_key(str(sample.key_expr))
        except ValueError:
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            (self.alive.add if up else self.alive.discard)((service, instance))
            self.changes.append((service, instance, up))

    def take_changes(self) -> tuple[set[tuple[str, str]], list[tuple[str, str, bool]]]:
        with self._lock:
            changes, self.changes = self.changes, []
            return set(self.alive), changes


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level="INFO", format="%(message)s", stream=sys.stdout)
    started = time.monotonic()

    def say(text: str) -> None:
        print(f"[{time.monotonic() - started:6.1f}s] {text}", flush=True)

    def on_event(event: str, child: Child) -> None:
        if event == "died":
            say(f"{child.name} exited with {child.exit_codes[-1]}; restarting in {child.backoff_s:.1f}s")
        elif event == "started" and child.restarts:
            say(f"{child.name} restarted (restart #{child.restarts})")

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    supervisor = Supervisor(on_event=on_event)
    commands = child_commands(args)
    for name, command, env in commands:
        supervisor.add(name, command, env)
    expected = {
        (name, "0") for name, _, _ in commands if name != "simulator"
    }  # the simulator is not on the bus

    say(f"starting {', '.join(n for n, _, _ in commands)} on {args.listen} (site {args.site}); Ctrl-C stops")
    try:
        if not args.no_router:
            supervisor.start(supervisor.children[0])
            if not wait_for_port(args.listen, 10.0):
                say(f"router is not listening on {args.listen} after 10 s")
        for child in supervisor.children:
            if child.process is None:
                supervisor.start(child)
        view = AliveView()
        bus_settings = BusSettings(site=args.site, connect=[args.listen])
        with open_bus(bus_settings) as bus:
            watcher = bus.session.liveliness().declare_subscriber(
                Topics(args.site).alive("*", "*"), view.on_sample, history=True
            )
            all_up_reported = False
            while not stop.wait(0.25):
                supervisor.poll()
                alive, changes = view.take_changes()
                for service, instance, up in changes:
                    say(f"{'alive' if up else 'gone '}  {service}/{instance}")
                if expected <= alive and not all_up_reported:
                    say(f"all {len(expected)} processes alive — `arcas status` shows their counters")
                    all_up_reported = True
                elif not expected <= alive:
                    all_up_reported = False
            watcher.undeclare()
    finally:
        say("stopping")
        supervisor.stop_all()
        say("stopped")
    return 0
