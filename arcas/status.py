"""``arcas status``: which ARCAS processes are alive on a site, with their counters.

Liveliness tokens say who is alive; each status queryable says what it is doing. A process that holds a
token but does not answer in time is still listed, with ``alive`` true and no counters.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from shared.bus import DEFAULT_ROUTER_ENDPOINT, BusSettings, open_bus
from shared.bus.settings import secure
from shared.bus.status import status_rows
from shared.errors import ArcasError
from shared.topics import DEFAULT_SITE, Topics, parse_alive_key


def collect(settings: BusSettings, timeout_s: float = 2.0) -> dict[str, Any]:
    topics = Topics(settings.site)
    with open_bus(settings) as bus:
        alive = {parse_alive_key(k)[1:] for k in bus.alive_keys(topics.alive("*", "*"), timeout_s)}
        statuses = {parse_alive_key(k)[1:]: v for k, v in bus.get_json(topics.status("*", "*"), timeout_s)}
    return {"site": settings.site, "services": status_rows(alive, statuses)}


def render_table(report: dict[str, Any]) -> str:
    lines = [f"site {report['site']}: {sum(r['alive'] for r in report['services'])} alive"]
    for r in report["services"]:
        uptime = "-" if r["uptime_s"] is None else f"{r['uptime_s']:.0f}s"
        counters = " ".join(f"{k}={v}" for k, v in sorted(r["counters"].items())) or "-"
        rejected = sum(r["rejected"].values())
        flag = ("alive" if r["healthy"] else "STUCK") if r["alive"] else "GONE"
        lines.append(
            f"  {r['service']:<20} {r['instance']:<14} {flag:<6} up {uptime:>7}  "
            f"rejected {rejected:<5} {counters}"
        )
    return "\n".join(lines)


def add_site_options(parser: argparse.ArgumentParser) -> None:
    """``--connect`` and ``--site``: which router, which site (``arcas status`` and ``arcas view``)."""
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"router endpoint (default {DEFAULT_ROUTER_ENDPOINT}; repeatable)",
    )
    parser.add_argument("--site", default=DEFAULT_SITE)
    parser.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE.json5",
        help="Zenoh JSON5 config of the session (TLS, credentials), as the services' bus.config_file",
    )
    parser.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="a secure bus: mutual TLS as `operator` with the certificates of `arcas certs init DIR` "
        "(the router's endpoint is then tls/HOST:PORT; default tls/127.0.0.1:7447)",
    )


def site_settings(args: argparse.Namespace, **extra: Any) -> BusSettings:
    """The bus settings of a tool from ``add_site_options``'s flags (``operator`` on a secure bus)."""
    tls = secure(args.secure, "operator")
    default = DEFAULT_ROUTER_ENDPOINT.replace("tcp/", "tls/") if tls else DEFAULT_ROUTER_ENDPOINT
    return BusSettings(
        site=args.site, connect=args.connect or [default], config_file=args.zenoh_config, **tls, **extra
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="arcas status", description="Show the ARCAS processes alive on a site."
    )
    add_site_options(parser)
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for answers")
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        settings = site_settings(
            args, connect_timeout_ms=int(args.timeout * 1000), exit_on_connect_failure=True
        )
        report = collect(settings, args.timeout)
    except (ArcasError, ValueError) as exc:  # ValueError: settings pydantic refused (a missing file)
        sys.stderr.write(f"arcas status: {exc}\n")
        return 1
    print(json.dumps(report) if args.json else render_table(report))
    return 0
