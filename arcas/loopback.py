"""Loopback plumbing for the benchmarks, the TTC experiment and the tests: free ports, in-process Zenoh."""

from __future__ import annotations

import json
import socket
from typing import Literal

import zenoh


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free loopback port (TCP by default; ``socket.SOCK_DGRAM`` for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def zenoh_config(mode: Literal["router", "client"], endpoint: str) -> zenoh.Config:
    """A router listening on ``endpoint``, or a client connecting to it; no multicast scouting."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    key = "listen/endpoints" if mode == "router" else "connect/endpoints"
    conf.insert_json5(key, json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf
