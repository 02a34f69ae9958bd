"""``arcas up``: the embedded router and every service as separate processes on this machine.

Shows which services are alive (from their liveliness tokens), restarts one that dies, and stops
everything on Ctrl-C or SIGTERM. The same wiring as docker-compose.yml, without Docker.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import secrets
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import psutil

from arcas.live_view import watch
from arcas.loopback import free_port
from arcas.paths import default_router_config
from arcas.supervisor import Child, Supervisor
from services import SERVICE_NAMES
from shared.bus import BusSettings, open_bus
from shared.bus.settings import secure
from shared.errors import ArcasError
from shared.topics import DEFAULT_SITE

log = logging.getLogger("arcas.up")

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_LIDAR = "sim://ped_scooter"


GATEWAY_PORT = 7800
FOXGLOVE_PORT = 8765
WEB_PORT = 8080
WATCHDOG_S = 3.0


def default_state_dir(site: str) -> Path:
    base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return base / "arcas" / site


def lidar_wiring(lidar: str) -> tuple[dict[str, str], list[str] | None]:
    """The lidar_ingest environment for ``--lidar``, and the simulator's command when it is simulated."""
    kind, _, rest = lidar.partition("://")
    if kind == "sim":
        sim_port = free_port(socket.SOCK_DGRAM)
        source = f"udp://127.0.0.1:{sim_port}"
        simulator = [
            sys.executable,
            "-m",
            "arcas",
            "sim",
            rest or "ped_scooter",
            "--udp",
            f"127.0.0.1:{sim_port}",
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
            "Start the Zenoh router and every ARCAS service as its own process, show their liveliness, "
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
        "--zenoh-config",
        type=Path,
        metavar="FILE.json5",
        help="Zenoh JSON5 config for every service's session and the launcher's own (TLS, credentials)",
    )
    parser.add_argument(
        "--watchdog",
        type=float,
        default=WATCHDOG_S,
        metavar="SECONDS",
        help="restart a service whose loops stopped making progress this long (0: off; default %(default)s)",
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
        "--log-format",
        choices=["text", "json"],
        default="text",
        help="the services' log lines (json: for shippers)",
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
    parser.add_argument(
        "--gateway-port",
        type=int,
        default=GATEWAY_PORT,
        help="headset TCP port of tcp_gateway (default: %(default)s)",
    )
    parser.add_argument(
        "--foxglove-port",
        type=int,
        default=FOXGLOVE_PORT,
        help="port of the Foxglove WebSocket server on loopback (default: %(default)s)",
    )
    parser.add_argument(
        "--site-file",
        type=Path,
        metavar="SITE.yaml",
        help="the site: its id, its sensors (model, source, pose: arcas survey / arcas register write "
        "them) and the gateway's settings; a sensor's source sim://SCENE is that sensor of a simulated "
        "scene (replaces --lidar)",
    )
    parser.add_argument(
        "--web-port",
        type=int,
        default=WEB_PORT,
        help="port of the web view on loopback (default: %(default)s; open http://127.0.0.1:PORT/)",
    )
    parser.add_argument(
        "--no-web",
        action="store_true",
        help="do not start the web service (the site and each wearer's view in a browser)",
    )
    parser.add_argument(
        "--record",
        type=Path,
        metavar="FILE.mcap",
        help="record the whole bus into FILE.mcap while it runs (arcas record; a recorder restarted after "
        "a crash writes FILE-1.mcap, …)",
    )
    parser.add_argument(
        "--no-foxglove",
        action="store_true",
        help="do not start the foxglove service (the live view for the Foxglove app)",
    )
    parser.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="run the bus with mutual TLS and access control: the router and every service with its "
        "certificate from DIR (arcas certs init DIR); the router then listens on tls/ (default "
        "tls/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--gateway-tls",
        type=Path,
        metavar="DIR",
        help="serve headsets over TLS on every interface with DIR's gateway.pem/.key (arcas certs init DIR); "
        "without it the gateway speaks plain TCP on loopback only",
    )
    parser.add_argument(
        "--metrics",
        type=int,
        nargs="?",
        const=9100,
        metavar="PORT",
        help="every service serves Prometheus /metrics on loopback, on consecutive ports from PORT "
        "(default 9100), printed at start",
    )
    parser.add_argument(
        "--detector-per-sensor",
        action="store_true",
        help="one detector process for each sensor (instances 0, 1, … in the sensors' order), each taking "
        "that sensor's clouds only: the way to spread detection over the cores (arcas bench capacity)",
    )
    parser.add_argument(
        "--no-headsets",
        action="store_true",
        help="with sim://: do not connect the scene's simulated headsets to the gateway",
    )
    parser.add_argument(
        "--state-dir",
        type=Path,
        metavar="DIR",
        help="calibrations, the headset log and (with the live view) the services' log "
        "(default: $XDG_STATE_HOME/arcas/<site>, else ~/.local/state/arcas/<site>)",
    )
    parser.add_argument(
        "--view",
        choices=["auto", "live", "lines"],
        default="auto",
        help="live: a status panel redrawn in place; lines: one line per change (auto: live on a terminal)",
    )
    return parser


def headset_wiring(
    args: argparse.Namespace, simulator: list[str] | None, state_dir: Path
) -> tuple[dict[str, str], list[str] | None, dict[str, str]]:
    """The gateway's tokens, the simulator's headset options and its environment (the token, never argv:
    a token may start with '-', and the command line is visible to every user in ps)."""
    if simulator is None or args.no_headsets:
        return {}, simulator, {}
    from simulator.scene import load_scene

    scene = load_scene(args.lidar.partition("://")[2] or "ped_scooter")
    wearers = [a.id for a in scene.agents if a.wears_headset]
    if not wearers:
        return {}, simulator, {}
    token = secrets.token_urlsafe(16)  # one per run: the demo's headsets know it, nobody else does
    tokens = {"ARCAS_TCP_GATEWAY__TOKENS": json.dumps(dict.fromkeys(wearers, token))}
    options = ["--headsets", f"127.0.0.1:{args.gateway_port}"]
    if args.gateway_tls is not None:
        options += ["--headset-ca", str(args.gateway_tls / "ca.pem")]
    command = [*simulator, *options, "--headset-log", str(state_dir / "headsets.jsonl")]
    return tokens, command, {"ARCAS_HEADSET_TOKEN": token}


def observer_wiring(
    args: argparse.Namespace, gateway_env: dict[str, str]
) -> tuple[dict[str, str], dict[str, str]]:
    """The web view watches wearers at the gateway as the observer ``web``: its token (one per run)
    beside the headsets' and in the web service's environment, and the gateway told ``web`` only observes.
    Returns the gateway's environment and the web service's."""
    if "web" not in args.services or "tcp_gateway" not in args.services:
        return gateway_env, {}
    token = secrets.token_urlsafe(16)
    key = "ARCAS_TCP_GATEWAY__TOKENS"  # the demo's headsets', else any the caller's environment gives
    try:
        given = json.loads(gateway_env.get(key) or os.environ.get(key) or "{}")
    except ValueError as exc:
        raise SystemExit(f"arcas up: {key} is not a JSON map of headset id to token: {exc}") from None
    tokens = {**given, "web": token}
    gateway = {
        **gateway_env,
        "ARCAS_TCP_GATEWAY__TOKENS": json.dumps(tokens),
        "ARCAS_TCP_GATEWAY__OBSERVERS": json.dumps(["web"]),
    }
    web = {"ARCAS_WEB__GATEWAY": f"127.0.0.1:{args.gateway_port}", "ARCAS_WEB__GATEWAY_TOKEN": token}
    if args.gateway_tls is not None:
        web["ARCAS_WEB__GATEWAY_CA"] = str(args.gateway_tls / "ca.pem")
    return gateway, web


def gateway_tls(args: argparse.Namespace) -> dict[str, str]:
    """TLS with the site's gateway certificate, else plain TCP bound to loopback (the demo): a token
    never crosses a network in clear."""
    if args.gateway_tls is None:
        return {"ARCAS_TCP_GATEWAY__ALLOW_PLAINTEXT": "true", "ARCAS_TCP_GATEWAY__HOST": "127.0.0.1"}
    return {
        "ARCAS_TCP_GATEWAY__TLS_CERT": str(args.gateway_tls / "gateway.pem"),
        "ARCAS_TCP_GATEWAY__TLS_KEY": str(args.gateway_tls / "gateway.key"),
    }


def site_wiring(
    path: Path,
) -> tuple[dict[str, str], list[list[str]], dict[str, str], str | None]:
    """From a site file: lidar_ingest's sensors (with their poses), one simulator command per sim://
    sensor (all playing one world: the same trials from the same epoch), the gateway's settings, and the
    scene simulated, if any."""
    from arcas.site.sitefile import load

    site = load(path)
    sensors = site.ingest_sensors()
    simulators: list[list[str]] = []
    scene = None
    epoch = time.time() + 4.0  # every simulator is up by then
    for sensor in sensors:
        kind, _, rest = sensor["source"].partition("://")
        if kind != "sim":
            continue
        scene = rest or "ped_scooter"
        port = free_port(socket.SOCK_DGRAM)
        sensor["source"] = f"udp://127.0.0.1:{port}"
        simulators.append(
            [
                *(sys.executable, "-m", "arcas", "sim", scene, "--sensor", sensor["id"]),
                *("--udp", f"127.0.0.1:{port}", "--loop", "--duration", "20", "--epoch", f"{epoch:.3f}"),
            ]
        )
    return {"ARCAS_LIDAR_INGEST__SENSORS": json.dumps(sensors)}, simulators, site.gateway_env(), scene


def child_commands(
    args: argparse.Namespace, state_dir: Path | None = None
) -> list[tuple[str, list[str], dict[str, str]]]:
    commands: list[tuple[str, list[str], dict[str, str]]] = []
    state_dir = state_dir or args.state_dir or default_state_dir(args.site)
    listen = bus_endpoint(args)
    more_simulators: list[list[str]] = []
    site_gateway: dict[str, str] = {}
    if args.site_file is not None:
        ingest_env, simulators, site_gateway, scene = site_wiring(args.site_file)
        simulator, more_simulators = (simulators[0], simulators[1:]) if simulators else (None, [])
        args.lidar = f"sim://{scene}" if scene else "udp://"  # whose wearers connect (headset_wiring)
    else:
        ingest_env, simulator = lidar_wiring(args.lidar)
    gateway_env, simulator, simulator_env = headset_wiring(args, simulator, state_dir)
    gateway_env = {**site_gateway, **gateway_env}
    gateway_env, web_env = observer_wiring(args, gateway_env)
    service_env = {
        "lidar_ingest": ingest_env,
        "tcp_gateway": {
            **gateway_env,
            "ARCAS_TCP_GATEWAY__PORT": str(args.gateway_port),
            **gateway_tls(args),
        },
        "calibration": {"ARCAS_CALIBRATION__STATE_DIR": str(state_dir / "calibration")},
        "foxglove": {"ARCAS_FOXGLOVE__PORT": str(args.foxglove_port), "ARCAS_FOXGLOVE__HOST": "127.0.0.1"},
        "web": {"ARCAS_WEB__LISTEN": f"127.0.0.1:{args.web_port}", **web_env},
        # A restarted detector reloads the background it learned instead of learning it again.
        "detector": {"ARCAS_DETECTOR__MODEL_DIR": str(state_dir / "detector")},
        "paths": {
            "ARCAS_PATHS__STATE_DIR": str(state_dir / "paths"),
            # the site file's lanes (its other keys are not the paths service's)
            **({"ARCAS_PATHS__SITE_PATHS_FILE": str(args.site_file)} if args.site_file is not None else {}),
        },
    }
    if not args.no_router:
        router = [
            sys.executable,
            "-m",
            "arcas",
            "router",
            "--listen",
            listen,
            "--site",
            args.site,
            "--log-level",
            args.log_level,
        ]
        if args.secure is not None:
            router += ["--secure", str(args.secure)]  # with its own config, mutual TLS and access control
        elif args.router_config is not None:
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
            listen,
            "--instance",
            "0",
            "--log-level",
            args.log_level,
            "--log-format",
            args.log_format,
        ]
        if args.service_config is not None:
            argv += ["--config", str(args.service_config)]
        if args.zenoh_config is not None:
            argv += ["--bus.config-file", str(args.zenoh_config)]
        if args.watchdog > 0:
            argv += ["--watchdog-s", str(args.watchdog)]
        if args.secure is not None:
            for field, path in secure(args.secure, name).items():
                argv += [f"--bus.{field.replace('_', '-')}", str(path)]
        if args.metrics is not None:
            argv += ["--metrics.port", str(metrics_ports(args)[name])]
        if name == "detector" and args.detector_per_sensor:
            commands += per_sensor_detectors(args, argv, ingest_env, service_env["detector"])
            continue
        commands.append((name, argv, service_env.get(name, {})))
    if simulator is not None and "lidar_ingest" in args.services:
        commands.append(("simulator", simulator, simulator_env))
        for k, other in enumerate(more_simulators, start=2):  # the scene's other sensors; no wearers
            commands.append((f"simulator-{k}", other, {}))
    if args.record is not None:
        recorder = [sys.executable, "-m", "arcas", "record", "--out", str(args.record), "--numbered"]
        recorder += ["--connect", listen, "--site", args.site]
        if args.secure is not None:
            recorder += ["--secure", str(args.secure)]  # as the operator: it only reads
        if args.zenoh_config is not None:
            recorder += ["--zenoh-config", str(args.zenoh_config)]
        commands.append(("recorder", recorder, {}))
    return commands


def per_sensor_detectors(
    args: argparse.Namespace, argv: list[str], ingest_env: dict[str, str], env: dict[str, str]
) -> list[tuple[str, list[str], dict[str, str]]]:
    """The detector's command once per sensor lidar_ingest reads: instance k takes sensor k's clouds
    (its metrics, with ``--metrics``, on the ports after every service's)."""
    sensors = [s["id"] for s in json.loads(ingest_env.get("ARCAS_LIDAR_INGEST__SENSORS", "[]"))]
    out = []
    for k, sensor in enumerate(sensors):
        mine = list(argv)
        mine[mine.index("--instance") + 1] = str(k)
        if k and args.metrics is not None:
            mine[mine.index("--metrics.port") + 1] = str(args.metrics + len(args.services) + k - 1)
        out.append((f"detector-{k}" if k else "detector", [*mine, "--sensors", json.dumps([sensor])], env))
    return out


def metrics_ports(args: argparse.Namespace) -> dict[str, int]:
    """With ``--metrics PORT``: each service's /metrics port, consecutive from PORT in start order."""
    return (
        {name: args.metrics + k for k, name in enumerate(args.services)} if args.metrics is not None else {}
    )


def bus_endpoint(args: argparse.Namespace) -> str:
    """Where the router listens and services connect: ``--listen``, on tls/ with ``--secure``."""
    if args.secure is not None and args.listen.startswith("tcp/"):
        return "tls/" + args.listen.removeprefix("tcp/")
    return str(args.listen)


def _tcp_host_port(endpoint: str) -> tuple[str, int] | None:
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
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


def _owner(proto: str, port: int) -> str:
    """Who holds a local port, when the OS tells (all of it to root); empty when it does not say."""
    try:
        for conn in psutil.net_connections(kind=proto):
            if conn.laddr and conn.laddr.port == port and conn.pid is not None:
                return f" by {psutil.Process(conn.pid).name()} (pid {conn.pid})"
    except (psutil.Error, OSError):
        pass
    return ""


def taken_ports(args: argparse.Namespace) -> list[str]:
    """The ports ``arcas up`` would listen on that something else holds, each said in a line: on a
    shared host a taken router port would otherwise join another site's bus without a word."""
    wanted: list[tuple[str, str, str, int, str]] = []  # (what, proto, host, port, how to move it)
    router = _tcp_host_port(args.listen)
    if not args.no_router and router is not None:
        wanted.append(("the router", "tcp", router[0], router[1], "--listen"))
    if "foxglove" in args.services:
        wanted.append(("the Foxglove view", "tcp", "127.0.0.1", args.foxglove_port, "--foxglove-port"))
    if "web" in args.services:
        wanted.append(("the web view", "tcp", "127.0.0.1", args.web_port, "--web-port"))
    if "tcp_gateway" in args.services:
        host = "0.0.0.0" if args.gateway_tls is not None else "127.0.0.1"
        wanted.append(("the headset gateway", "tcp", host, args.gateway_port, "--gateway-port"))
    for name, port in metrics_ports(args).items():
        wanted.append((f"{name}'s metrics", "tcp", "127.0.0.1", port, "--metrics"))
    kind, _, rest = args.lidar.partition("://")
    host, _, port = rest.rpartition(":")
    if kind == "udp" and port.isdigit() and "lidar_ingest" in args.services:
        wanted.append(("the LiDAR input", "udp", host or "0.0.0.0", int(port), "--lidar"))
    problems = []
    for what, proto, host, port, option in wanted:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a port in TIME_WAIT is free
            try:
                s.bind((host, port))
            except OSError as exc:
                problems.append(
                    f"{proto} port {port} for {what} is taken{_owner(proto, port)} ({exc.strerror}); "
                    f"stop it or move with {option}"
                )
    return problems


def show_the_bus(
    settings: BusSettings,
    expected: list[str],
    headset_log: Path,
    live: bool,
    stop: threading.Event,
    say: Callable[[str], None],
    started: float,
) -> None:
    """The live view, on its own thread: what the bus says about the services, while it can."""
    try:
        with open_bus(settings) as bus:
            watch(bus, settings.site, expected, headset_log, live, stop, say, started)
    except ArcasError as exc:
        say(f"the view cannot use the bus ({exc}); services are still supervised")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.no_foxglove:
        args.services = [name for name in args.services if name != "foxglove"]
    if args.no_web:
        args.services = [name for name in args.services if name != "web"]
    if args.site_file is not None:
        from arcas.site.sitefile import load

        try:
            site = load(args.site_file)
        except ArcasError as exc:
            sys.stderr.write(f"arcas up: {exc}\n")
            return 1
        if args.site == DEFAULT_SITE:
            args.site = site.site  # the file's site id, unless --site says otherwise
    problems = taken_ports(args)
    if args.record is not None and args.record.exists():
        problems.append(f"{args.record} exists: choose another --record file or move it")
    if problems:
        for problem in problems:
            sys.stderr.write(f"arcas up: {problem}\n")
        return 1
    logging.basicConfig(level="INFO", format="%(message)s", stream=sys.stdout)
    started = time.monotonic()

    def say(text: str) -> None:
        print(f"[{time.monotonic() - started:6.1f}s] {text}", flush=True)

    def on_event(event: str, child: Child) -> None:
        if event == "unresponsive":
            say(f"{child.name} stopped making progress for {args.watchdog:.1f}s (watchdog); killing it")
        elif event == "died":
            say(f"{child.name} exited with {child.exit_codes[-1]}; restarting in {child.backoff_s:.1f}s")
        elif event == "started" and child.restarts:
            say(f"{child.name} restarted (restart #{child.restarts})")

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    state_dir = args.state_dir or default_state_dir(args.site)
    state_dir.mkdir(parents=True, exist_ok=True)
    headset_log = state_dir / "headsets.jsonl"
    headset_log.unlink(missing_ok=True)  # this run's headsets only
    live = args.view == "live" or (args.view == "auto" and sys.stdout.isatty())
    service_log = (state_dir / "arcas-up.log").open("ab") if live else None
    if live:
        say(f"services log to {state_dir / 'arcas-up.log'}")
    supervisor = Supervisor(on_event=on_event, log=service_log, watchdog_s=args.watchdog or None)
    commands = child_commands(args, state_dir)
    for name, command, env in commands:
        supervisor.add(name, command, env)

    listen = bus_endpoint(args)
    say(f"starting {', '.join(n for n, _, _ in commands)} on {listen} (site {args.site}); Ctrl-C stops")
    if "web" in args.services:
        say(f"web view: open http://127.0.0.1:{args.web_port}/ in a browser")
    if "foxglove" in args.services:
        say(f"Foxglove: open ws://127.0.0.1:{args.foxglove_port} in the Foxglove app (docs/foxglove.md)")
    if args.record is not None:
        say(f"recording the bus into {args.record} (arcas replay {args.record} plays it back)")
    if args.metrics is not None:
        say(
            "metrics: "
            + ", ".join(f"{n} http://127.0.0.1:{p}/metrics" for n, p in metrics_ports(args).items())
        )
    try:
        if not args.no_router:
            supervisor.start(supervisor.children[0])
            if not wait_for_port(listen, 10.0):
                say(f"router is not listening on {listen} after 10 s")
        for child in supervisor.children:
            if child.process is None:
                supervisor.start(child)
        # not on the bus: the simulators and the recorder
        expected_names = [n for n, _, _ in commands if not n.startswith("simulator") and n != "recorder"]
        tls = secure(args.secure, "operator")
        bus_settings = BusSettings(site=args.site, connect=[listen], config_file=args.zenoh_config, **tls)
        view = threading.Thread(
            target=show_the_bus,
            args=(bus_settings, expected_names, headset_log, live, stop, say, started),
            name="live-view",
            daemon=True,
        )
        view.start()
        # Supervision needs no bus: a view that cannot connect (a router down, credentials refused)
        # leaves every child watched and restarted, and Ctrl-C still stops them.
        while not stop.wait(0.25):
            supervisor.poll()
        view.join(3.0)
    finally:
        say("stopping")
        supervisor.stop_all()
        if service_log is not None:
            service_log.close()
        say("stopped")
    return 0
